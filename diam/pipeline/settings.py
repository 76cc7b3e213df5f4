"""Typed settings for each pipeline job, checked once when built: a bad one cannot exist.

Each class is a frozen dataclass whose ``__post_init__`` checks every value (numbers, choices,
paths) and stores it in normal form (cost limits as a tuple of floats, paths as ``Path``), so the
job functions in :mod:`diam.pipeline.jobs` start work only on settings that are whole. Checks
that need the data itself (cost limits per constraint, weights made for the dataset) happen when
the job reads it, still before anything is written.

An input (``data``, ``weights``, a model) may also be the settings of the job that makes it: its
``out`` is taken, so a whole run is checked before its first job starts (``diam demo`` does so).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from diam import checks
from diam.errors import DiamError
from diam.pipeline.hyperparams import PRESETS, config_params, merge_params


DEVICES = ("auto", "cpu", "cuda")
# Each env is a process or a simulator instance: more than this is a typo, not a plan.
MAX_ENVS = 256
WEIGHT_SUFFIXES = (".h5", ".hdf5", ".npy")


def _put(obj: Any, **values: Any) -> None:
    for k, v in values.items():
        object.__setattr__(obj, k, v)


def _path(value: Any) -> Path | None:
    return None if value is None else Path(value)


def checked_device(value: str) -> str:
    """auto, cpu, cuda or cuda:N; a CUDA device this machine lacks is refused here, before any
    work (torch would otherwise fall back to the CPU without a word)."""
    base = str(value).split(":", 1)[0]
    if base not in DEVICES or (":" in str(value) and not str(value).split(":", 1)[1].isdigit()):
        raise DiamError(f"unknown device '{value}'; choose auto, cpu, cuda or cuda:N")
    if base == "cuda":
        import torch

        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        index = int(str(value).split(":", 1)[1]) if ":" in str(value) else 0
        if index >= count:
            have = "no CUDA device" if count == 0 else f"{count} CUDA device(s)"
            raise DiamError(f"device '{value}' is not available: this machine has {have}; use --device auto or cpu")
    return str(value)


def resolved_device(value: str) -> str:
    """The device torch will run on: 'auto' is the GPU when there is one, else the CPU."""
    if value != "auto":
        return value
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def _source(value: Any, what: str) -> Path:
    """An input file: an existing one, or the ``out`` of an upstream job's settings (checked there,
    made when that job runs), so a whole run can be checked before its first job starts."""
    if isinstance(value, (CollectSettings, WeighSettings, FilterSettings, TrainSettings)):
        if value.out is None:
            raise DiamError(f"{what}: the upstream job writes no file (give it out)")
        return Path(value.out)
    return checks.input_file(value, what)


def _recorded_task(data: Any) -> str | None:
    """The task id a dataset file records (its ``env_id``), read from its attributes alone; None for
    a file that records none or is not there yet (an upstream job's output)."""
    if not isinstance(data, (str, Path)) or not Path(data).is_file():
        return None
    import h5py

    try:
        with h5py.File(data, "r") as f:
            value = f.attrs.get("env_id")
    except (OSError, ValueError):
        return None  # the load says what is wrong with the file
    value = value.decode() if isinstance(value, bytes) else value
    if not isinstance(value, str):
        return None
    from diam.wrappers import resolve_task

    try:
        return resolve_task(value).task_id
    except DiamError:
        return None


def beside(out: Path, what: str) -> Path:
    """``model.zip`` -> ``model_<what>`` (``data.h5`` -> ``data_<what>``): where training and
    collect logs and checkpoints go by default."""
    out = Path(out)
    stem = out.with_suffix("") if out.suffix.lower() in (".zip", ".h5", ".hdf5") else out
    return stem.with_name(f"{stem.name}_{what}")


def checked_precision(precision: str, device: str) -> str:
    from stable_baselines3.common.utils import get_device

    from diam.algos.common.precision import check_precision

    return check_precision(precision, get_device(device))


# --------------------------------------------------------------------------- learner parameters
def _parse_value(text: str) -> Any:
    """'3' -> 3, '1e-3' -> 0.001, 'true' -> True, '[64,64]' -> [64, 64], 'none' -> None, else the text."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    if low in ("nan", "inf", "-inf", "+inf"):
        return float(low)  # a number, so the parameter check names it as not finite
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_params(items: list[str] | None) -> dict[str, Any]:
    """``key=value`` strings (``diam train --param``) -> learner kwargs for :func:`learner_params`;
    ``policy_kwargs.key=value`` goes to the policy."""
    out: dict[str, Any] = {}
    for item in items or ():
        if "=" not in item:
            raise DiamError(f"--param expects key=value, got '{item}'")
        key, value = (s.strip() for s in item.split("=", 1))
        if key.startswith("policy_kwargs."):
            out.setdefault("policy_kwargs", {})[key.split(".", 1)[1]] = _parse_value(value)
        else:
            out[key] = _parse_value(value)
    return out


def learner_params(algo: str, params: Mapping[str, Any] | None) -> dict[str, Any]:
    """Check constructor keyword arguments for a learner by the rules it declares
    (``param_rules``, :func:`diam.algos.common.params.check_params`): known name, range, type."""
    from diam.algos.common.params import check_params
    from diam.algos.registry import algorithm_class

    return check_params(algorithm_class(algo), params or {}, algo)


# --------------------------------------------------------------------------- settings
SCHEDULE_MODES = ("continue", "restart")


def _schedule(value: Any, cost_names) -> tuple[tuple[float, ...], ...]:
    """'80,40,20,5' (one cost) or '80:10:10,20:5:5' (stages by ',', constraints by ':'), or a list
    of stages, each a number or one limit per constraint."""
    stages = [s.strip() for s in value.split(",")] if isinstance(value, str) else list(value)
    if not stages or any(isinstance(s, str) and not s for s in stages):
        raise DiamError(f"cost-limit schedule '{value}' has an empty stage")
    return tuple(checks.cost_limits(s.replace(":", ",") if isinstance(s, str) else s, what="cost-limit schedule stage",
                                    cost_names=cost_names) for s in stages)


@dataclass(frozen=True)
class CollectSettings:
    """Online PPO-Lagrangian on ``task`` for ``steps`` env steps, every finished episode logged to
    ``out`` (.h5; the agent beside it as <name>.agent.zip). ``cost_limits`` is one limit set;
    ``schedule`` splits the steps into stages of equal length, one limit set each (see
    ``diam collect --help``). ``rollout_steps`` counts env steps per PPO update over all envs."""

    task: str
    steps: int
    out: Path
    cost_limits: tuple[float, ...] | None = None
    schedule: tuple[tuple[float, ...], ...] | None = None
    schedule_mode: str = "continue"
    n_envs: int = 1
    seed: int = 0
    resume: bool = False
    force: bool = False
    rollout_steps: int = 2048
    batch_size: int = 64
    n_epochs: int = 10
    learning_rate: float = 3e-4
    pid: tuple[float, float, float] = (0.05, 0.01, 0.05)
    log_std_init: float = 0.0  # SB3's PPO default: action noise of std 1 at the start
    torch_threads: int = 1
    device: str = "cpu"
    checkpoint_every: int = 1  # env steps between agent saves: 1 saves after every PPO update (what --resume needs), 0 never
    log_dir: Path | None = None  # the SB3 logger's CSV and TensorBoard files (None: no log files)
    ppo_kwargs: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from diam.wrappers import resolve_task

        names = resolve_task(self.task).cost_names
        if (self.cost_limits is None) == (self.schedule is None):
            raise DiamError("give a cost limit or a cost-limit schedule (one of them)")
        checks.choice(self.schedule_mode, SCHEDULE_MODES, "schedule mode")
        n_envs = checks.integer(self.n_envs, "n envs", minimum=1, maximum=MAX_ENVS)
        rollout = checks.positive_int(self.rollout_steps, "rollout steps")
        if rollout % n_envs:
            raise DiamError(f"rollout steps ({rollout}) must be a multiple of n envs ({n_envs})")
        # PPO normalizes advantages over each minibatch and the rollout: a single row has no spread
        # (SB3 asserts it), and failing there would come after --force had emptied the output.
        if rollout < 2:
            raise DiamError(f"rollout steps must be >= 2 (PPO normalizes advantages over the rollout), got {rollout}")
        if checks.positive_int(self.batch_size, "batch size") < 2:
            raise DiamError(f"batch size must be >= 2 (PPO normalizes advantages over each minibatch), got {self.batch_size}")
        _put(self,
             steps=checks.positive_int(self.steps, "steps"),
             cost_limits=None if self.cost_limits is None else checks.cost_limits(self.cost_limits, cost_names=names),
             schedule=None if self.schedule is None else _schedule(self.schedule, names),
             n_envs=n_envs, rollout_steps=rollout,
             seed=checks.seed(self.seed, "seed"),
             batch_size=checks.positive_int(self.batch_size, "batch size"),
             n_epochs=checks.positive_int(self.n_epochs, "epochs"),
             learning_rate=checks.rate(self.learning_rate, "learning rate"),
             pid=checks.pid_gains(self.pid, "PID gains"),
             log_std_init=checks.finite_float(self.log_std_init, "initial log-std", -10.0, 2.0, low_open=False),
             torch_threads=checks.positive_int(self.torch_threads, "torch threads"),
             device=checked_device(self.device),
             checkpoint_every=checks.integer(self.checkpoint_every, "checkpoint interval", minimum=0),
             ppo_kwargs=dict(self.ppo_kwargs))
        if self.seed + len(self.stages()) - 1 > checks.MAX_SEED:
            raise DiamError(f"seed {self.seed} + {len(self.stages()) - 1} (one per later stage) is past the largest "
                            f"seed {checks.MAX_SEED}")
        out = Path(self.out)
        if out.suffix.lower() not in (".h5", ".hdf5"):
            raise DiamError(f"dataset file {out} must end in .h5 or .hdf5")
        if self.resume and out.exists():  # what the file holds is checked by the run before it writes
            checks.writable_folder(out.parent, "dataset file")
        else:
            checks.output_path(out, self.force, what="dataset file")
            checks.output_path(self.agent_path, self.force or self.resume, what="agent file")
        log_dir = _path(self.log_dir)
        if log_dir is not None:
            checks.output_folder(log_dir, "log folder")
        _put(self, out=out, log_dir=log_dir)

    @property
    def agent_path(self) -> Path:
        """The trained agent lives beside the data: ``data.h5`` -> ``data.agent.zip``."""
        out = Path(self.out)
        return out.with_name(out.stem + ".agent.zip")

    def stages(self) -> list[list[float]]:
        """The cost limits of each stage (one stage without a schedule)."""
        return [list(st) for st in (self.schedule or (self.cost_limits,))]

    def stage_steps(self) -> list[int]:
        """The steps split into stages of equal length (the first ones take the remainder)."""
        n = len(self.stages())
        base = self.steps // n
        return [base + (1 if i < self.steps - base * n else 0) for i in range(n)]


@dataclass(frozen=True)
class DriveSettings:
    """Episodes of the car-following driver (:mod:`diam.collection.driver`) on a highway ``task``
    for ``steps`` env steps, logged to ``out``: each episode cruises at a speed drawn from
    ``cruise`` (m/s, low, high), with Gaussian noise of std ``action_noise`` on its actions."""

    task: str
    steps: int
    out: Path
    cruise: tuple[float, float] = (20.0, 40.0)
    action_noise: float = 0.1
    seed: int = 0
    force: bool = False

    def __post_init__(self) -> None:
        from diam.wrappers import resolve_task

        info = resolve_task(self.task)
        if info.family != "highway":
            raise DiamError(f"the car-following driver drives highway tasks only, not {info.task_id}")
        cruise = tuple(checks.finite_float(v, "cruise speed", 0.0) for v in checks.numbers(self.cruise, "cruise speed"))
        if len(cruise) == 1:
            cruise = (cruise[0], cruise[0])
        if len(cruise) != 2 or cruise[0] > cruise[1]:
            raise DiamError(f"cruise is one speed or LOW,HIGH with LOW <= HIGH (m/s), got {self.cruise!r}")
        out = Path(self.out)
        if out.suffix.lower() not in (".h5", ".hdf5"):
            raise DiamError(f"dataset file {out} must end in .h5 or .hdf5")
        checks.output_path(out, self.force, what="dataset file")
        _put(self, task=info.task_id, steps=checks.positive_int(self.steps, "steps"), cruise=cruise, out=out,
             action_noise=checks.finite_float(self.action_noise, "action noise", 0.0, low_open=False),
             seed=checks.seed(self.seed, "seed"))


@dataclass(frozen=True)
class MergeSettings:
    """One dataset of every episode of ``data`` (two or more files of the same task and sizes), in
    order, written to ``out``; each source's fingerprint is recorded."""

    data: tuple[Path, ...]
    out: Path
    force: bool = False

    def __post_init__(self) -> None:
        sources = tuple(_source(d, "dataset file") for d in self.data)
        if len(sources) < 2:
            raise DiamError("give at least two dataset files to merge")
        out = Path(self.out)
        if out.suffix.lower() not in (".h5", ".hdf5"):
            raise DiamError(f"dataset file {out} must end in .h5 or .hdf5")
        checks.output_path(out, self.force, inputs=sources, what="dataset file")
        _put(self, data=sources, out=out)


@dataclass(frozen=True)
class WeighSettings:
    """Trajectory weights for ``data`` by ``method`` (see ``diam.weighting.METHODS``)."""

    data: Path
    out: Path | None = None
    method: str = "diam"
    cost_limits: tuple[float, ...] | None = None
    beta: float = 0.4
    support: str = "all"  # the CLI and diam.weighting.solver.DEFAULT_SUPPORT say why
    solver: str = "fast"
    fraction: float = 0.1
    temperature: float = 0.1
    plot: Path | None = None
    plot_betas: tuple[float, ...] = ()
    force: bool = False

    def __post_init__(self) -> None:
        from diam.weighting import METHODS
        from diam.weighting.solver import SOLVERS, SUPPORTS

        checks.choice(self.method, METHODS, "method")
        checks.choice(self.support, SUPPORTS, "support")
        checks.choice(self.solver, SOLVERS, "solver")
        betas = tuple(checks.finite_float(b, "plot beta", 0.0) for b in checks.numbers(self.plot_betas, "plot beta"))
        if betas and self.method != "diam":
            raise DiamError("plot betas only apply to the diam method")
        _put(self,
             beta=checks.finite_float(self.beta, "beta", 0.0),
             fraction=checks.finite_float(self.fraction, "fraction", 0.0, 1.0),
             temperature=checks.finite_float(self.temperature, "temperature", 0.0),
             cost_limits=None if self.cost_limits is None else checks.cost_limits(self.cost_limits),
             plot_betas=betas)
        data = _source(self.data, "dataset file")
        out, plot = _path(self.out), _path(self.plot)
        if out is not None:
            if out.suffix not in WEIGHT_SUFFIXES:
                raise DiamError(f"weights file must end in .h5, .hdf5 or .npy, got '{out.name}'")
            checks.output_path(out, self.force, inputs=[data], what="weights file")
        if plot is not None:
            if plot.suffix.lower() != ".png":
                raise DiamError(f"plot must end in .png, got '{plot.name}'")
            checks.output_path(plot, self.force, inputs=[data, out], what="plot")
        _put(self, data=data, out=out, plot=plot)


@dataclass(frozen=True)
class FilterSettings:
    """A filtered copy of ``data``: the episodes ``filter`` keeps (a
    :class:`diam.datasets.plane_filters.PlaneFilter`), written to ``out``; ``plot`` draws kept
    against dropped episodes, with the ``cost_limits`` line when given."""

    data: Path
    out: Path
    filter: Any  # PlaneFilter
    cost_limits: tuple[float, ...] | None = None
    plot: Path | None = None
    force: bool = False

    def __post_init__(self) -> None:
        from diam.datasets.plane_filters import PlaneFilter
        from diam.datasets.plots import plot_format

        if not isinstance(self.filter, PlaneFilter):
            raise DiamError("filter must be a PlaneFilter")
        if self.filter.empty:
            raise DiamError("the filter drops nothing: give at least one filter option (see diam data filter --help)")
        data = _source(self.data, "dataset file")
        out, plot = Path(self.out), _path(self.plot)
        if out.suffix.lower() not in (".h5", ".hdf5"):
            raise DiamError(f"dataset file {out} must end in .h5 or .hdf5")
        checks.output_path(out, self.force, inputs=[data], what="dataset file")
        if plot is not None:
            plot_format(plot)
            checks.output_path(plot, self.force, inputs=[data, out], what="plot")
        _put(self, data=data, out=out, plot=plot,
             cost_limits=None if self.cost_limits is None else checks.cost_limits(self.cost_limits))


@dataclass(frozen=True)
class TrainSettings:
    """Train learner ``algo`` on ``data`` (trajectory weights from ``weights``, or computed by the
    ``weighting`` method); save to ``out`` when given.

    ``steps`` None is the learner's default. ``eval_freq`` / ``checkpoint_freq``: every N steps,
    0 every steps/5, -1 never (checkpoints go beside ``out``). ``task`` names the dataset's task
    when the file does not (DSRL files); the model records it. Its registered observation/action
    sizes must match the data, and a file that records another task is refused.
    """

    algo: str
    data: Path
    out: Path | None = None
    weights: Path | None = None
    weighting: str | None = None
    cost_limits: tuple[float, ...] = (20.0,)
    steps: int | None = None
    seed: int = 0
    params: Mapping[str, Any] = field(default_factory=dict)
    eval_freq: int = -1
    eval_episodes: int = 5
    checkpoint_freq: int = -1
    log_dir: Path | None = None
    log_interval: int = 1000
    threads: int = 1
    device: str = "auto"
    precision: str = "fp32"
    task: str | None = None
    label: str | None = None
    config: Path | None = None  # hyperparameter file (diam.pipeline.hyperparams); ``params`` override it
    force: bool = False

    def __post_init__(self) -> None:
        from diam.algos.registry import ALGORITHMS, DISPLAY_NAMES, algorithm_class

        name = str(self.algo).lower()
        algo, weighting = PRESETS.get(name, (name, self.weighting))
        if algo not in ALGORITHMS:
            raise DiamError(f"unknown algorithm '{self.algo}'; choose one of: {', '.join([*ALGORITHMS, *PRESETS])}")
        if name in PRESETS and self.weights is not None:
            raise DiamError(f"{name} builds its own {weighting} weights; drop --weights (or use --algo {algo})")
        if weighting is not None and self.weights is not None:
            raise DiamError("give weights or a weighting method, not both")
        if weighting is not None:
            from diam.weighting import METHODS

            checks.choice(weighting, METHODS, "weighting")
        cls = algorithm_class(algo)  # unknown algorithm: one line, before any file is read
        steps = int(cls.default_train_steps) if self.steps is None else checks.positive_int(self.steps, "steps")
        params = dict(self.params)
        if self.config is not None:
            task = self.task or _recorded_task(self.data)
            # A preset (bc-safe) takes its learner's block (bc), then its own.
            from_file = merge_params(config_params(self.config, task, algo),
                                     config_params(self.config, task, name) if name != algo else {})
            params = merge_params(from_file, params)
            _put(self, config=Path(self.config))
        _put(self, algo=algo, weighting=weighting, steps=steps,
             label=self.label or DISPLAY_NAMES.get(name, name),
             cost_limits=checks.cost_limits(self.cost_limits),
             seed=checks.seed(self.seed, "seed"),
             params=learner_params(algo, params),
             eval_freq=checks.integer(self.eval_freq, "eval frequency", minimum=-1),
             eval_episodes=checks.positive_int(self.eval_episodes, "eval episodes"),
             checkpoint_freq=checks.integer(self.checkpoint_freq, "checkpoint frequency", minimum=-1),
             log_interval=checks.integer(self.log_interval, "log interval", minimum=0),
             threads=checks.positive_int(self.threads, "threads"),
             device=checked_device(self.device))
        _put(self, precision=checked_precision(self.precision, self.device))
        if self.task is not None:
            from diam.wrappers import resolve_task

            resolve_task(self.task)
        data = _source(self.data, "dataset file")
        weights = None if self.weights is None else _source(self.weights, "weights file")
        out, log_dir = _path(self.out), _path(self.log_dir)
        if out is not None:
            checks.output_path(out, self.force, inputs=[data, weights], what="model file")
        if self.checkpoint_freq >= 0:
            if out is None:
                raise DiamError("checkpoints are saved beside the model file: give out, or checkpoint frequency -1")
            checks.output_folder(self.checkpoint_dir, "checkpoint folder")
        if log_dir is not None:
            checks.output_folder(log_dir, "log folder")
        _put(self, data=data, weights=weights, out=out, log_dir=log_dir)

    @property
    def checkpoint_dir(self) -> Path:
        return beside(Path(self.out), "checkpoints")

    def every(self, freq: int) -> int:
        """A frequency option in steps (0: five times over the run)."""
        return max(1, self.steps // 5) if freq == 0 else freq


@dataclass(frozen=True)
class EvalSettings:
    """Evaluate model files on their task: ``episodes`` per model and env seed."""

    models: tuple[Path, ...]
    episodes: int = 20
    seeds: tuple[int, ...] = (0,)
    out: Path | None = None
    markdown: Path | None = None
    label: str | None = None
    n_envs: int = 1
    target_return: float | None = None
    target_costs: tuple[float, ...] | None = None
    task: str | None = None  # replaces the models' recorded task (for models that record none)
    device: str = "cpu"
    video: Path | None = None  # folder for MP4s of each model's first episodes (gymnasium's RecordVideo)
    video_episodes: int = 1
    force: bool = False

    def __post_init__(self) -> None:
        if self.video is not None:
            from diam.evaluation.video import check_video_support

            check_video_support()
            video = checks.output_folder(self.video, "video folder")
            if not self.force and video.is_dir() and any(video.glob("*.mp4")):
                raise DiamError(f"video folder {video} already holds videos; pass --force to overwrite them")
            _put(self, video=video, video_episodes=checks.positive_int(self.video_episodes, "video episodes"))
        if self.task is not None:
            from diam.wrappers import resolve_task

            resolve_task(self.task)
        _put(self, device=checked_device(self.device))
        many = self.models if isinstance(self.models, (list, tuple)) else [self.models]
        models = tuple(_source(m, "model file") for m in many)
        if not models:
            raise DiamError("give at least one model file")
        seeds = tuple(checks.seed(s, "seed") for s in checks.numbers(self.seeds, "seed", int)) or (0,)
        costs = None
        if self.target_costs is not None:
            costs = tuple(checks.finite_float(c, "target cost", 0.0, low_open=False)
                          for c in checks.numbers(self.target_costs, "target cost"))
        _put(self, models=models, seeds=seeds, target_costs=costs,
             episodes=checks.positive_int(self.episodes, "episodes"),
             n_envs=checks.integer(self.n_envs, "n envs", minimum=1, maximum=MAX_ENVS),
             target_return=None if self.target_return is None else checks.finite_float(self.target_return, "target return"))
        out, md = _path(self.out), _path(self.markdown)
        if out is not None:
            checks.output_path(out, self.force, inputs=models, what="results file")
        if md is not None:
            checks.output_path(md, self.force, inputs=[*models, out], what="markdown file")
        _put(self, out=out, markdown=md)
