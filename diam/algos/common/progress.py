"""diam's one progress bar: a rich line with steps, steps/s, elapsed, remaining and live figures.

``ProgressLine`` draws it (``diam collect`` drives one too); ``RichProgressCallback`` is the SB3
callback the offline learners attach, since SB3's own bar needs a ``training_env``.
"""

from __future__ import annotations

import time
from typing import Callable

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from stable_baselines3.common.callbacks import BaseCallback


class ProgressLine:
    """One bar of ``total`` steps, redrawn at most every ``refresh_s`` seconds (no refresh thread)."""

    def __init__(self, total: int, description: str, console: Console | None = None, refresh_s: float = 0.25) -> None:
        self.total, self.refresh_s = total, refresh_s
        self._bar = Progress(
            TextColumn("{task.description}", style="bold", markup=False),
            BarColumn(bar_width=16),  # the whole line fits 80 columns
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            TextColumn("{task.fields[info]}", markup=False),
            console=console,
            auto_refresh=False,
        )
        self._task = self._bar.add_task(description, total=total, rate="", info="")
        self._t0 = time.perf_counter()
        self._next = 0.0

    def start(self) -> None:
        self._t0 = time.perf_counter()
        self._bar.start()

    def due(self) -> bool:
        """Whether a redraw is due (so callers build their figures only then)."""
        return time.perf_counter() >= self._next

    def update(self, done: int, info: str = "") -> None:
        now = time.perf_counter()
        self._next = now + self.refresh_s
        rate = f"{done / max(now - self._t0, 1e-9):,.0f} steps/s"
        self._bar.update(self._task, completed=min(done, self.total), rate=rate, info=self._fit(info, rate))
        self._bar.refresh()

    def _fit(self, info: str, rate: str) -> str:
        """The live figures cut to what the line leaves them (rich would otherwise squeeze the
        description, counts and times to ellipses on an 80-column terminal)."""
        steps = 2 * len(f"{self.total}") + 1
        used = len(self._bar.tasks[0].description) + 16 + steps + len(rate) + 2 * 7 + 6  # 6 column gaps
        room = self._bar.console.width - used - 1
        return info if len(info) <= room else (info[: room - 1] + "…" if room > 1 else "")

    def stop(self) -> None:
        self._bar.stop()


class RichProgressCallback(BaseCallback):
    """Advance one tick per ``on_step``; ``describe`` adds live figures (e.g. losses) to the line."""

    def __init__(self, total: int, description: str = "training", describe: Callable[[], str] | None = None,
                 refresh_s: float = 0.25) -> None:
        super().__init__()
        self.total, self.description, self.describe, self.refresh_s = total, description, describe, refresh_s
        self._line: ProgressLine | None = None

    def _info(self) -> str:
        return self.describe() if self.describe else ""

    def _on_training_start(self) -> None:
        self._line = ProgressLine(self.total, self.description, refresh_s=self.refresh_s)
        self._line.start()

    def _on_step(self) -> bool:
        if self._line.due():
            self._line.update(self.n_calls, self._info())
        return True

    def _on_training_end(self) -> None:
        if self._line is not None:
            self._line.update(self.n_calls, self._info())
            self._line.stop()
