"""Callbacks of ``diam collect``: agent checkpoints and the rich progress bar."""

from __future__ import annotations

import time
from typing import Any, Callable, Sequence

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback


class Checkpoint(BaseCallback):
    """Call ``save(model)`` after every PPO update that ends ``every`` env steps or more after the
    last save (``every=1``: each update; 0: never).

    It runs at the start of each rollout: the update has just finished and the weights stay
    fixed until the next one, so the episodes finished before the next save are the saved
    policy's (see :mod:`diam.collection.progress`). The last update of a ``learn`` call is
    saved by its caller.
    """

    def __init__(self, save: Callable[[Any], None], every: int) -> None:
        super().__init__()
        self.save, self.every, self._next = save, every, 0

    def _on_training_start(self) -> None:
        self._next = self.num_timesteps  # each learn() call saves at its first rollout too

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        if self.every > 0 and self.num_timesteps >= self._next:
            self.save(self.model)
            self._next = self.num_timesteps + self.every


class RichProgress(BaseCallback):
    """A rich progress bar: steps, steps/s, episodes, mean reward and costs, multipliers."""

    def __init__(self, total: int, recorder, cost_names: Sequence[str], refresh_s: float = 0.25) -> None:
        super().__init__()
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self.recorder, self.cost_names, self.refresh_s = recorder, list(cost_names), refresh_s
        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            TextColumn("{task.fields[stats]}"),
            console=Console(stderr=True),
            auto_refresh=False,
        )
        self.task = self.progress.add_task("collect", total=total, rate="", stats="")
        self.done = 0
        self._t0 = time.perf_counter()
        self._next = 0.0
        self._stage = ""

    def start(self) -> None:
        self._t0 = time.perf_counter()
        self.progress.start()

    def stop(self) -> None:
        self._update(force=True)
        self.progress.stop()

    def set_stage(self, i: int, n: int, limits: Sequence[float]) -> None:
        lim = "/".join(f"{v:g}" for v in limits)
        self._stage = f"stage {i + 1}/{n} limit {lim} | " if n > 1 else f"limit {lim} | "

    def _on_step(self) -> bool:
        # Once per env step, or once per segment with its step count (PPOLag's segment path).
        self.done += self.locals.get("n_env_steps") or self.training_env.num_envs
        self._maybe_update()
        return True

    def record_episode(self, episode: dict) -> None:  # noqa: ARG002
        """Segment path: refresh as episodes arrive (the step count moves once per segment)."""
        self._maybe_update()

    def _maybe_update(self) -> None:
        now = time.perf_counter()
        if now >= self._next:
            self._next = now + self.refresh_s
            self._update()

    def _update(self, force: bool = False) -> None:
        rec = self.recorder
        elapsed = max(time.perf_counter() - self._t0, 1e-9)
        stats = f"{self._stage}ep {rec.n_episodes}"
        if rec.episode_returns:
            stats += f" | R {np.mean(rec.episode_returns):.1f}"
            costs = np.mean(np.asarray(rec.episode_costs), axis=0)
            stats += " | C " + "/".join(f"{c:.1f}" for c in costs)
        model = self.model
        if model is not None and hasattr(model, "lagrangian"):
            stats += " | λ " + "/".join(f"{m:.2f}" for m in model.lagrangian.multipliers)
        self.progress.update(self.task, completed=min(self.done, self.progress.tasks[0].total or self.done),
                             rate=f"{self.done / elapsed:,.0f} steps/s", stats=stats)
        self.progress.refresh()
