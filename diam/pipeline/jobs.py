"""One function per pipeline job, each taking its checked settings and returning a result.

Nothing here prints: progress bars are opt-in (``progress=True``) and messages go to ``notify``.
The CLI commands, ``diam demo``, ``diam bench`` and ``benchmarks/`` all run the jobs through
these functions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from diam.errors import DiamError
from diam.pipeline.settings import (
    CollectSettings,
    DriveSettings,
    EvalSettings,
    FilterSettings,
    MergeSettings,
    TrainSettings,
    WeighSettings,
)

Notify = Callable[[str], None]


def _quiet(message: str) -> None:  # noqa: ARG001
    pass


# --------------------------------------------------------------------------- collect
def collect(s: CollectSettings, progress: bool = False, extra_callbacks=()):
    """Train PPO-Lagrangian on ``s.task`` and log every finished episode to ``s.out``; returns
    ``diam.collection.CollectResult`` (``interrupted`` when Ctrl-C stopped it, episodes kept)."""
    from diam.collection.run import run_collect

    s.out.parent.mkdir(parents=True, exist_ok=True)
    return run_collect(s, progress=progress, extra_callbacks=extra_callbacks)


def drive(s: DriveSettings, on_episode=None):
    """Record the car-following driver's episodes to ``s.out``; returns ``diam.collection.driver.DriveResult``."""
    from diam.collection.driver import drive as run

    s.out.parent.mkdir(parents=True, exist_ok=True)
    return run(s.task, s.steps, s.out, s.cruise, s.action_noise, s.seed, force=s.force, on_episode=on_episode)


def merge(s: MergeSettings):
    """Write every episode of ``s.data`` to ``s.out``; returns the merged OfflineDataset."""
    from diam.datasets import load_dataset, save_dataset
    from diam.datasets.plane_filters import merge_datasets

    merged = merge_datasets([load_dataset(d) for d in s.data], [d.name for d in s.data])
    save_dataset(s.out, merged, force=s.force)
    return merged


# --------------------------------------------------------------------------- weigh
@dataclass
class WeighOutcome:
    weighting: Any  # diam.weighting.Weighting: weights, ESS, weighted return and costs, solver status
    dataset: Any
    trajectories: Any
    out: Path | None
    plot: Path | None


def _finite_weights(weights, s: WeighSettings) -> None:
    """Weights that pass every range check can still overflow (a softmax temperature of 1e-320):
    refuse them before anything is written."""
    import numpy as np

    w = np.asarray(weights, dtype=np.float64)
    if not np.isfinite(w).all() or w.sum() <= 0:
        hint = " (the temperature is too small for float64)" if s.method == "softmax" else ""
        raise DiamError(f"{s.method} weights are not finite numbers summing to a positive total{hint}")


def weigh(s: WeighSettings) -> WeighOutcome:
    """Weights for every trajectory of ``s.data``; written to ``s.out`` (and the Figure 5 plot)."""
    from diam.datasets import Trajectories, load_dataset, save_weights
    from diam.weighting import weigh as compute

    ds = load_dataset(s.data)
    traj = Trajectories.from_dataset(ds)
    opts = dict(beta=s.beta, support=s.support, solver=s.solver, fraction=s.fraction, temperature=s.temperature)
    result = compute(traj, s.method, s.cost_limits, **opts)
    _finite_weights(result.weights, s)
    rows = []
    if s.plot is not None:  # every row is solved before any file is written
        if s.method == "diam":
            for b in s.plot_betas or (s.beta,):
                r = result if b == s.beta else compute(traj, "diam", s.cost_limits, **{**opts, "beta": b})
                rows.append((f"beta = {b:g} (ESS {r.ess:.0f})", r.weights))
        else:
            rows = [(f"{s.method} (ESS {result.ess:.0f})", result.weights)]
    if rows:  # before the weights, so a plot that fails leaves no half-done output (as data filter)
        from diam.weighting.plot import plot_weight_rows

        plot_weight_rows(traj, rows, result.cost_limits, s.plot, force=s.force)
    if s.out is not None:
        meta = result.meta()
        meta.update({"dataset": str(s.data), "n_transitions": ds.n_transitions, "env_id": ds.env_id})
        save_weights(s.out, result.weights, ds, meta, force=s.force)
    return WeighOutcome(result, ds, traj, s.out, s.plot)


