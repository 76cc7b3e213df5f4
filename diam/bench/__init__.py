"""Rerun the paper's experiments end to end: collect or reuse data, weigh, train, evaluate, report.

``diam bench NAME`` plans an experiment (``experiments.py``) as content-hashed jobs (``jobs.py``),
runs them on a process pool or Ray (``executors.py``, ``runner.py``) with a resumable cache, and
writes markdown tables and PNG plots (``report.py``). ``session.py`` is the run as library calls
(``prepare``, ``execute``, ``write``) on checked ``BenchSettings`` (``settings.py``).
"""

from diam.bench.experiments import EXPERIMENTS, Experiment, Method, Overrides, Scale, get_experiment
from diam.bench.jobs import JobSpec, cached_result, run_job
from diam.bench.session import BenchRun, execute, prepare, write
from diam.bench.settings import BenchSettings

__all__ = ["EXPERIMENTS", "BenchRun", "BenchSettings", "Experiment", "JobSpec", "Method", "Overrides", "Scale",
           "cached_result", "execute", "get_experiment", "prepare", "run_job", "write"]
