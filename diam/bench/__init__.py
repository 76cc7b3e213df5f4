"""Rerun the paper's experiments end to end: collect or reuse data, weigh, train, evaluate, report.

``diam bench NAME`` plans an experiment (``experiments.py``) as content-hashed jobs (``jobs.py``),
runs them on a process pool or Ray (``executors.py``, ``runner.py``) with a resumable cache, and
writes markdown tables and PNG plots (``report.py``).
"""

from diam.bench.experiments import EXPERIMENTS, Experiment, Method, Overrides, Scale, get_experiment
from diam.bench.jobs import JobSpec, cached_result, run_job

__all__ = ["EXPERIMENTS", "Experiment", "JobSpec", "Method", "Overrides", "Scale", "cached_result", "get_experiment", "run_job"]
