"""Callbacks of ``diam collect``: agent checkpoints and the rich progress bar."""

from __future__ import annotations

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
    """diam's progress line for collect: steps, steps/s, episodes, mean reward and costs, multipliers."""

    def __init__(self, total: int, recorder, cost_names: Sequence[str], refresh_s: float = 0.25) -> None:
        super().__init__()
        from rich.console import Console

        from diam.algos.common.progress import ProgressLine

        self.recorder, self.cost_names = recorder, list(cost_names)
        self.line = ProgressLine(total, "collect", console=Console(stderr=True), refresh_s=refresh_s)
        self.done = 0
        self._stage = ""

    def start(self) -> None:
        self.line.start()

    def stop(self) -> None:
        self._update()
        self.line.stop()

    def set_stage(self, i: int, n: int, limits: Sequence[float]) -> None:
        lim = "/".join(f"{v:g}" for v in limits)
        self._stage = f"stage {i + 1}/{n} limit {lim} | " if n > 1 else f"limit {lim} | "

    def _on_step(self) -> bool:
        # Once per env step, or once per segment with its step count (PPOLag's segment path).
        self.done += self.locals.get("n_env_steps") or self.training_env.num_envs
        if self.line.due():
            self._update()
        return True

    def record_episode(self, episode: dict) -> None:  # noqa: ARG002
        """Segment path: refresh as episodes arrive (the step count moves once per segment)."""
        if self.line.due():
            self._update()

    def _update(self) -> None:
        rec = self.recorder
        stats = f"{self._stage}ep {rec.n_episodes}"
        if rec.episode_returns:
            stats += f" | R {np.mean(rec.episode_returns):.1f}"
            costs = np.mean(np.asarray(rec.episode_costs), axis=0)
            stats += " | C " + "/".join(f"{c:.1f}" for c in costs)
        model = getattr(self, "model", None)  # unset when stopped before training started
        if model is not None and hasattr(model, "lagrangian"):
            stats += " | λ " + "/".join(f"{m:.2f}" for m in model.lagrangian.multipliers)
        self.line.update(self.done, stats)
