"""The one ending of every benchmark script: print its markdown and write it to --out.

    from report_lines import publish   # scripts run as `python benchmarks/<name>.py`
    publish(lines, args.out)           # replaces --out (atomically: a reader never sees half)
    publish(lines, args.out, append=True)  # adds a section to --out (for scripts that log runs)
"""

from __future__ import annotations

import os
from pathlib import Path


def publish(lines: list[str], out: str | os.PathLike | None, append: bool = False) -> str:
    text = "\n".join(lines) + "\n"
    print(text)
    if out:
        out = Path(out)
        if append:
            with open(out, "a") as fh:
                fh.write(text + "\n")
        else:
            tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
            tmp.write_text(text)
            os.replace(tmp, out)
    return text