# --------------------------------------------------------------------------- filter
@dataclass(frozen=True)
class FilterOutcome:
    result: Any  # diam.datasets.plane_filters.FilterResult: the mask and what each step dropped
    source: Any  # Trajectories of the input
    filtered: Any  # the written OfflineDataset
    out: Path
    plot: Path | None


def filter_data(s: FilterSettings) -> FilterOutcome:
    """Write the episodes of ``s.data`` that ``s.filter`` keeps to ``s.out``, recording the filter
    and the source's fingerprint; the input is only read."""
    from diam import checks
    from diam.datasets import load_dataset, save_dataset
    from diam.datasets.plane_filters import filter_dataset

    ds = load_dataset(s.data)
    if s.cost_limits is not None:
        checks.cost_limits(s.cost_limits, cost_names=ds.cost_names)
    filtered, traj, result = filter_dataset(ds, s.filter, s.data.name)
    if s.plot is not None:  # before the dataset, so a plot that fails leaves no half-done output
        from diam.datasets.plots import save_kept_dropped_plot

        save_kept_dropped_plot(traj, result.keep, s.plot, s.cost_limits, s.filter.cost,
                               title=f"{s.data.name} -> {s.out.name}: {result.n_kept:,} of {traj.n:,} episodes kept",
                               force=s.force)
    save_dataset(s.out, filtered, force=s.force)
    return FilterOutcome(result, traj, filtered, s.out, s.plot)


# --------------------------------------------------------------------------- train
@dataclass
class TrainOutcome:
    model: Any
    settings: TrainSettings
    out: Path | None
    last_eval: Any = None  # diam.evaluation.EvalResult of the last periodic evaluation
    seconds: float = 0.0  # wall time of learn()
    curves: Path | None = None  # <log_dir>/curves.png: reward, cost, estimate and multiplier against steps

    @property
    def multipliers(self) -> list[float] | None:
        """The learner's final Lagrange multipliers (None for a learner without them)."""
        lag = getattr(self.model, "lagrangian", None)
        return None if lag is None else [float(m) for m in lag.multipliers]

    @property
    def cost_estimates(self) -> list[float] | None:
        """The episode cost per constraint that the multipliers last compared with the limit
        (mean over the last log interval), beside which ``diam eval`` measures the real one;
        None for a learner without a Lagrangian."""
        means = getattr(self.model, "logged_means", None) or {}
        names = [f"lagrangian/cost_estimate/{n}" for n in getattr(self.model, "cost_names", [])]
        if self.multipliers is None or not names or not all(n in means for n in names):
            return None
        return [float(means[n]) for n in names]

    @property
    def multipliers_at_clip(self) -> list[str]:
        """Constraints whose multiplier ended at its upper clip: the cost critic could not find
        actions it judges safe enough, so the policy's cost is not under the constraint's control."""
        lag = getattr(self.model, "lagrangian", None)
        if lag is None:
            return []
        return [n for n, m in zip(self.model.cost_names, lag.multipliers) if m >= lag.max_multiplier]

    def summary(self) -> dict[str, Any]:
        """What a script reads back (``diam train --json``): the model, its task, steps, time, last evaluation."""
        s = self.settings
        return {"model": None if self.out is None else str(self.out), "algo": s.algo, "label": s.label,
                "device": str(self.model.device),
                "data": str(s.data), "task": self.model.env_id, "steps": s.steps, "seconds": round(self.seconds, 3),
                "log_dir": None if s.log_dir is None else str(s.log_dir),
                "curves": None if self.curves is None else str(self.curves), "multipliers": self.multipliers,
                "cost_estimates": self.cost_estimates, "multipliers_at_clip": self.multipliers_at_clip,
                "last_eval": None if self.last_eval is None else self.last_eval.to_dict()}


