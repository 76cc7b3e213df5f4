"""The pipeline as a library: one function per job, each taking settings checked when built.

    from diam import pipeline as p

    p.collect(p.CollectSettings("BallCircle", steps=40_000, schedule="60,30,10", out="ball.h5"))
    p.weigh(p.WeighSettings("ball.h5", method="diam", beta=0.4, cost_limits=20, out="w.h5"))
    p.train(p.TrainSettings("bcq-lag", "ball.h5", weights="w.h5", cost_limits=20, out="bcq.zip"))
    print(p.evaluate(p.EvalSettings(["bcq.zip"], episodes=5)).table_markdown)

The ``diam`` commands are thin callers of these: parse the options, build the settings, call.
"""

from diam.pipeline.jobs import (
    EvalOutcome,
    FilterOutcome,
    TrainOutcome,
    WeighOutcome,
    build_model,
    collect,
    drive,
    evaluate,
    evaluate_model,
    filter_data,
    merge,
    train,
    weigh,
)
from diam.pipeline.settings import (
    PRESETS,
    CollectSettings,
    DriveSettings,
    EvalSettings,
    FilterSettings,
    MergeSettings,
    TrainSettings,
    WeighSettings,
    learner_params,
)

__all__ = [
    "PRESETS", "CollectSettings", "DriveSettings", "MergeSettings", "EvalOutcome", "EvalSettings", "FilterOutcome", "FilterSettings", "TrainOutcome", "TrainSettings", "WeighOutcome", "WeighSettings",
    "build_model", "collect", "drive", "merge", "evaluate", "evaluate_model", "filter_data", "learner_params", "train", "weigh",
]
