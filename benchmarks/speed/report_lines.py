"""The one ending of every benchmark script: print its markdown and write it to --out.

    from report_lines import publish   # scripts run as `python benchmarks/<name>.py`
    publish(lines, args.out)           # replaces --out (atomically: a reader never sees half)
    publish(lines, args.out, append=True)  # adds a section to --out (for scripts that log runs)
"""

from __future__ import annotations

import os

from diam.utils_io import atomic_path


def publish(lines: list[str], out: str | os.PathLike | None, append: bool = False) -> str:
    text = "\n".join(lines) + "\n"
    print(text)
    if out and append:
        with open(out, "a") as fh:
            fh.write(text + "\n")
    elif out:
        with atomic_path(out, force=True) as tmp:
            tmp.write_text(text)
    return text