def build_model(s: TrainSettings):
    """The learner of ``s`` on its dataset and weights, ready to ``learn`` (nothing is written)."""
    import inspect

    from diam.algos.registry import algorithm_class
    from diam.datasets import Trajectories, check_cost_limits, load_dataset

    cls = algorithm_class(s.algo)
    ds = load_dataset(s.data)
    if s.task is not None:  # a DSRL file names no task: the model records this one
        from diam.evaluation.evaluate import task_for_dataset

        ds.attrs["env_id"] = task_for_dataset(s.task, ds, f"the dataset {s.data}", hint="; drop --task")
    limits = check_cost_limits(s.cost_limits, ds.n_costs)
    weights: Any = s.weights
    if s.weighting is not None:
        from diam.weighting import weigh as compute

        weights = compute(Trajectories.from_dataset(ds), s.weighting, limits).weights
    kwargs = dict(s.params)
    signature = inspect.signature(cls.__init__).parameters
    if "torch_threads" in signature:
        kwargs["torch_threads"] = s.threads
    if "precision" in signature:
        kwargs["precision"] = s.precision
    try:
        model = cls("MlpPolicy", dataset=ds, weights=weights, cost_limit=limits.tolist(), seed=s.seed,
                    device=s.device, **kwargs)
    except TypeError as exc:
        raise DiamError(f"cannot build {s.algo} with these parameters: {exc}") from None
    # Provenance saved with the model: eval finds the class by algo_name and names the row by label.
    model.algo_name = s.algo
    model.train_info = {"data": str(s.data), "weights": None if s.weights is None else str(s.weights),
                        "weighting": s.weighting, "label": s.label, "steps": s.steps, "seed": s.seed,
                        "cost_limits": limits.tolist(), "params": dict(s.params)}
    return model


def _finite_model(model, s: TrainSettings) -> None:
    """A diverged run (say learning_rate=1e30) leaves NaN in the networks: say so and save nothing."""
    from diam.algos.common.serialization import non_finite_tensor

    if (bad := non_finite_tensor(model.get_parameters())) is not None:
        raise DiamError(f"training diverged: {bad[0]} holds NaN or inf after {s.steps} steps (a learning rate "
                        f"too large?); nothing was saved")


def train(s: TrainSettings, progress: bool = False, notify: Notify = _quiet, log_stdout: bool = False) -> TrainOutcome:
    """Build the learner, train it for ``s.steps`` gradient steps and save it to ``s.out``. A run
    that fails (diverged, out of memory) leaves no log or checkpoint folder it made."""
    from diam.utils_io import removed_on_failure

    model = build_model(s)
    with removed_on_failure(s.log_dir, s.checkpoint_dir if s.checkpoint_freq >= 0 else None):
        return _learn(model, s, progress, notify, log_stdout)


def _learn(model, s: TrainSettings, progress: bool, notify: Notify, log_stdout: bool) -> TrainOutcome:
    from stable_baselines3.common.callbacks import CheckpointCallback

    if s.log_dir is not None:
        from stable_baselines3.common.logger import configure

        from diam.pipeline.hyperparams import write_config

        model.set_logger(configure(str(s.log_dir), (["stdout"] if log_stdout else []) + ["csv", "tensorboard"]))
        # Before training starts, so a stopped run can be repeated from it too.
        write_config(s.log_dir / "config.yaml", model.env_id, s.algo, s.params,
                     {"data": s.data, "weights": s.weights, "weighting": s.weighting, "steps": s.steps, "seed": s.seed,
                      "cost_limits": list(s.cost_limits), "device": str(model.device), "precision": s.precision})
    callbacks: list[Any] = []
    if s.checkpoint_freq >= 0:
        callbacks.append(CheckpointCallback(s.every(s.checkpoint_freq), str(s.checkpoint_dir),
                                            name_prefix=s.checkpoint_dir.name.removesuffix("_checkpoints")))
    eval_cb = None
    if s.eval_freq >= 0:
        from diam.evaluation import CostEvalCallback, make_eval_env, normalization_for_model

        if not model.env_id:
            notify("no periodic evaluation: the dataset names no task (env_id)")
        else:
            try:  # Bullet redirects stdout while building: build before the progress bar starts
                env = make_eval_env(model.env_id)
            except DiamError as exc:
                notify(f"no periodic evaluation: {exc}")
            else:
                eval_cb = CostEvalCallback(env, s.every(s.eval_freq), s.eval_episodes, seed=s.seed + 10_000,
                                           normalization=normalization_for_model(model))
                callbacks.append(eval_cb)
    notify(f"training {s.label} on {s.data} ({model.dataset.n_transitions} transitions, {len(model.cost_names)} "
           f"constraint(s), limits {model.cost_limits.tolist()}) for {s.steps} steps")
    import time

    start = time.perf_counter()
    model.learn(s.steps, callback=callbacks, progress_bar=progress, log_interval=s.log_interval)
    seconds = time.perf_counter() - start
    _finite_model(model, s)
    last = eval_cb.last if eval_cb is not None else None
    if s.out is not None:
        from diam.utils_io import atomic_path

        with atomic_path(s.out, force=s.force) as tmp:
            with open(tmp, "wb") as fh:
                model.save(fh)
    curves = None
    if s.log_dir is not None and eval_cb is not None:  # the picture issue 12 asks for, next to the logs
        from diam.evaluation.curves import plot_training_curves

        curves = plot_training_curves({s.label: s.log_dir}, s.log_dir / "curves.png", title=f"{s.label} on {s.data.name}",
                                      cost_limits=dict(zip(model.cost_names, model.cost_limits.tolist())))
    outcome = TrainOutcome(model, s, s.out, last, seconds, curves)
    if outcome.multipliers_at_clip:
        notify(f"warning: the Lagrange multiplier of {', '.join(outcome.multipliers_at_clip)} ended at its clip "
               f"({model.lagrangian.max_multiplier:g}): the cost critic finds no action it judges within the limit, "
               "so the policy's cost may exceed it; check the measured cost (diam eval) before trusting this model")
    return outcome


