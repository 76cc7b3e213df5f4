"""``diam collect``: train PPO-Lagrangian online and log every finished episode to a dataset.

The application around the learner (:mod:`diam.algos.ppo_lag`): the run itself (:mod:`.run`),
the episode recorder, checkpoints and progress bar, the segment VecEnv and signal handling.
Layering: this package imports the learner, the learner never imports it (PPOLag sees the
segment env only through its ``supports_segments`` / ``run_segments`` protocol).

Names load lazily so ``diam collect`` can check its input before torch is imported.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "CollectResult": "diam.collection.run",
    "EpisodeRecorder": "diam.collection.recorder",
    "SegmentVecEnv": "diam.collection.segment_env",
    "run_collect": "diam.collection.run",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'diam.collection' has no attribute '{name}'")
