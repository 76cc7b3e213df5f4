"""docs/RESULTS.md quotes the committed bench reports, never a hand-copied number.

Each table of the page sits between ``<!-- from REPORT: SECTION -->`` and ``<!-- end -->`` and must
be the first table of that section of the committed report, line for line. After a bench run
rewrites a report, `python tests/test_docs.py` puts its tables into the page again.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "RESULTS.md"
BLOCK = re.compile(r"<!-- from (?P<report>\S+): (?P<section>[^>]+?) -->\n(?P<body>.*?)<!-- end -->", re.S)


def report_table(report: Path, section: str) -> str:
    """The first markdown table under ``## section`` of ``report``."""
    text = report.read_text()
    start = text.find(f"\n## {section}\n")
    assert start >= 0, f"{report.name} has no section '{section}'"
    lines, table = text[start:].splitlines()[2:], []
    for line in lines:
        if line.startswith("## "):
            break
        if line.startswith("|"):
            table.append(line)
        elif table:
            break
    assert table, f"{report.name}: section '{section}' has no table"
    return "\n".join(table) + "\n"


def refreshed(page: str) -> str:
    return BLOCK.sub(lambda m: f"<!-- from {m['report']}: {m['section']} -->\n"
                     f"{report_table(ROOT / m['report'], m['section'])}<!-- end -->", page)


def test_results_page_tables_are_the_committed_reports():
    page = PAGE.read_text()
    blocks = list(BLOCK.finditer(page))
    assert len(blocks) >= 7, "every experiment's section quotes its report"
    for m in blocks:
        assert m["body"] == report_table(ROOT / m["report"], m["section"]), (
            f"docs/RESULTS.md's table from {m['report']} ({m['section']}) is not the report's: run `python tests/test_docs.py`")


def test_results_page_links_resolve():
    page = PAGE.read_text()
    for target in re.findall(r"\]\((\.\./[^)#]+)\)", page):
        assert (PAGE.parent / target).resolve().exists(), target


if __name__ == "__main__":
    PAGE.write_text(refreshed(PAGE.read_text()))
    sys.exit(0)
