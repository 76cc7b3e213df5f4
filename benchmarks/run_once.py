"""A benchmark's expensive step (a collection), run once: a ``.done.json`` beside its output keeps its seconds.

    from run_once import run_once              # scripts run as `python benchmarks/<name>.py`
    seconds = run_once(out, lambda: collect(...), command="diam collect ...")

A rerun of the script finds the ``.done.json`` and reuses the output instead of running again; a
run killed half-way left none, so it runs again from the start.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable


def done_file(out: Path) -> Path:
    """Where ``run_once`` records that ``out`` is finished (its mtime is when the run ended)."""
    return out.with_suffix(".done.json")


def run_once(out: Path, run: Callable[[], object], **record) -> float:
    """Seconds ``run`` took to make ``out`` (this time, or the time recorded when it ran before)."""
    done = done_file(out)
    if done.exists():
        return json.loads(done.read_text())["seconds"]
    out.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    run()
    seconds = time.perf_counter() - start
    done.write_text(json.dumps({"seconds": seconds, **record}))
    return seconds
