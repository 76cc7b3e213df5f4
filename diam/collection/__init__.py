"""``diam collect``: train PPO-Lagrangian online and log every finished episode to a dataset.

The application around the learner (:mod:`diam.algos.ppo_lag`): the run itself (:mod:`.run`),
the episode recorder, checkpoints and progress bar, the segment VecEnv and signal handling.
Layering: this package imports the learner, the learner never imports it (PPOLag sees the
segment env only through its ``supports_segments`` / ``run_segments`` protocol).

Names load lazily so ``diam collect`` can check its input before torch is imported.
"""

from __future__ import annotations

from diam.lazy import lazy_exports

_EXPORTS = {
    "CollectResult": "diam.collection.run",
    "EpisodeRecorder": "diam.collection.recorder",
    "SegmentVecEnv": "diam.collection.segment_env",
    "run_collect": "diam.collection.run",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)