# --------------------------------------------------------------------------- evaluate
@dataclass
class EvalOutcome:
    results: list = field(default_factory=list)  # diam.evaluation.EvalResult per model and seed
    aggregates: list = field(default_factory=list)  # mean ± std per (label, task)
    table_markdown: str = ""
    videos: list = field(default_factory=list)  # MP4 paths (with EvalSettings.video)

    def to_dict(self, s: EvalSettings) -> dict[str, Any]:
        from diam.pipeline.settings import resolved_device

        return {"episodes": s.episodes, "seeds": list(s.seeds), "device": resolved_device(s.device),
                "results": [r.to_dict() for r in self.results],
                "aggregates": [a.to_dict() for a in self.aggregates], "table_markdown": self.table_markdown}


def row_label(result, label: str | None = None) -> str:
    """The table row of a result: the given label, the one saved at training, or the learner's name."""
    from diam.algos.registry import DISPLAY_NAMES

    return label or result.label or DISPLAY_NAMES.get(result.algo, result.algo)


def evaluate(s: EvalSettings, on_result: Callable[[Any], None] | None = None) -> EvalOutcome:
    """Every model with every env seed; results JSON to ``s.out`` and the table to ``s.markdown``."""
    import json

    from diam.evaluation import evaluate_models, group_results, markdown_table

    def labelled(r) -> None:
        r.label = row_label(r, s.label)
        if on_result is not None:
            on_result(r)

    results = evaluate_models([str(m) for m in s.models], s.episodes, list(s.seeds), n_envs=s.n_envs,
                              on_result=labelled, target_return=s.target_return,
                              target_costs=None if s.target_costs is None else list(s.target_costs),
                              task=s.task, device=s.device)
    aggregates = group_results(results)
    outcome = EvalOutcome(results, aggregates, markdown_table(aggregates))
    from diam.utils_io import atomic_path

    if s.out is not None:
        with atomic_path(s.out, force=s.force) as tmp:
            tmp.write_text(json.dumps(outcome.to_dict(s), indent=1))
    if s.markdown is not None:
        with atomic_path(s.markdown, force=s.force) as tmp:
            tmp.write_text(outcome.table_markdown + "\n")
    if s.video is not None:
        from diam.evaluation import load_model
        from diam.evaluation.video import record_episodes

        for path in s.models:
            model = load_model(path, device=s.device)
            outcome.videos += record_episodes(model, s.task or model.env_id, s.video, s.video_episodes, seed=s.seeds[0],
                                              name_prefix=Path(path).stem)
    return outcome


def evaluate_model(model, episodes: int, seed: int, task: str | None = None, reward_range=None):
    """One in-memory model on its task (or ``task``), deterministic; DSRL's reward range for the
    Bullet tasks, else ``reward_range`` (default: the training data's)."""
    from diam.evaluation import evaluate_model as run
    from diam.evaluation.metrics import make_normalization

    from diam.wrappers import resolve_task

    task = resolve_task(task).task_id if task else model.env_id
    rr = reward_range if reward_range is not None else model.dataset_reward_range
    norm = make_normalization(task, model.cost_limits.tolist(), list(model.cost_names), dataset_reward_range=rr)
    r = run(model, n_episodes=episodes, seed=seed, env=task, normalization=norm)
    r.label = row_label(r)
    return r
