"""`diam bench`'s settings, checked once when built, as every other command's are
(:mod:`diam.pipeline.settings`): a bad value is one ``DiamError`` before any plan is made."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from diam import checks
from diam.errors import DiamError
from diam.pipeline.settings import _path, _put, checked_device, checked_precision

# The job cache: the repository's committed one (result.json files, sittings, reports; datasets
# and models git-ignored), relative to where diam runs, unless DIAM_BENCH_CACHE names another.
DEFAULT_CACHE = Path(os.environ.get("DIAM_BENCH_CACHE") or "benchmarks/bench_cache")
MAX_WORKERS = 1024  # each worker is a process: more is a typo, not a plan
MAX_SEEDS = 1000  # each seed is a column of jobs


@dataclass(frozen=True)
class BenchSettings:
    """One `diam bench` run: which experiment at which scale, what to override, where the job
    cache lives and what to do (run, ``dry_run``, ``report_only``, ``files``, ``paths``)."""

    experiment: str
    scale: str = "small"
    data: tuple[str, ...] = ()  # TASK=PATH.h5 items
    backend: str = "process"
    address: str | None = None
    workers: int = 2
    gpus_per_job: float = 0.0
    cache: Path = DEFAULT_CACHE
    out: Path | None = None
    seeds: int | None = None
    steps: int | None = None
    episodes: int | None = None
    collect_steps: int | None = None
    tasks: tuple[str, ...] = ()
    methods: tuple[str, ...] = ()
    device: str = "auto"
    precision: str = "fp32"
    report_only: bool = False
    files: bool = False
    paths: bool = False
    dry_run: bool = False

    def __post_init__(self) -> None:
        from diam.bench.executors import BACKENDS
        from diam.bench.experiments import SCALES, get_experiment

        get_experiment(self.experiment)
        checks.choice(self.scale, SCALES, "--scale")
        checks.choice(self.backend, BACKENDS, "--backend")
        if self.address and self.backend != "ray":
            raise DiamError("--address is for --backend ray")
        if self.dry_run and self.report_only:
            raise DiamError("--dry-run and --report-only do not go together")
        if self.paths and (self.dry_run or self.report_only or self.files):
            raise DiamError("--paths runs nothing: leave out --dry-run, --report-only and --files")
        if self.files and self.report_only:
            raise DiamError("--files and --report-only do not go together: --files runs the jobs that rebuild the files")
        cache = Path(self.cache)
        if self.report_only and not (cache / "jobs").is_dir():  # nothing to report; write no folders
            raise DiamError(f"--report-only: {cache} holds no job results (no jobs/ folder); give the cache a bench run used")
        device = checked_device(self.device)  # train's rule: a CUDA device this machine lacks is refused here
        checks.choice(self.precision, checks.PRECISIONS, "--precision")
        if self.precision != "fp32":  # hardware support too, before any job starts
            checked_precision(self.precision, device)
        budgets = {"--seeds": (self.seeds, MAX_SEEDS), "--steps": (self.steps, None), "--episodes": (self.episodes, None),
                   "--collect-steps": (self.collect_steps, None)}
        seeds, steps, episodes, collect_steps = (None if v is None else checks.integer(v, what, minimum=1, maximum=top)
                                                 for what, (v, top) in budgets.items())
        checks.output_folder(cache, "--cache")
        if self.out is not None:
            checks.output_folder(self.out, "--out")
        _put(self, cache=cache, out=_path(self.out), device=device, seeds=seeds, steps=steps, episodes=episodes,
             collect_steps=collect_steps, data=tuple(self.data or ()),
             tasks=tuple(self.tasks or ()), methods=tuple(self.methods or ()),
             workers=checks.integer(self.workers, "--workers", minimum=1, maximum=MAX_WORKERS),
             gpus_per_job=checks.finite_float(self.gpus_per_job, "--gpus-per-job", 0.0, low_open=False))
