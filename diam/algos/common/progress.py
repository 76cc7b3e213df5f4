"""A rich progress bar for training loops that have no env (SB3's own needs ``training_env``)."""

from __future__ import annotations

from typing import Callable

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from stable_baselines3.common.callbacks import BaseCallback


class RichProgressCallback(BaseCallback):
    """Advance one tick per ``on_step``; ``describe`` adds live figures (e.g. losses) to the line."""

    def __init__(self, total: int, description: str = "training", describe: Callable[[], str] | None = None,
                 refresh_every: int = 50) -> None:
        super().__init__()
        self.total = total
        self.description = description
        self.describe = describe
        self.refresh_every = refresh_every
        self._progress: Progress | None = None
        self._task = None

    def _on_training_start(self) -> None:
        self._progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]:>8} steps/s"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            TextColumn("{task.fields[info]}"),
            transient=False,
        )
        self._progress.start()
        self._task = self._progress.add_task(self.description, total=self.total, rate="", info="")

    def _on_step(self) -> bool:
        if self.n_calls % self.refresh_every == 0 or self.n_calls == self.total:
            task = self._progress.tasks[0]
            speed = task.speed
            info = self.describe() if self.describe else ""
            self._progress.update(self._task, completed=self.n_calls, rate=f"{speed:.0f}" if speed else "", info=info)
        return True

    def _on_training_end(self) -> None:
        if self._progress is not None:
            self._progress.update(self._task, completed=self.n_calls)
            self._progress.stop()
