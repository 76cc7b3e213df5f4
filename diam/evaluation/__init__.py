"""Evaluation shared by `diam eval`, `diam train` and the benchmark runner: rollouts that sum every
cost, DSRL normalization, aggregation over seeds, and tables in the paper's layout."""

from diam.evaluation.evaluate import CostEvalCallback, evaluate_model, evaluate_models, load_model, model_task, summarize
from diam.evaluation.metrics import (
    Aggregate,
    EvalResult,
    Normalization,
    aggregate,
    group_results,
    make_normalization,
    normalization_for_model,
)
from diam.evaluation.rollout import EpisodeStats, make_eval_env, run_episodes
from diam.evaluation.tables import markdown_table, rich_table, short_task

__all__ = [
    "Aggregate",
    "CostEvalCallback",
    "EpisodeStats",
    "EvalResult",
    "Normalization",
    "aggregate",
    "evaluate_model",
    "evaluate_models",
    "group_results",
    "load_model",
    "make_eval_env",
    "make_normalization",
    "markdown_table",
    "model_task",
    "normalization_for_model",
    "rich_table",
    "run_episodes",
    "short_task",
    "summarize",
]
