"""What each job kind does. Heavy imports (torch, simulators) happen here, inside the worker.

Each runner takes the job's parameters, the results of the jobs it depends on (in order) and its
own folder, and returns a JSON-able dict; ``jobs.run_job`` adds bookkeeping and stores it.
"""

from __future__ import annotations

import platform
import time
from pathlib import Path
from typing import Any, Callable

from diam.bench.experiments import EVAL_SETTERS
from diam.bench.jobs import MODEL_FILE
from diam.bench.keys import learner_run_params, weigh_run_params


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's model name with its family and model numbers ('AMD EPYC (family 25, model 1)'),
    where the OS says them; else the architecture. Results record it because PyTorch's kernels
    round differently across CPU types, so a long seeded PPO run (a collect job) repeats bit for
    bit only on the same kind of CPU: two machines that both call themselves 'AMD EPYC' gave
    DroneRun two different builds, so the name alone does not tell them apart."""
    try:
        fields: dict[str, str] = {}
        for line in cpuinfo.read_text().splitlines():
            if not line.strip():
                break  # the first processor's block is enough
            key, _, value = line.partition(":")
            fields.setdefault(key.strip(), value.strip())
        name = fields.get("model name")
        if name:
            numbers = [f"{label} {fields[key]}" for key, label in (("cpu family", "family"), ("model", "model")) if fields.get(key)]
            return f"{name} ({', '.join(numbers)})" if numbers else name
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _one_thread() -> None:
    # Workers run side by side on few cores: one torch thread each is fastest (DESIGN: two threads
    # on one 256x256 matmul ran 30x slower than one).
    import torch

    torch.set_num_threads(1)


# --------------------------------------------------------------------------- collect
def run_collect(params: dict[str, Any], deps: list[dict], folder: Path) -> dict[str, Any]:
    """One PPO-Lagrangian agent meeting its cost-limit schedule's limits in turn, or (behaviour
    "car-following") the scripted highway driver of `diam drive`; every finished episode is kept.
    PPO's small MLPs run on the CPU (SB3's advice), whatever the training device."""
    from diam.pipeline import CollectSettings, DriveSettings, collect, drive

    _one_thread()
    out = folder / "dataset.h5"
    if params.get("behaviour") == "car-following":
        res = drive(DriveSettings(task=params["task"], steps=int(params["steps"]), out=out, cruise=params["cruise"],
                                  action_noise=float(params["action_noise"]), seed=int(params["seed"]), force=True))
        return {"dataset_path": str(out), "n_episodes": res.n_episodes, "env_steps": res.n_transitions,
                "collect_seconds": res.seconds, "collision_free": res.collision_free, "cpu": cpu_model()}
    res = collect(CollectSettings(task=params["task"], steps=int(params["steps"]), out=out, seed=int(params["seed"]),
                                  schedule=params["schedule"], n_envs=int(params["n_envs"]), force=True, device="cpu",
                                  log_std_init=float(params.get("log_std_init", 0.0))))
    if res.interrupted:
        raise RuntimeError("collection was interrupted")
    return {"dataset_path": str(out), "n_episodes": res.n_episodes, "env_steps": res.env_steps,
            "collect_seconds": res.seconds, "multipliers": list(res.multipliers), "cpu": cpu_model()}


# --------------------------------------------------------------------------- dataset
def _coverage(traj, limits: list[float], task: str) -> dict[str, Any]:
    """How the episodes spread over the reward-cost plane, the dataset targets' measures: the share
    whose first (task) cost is above twice its limit, and the normalized reward (DSRL's range where
    the task has one) of the best episode and of the safe ones' median and best; None without safe ones."""
    from diam.datasets import normalize_return
    from diam.datasets.stats import safety_at
    from diam.wrappers import resolve_task

    info = resolve_task(task)
    lo, hi = info.reward_range if info.reward_range else (float(traj.returns.min()), float(traj.returns.max()))
    at = safety_at(traj, limits)
    norm = lambda r: float(normalize_return(r, lo, hi))  # noqa: E731
    safe = at.safe_return
    return {"above_twice": at.above_twice[traj.cost_names[0]], "best": norm(traj.returns.max()),
            "safe_median": norm(safe.median) if safe else None, "safe_best": norm(safe.max) if safe else None}


def _dataset_summary(ds, limits: list[float], task: str) -> dict[str, Any]:
    from diam.datasets import Trajectories, dataset_fingerprint, safe_mask

    traj = Trajectories.from_dataset(ds)
    safe = safe_mask(traj, limits)
    return {
        "fingerprint": dataset_fingerprint(ds),  # train results name it: the report tells which data each came from
        "n_trajectories": traj.n,
        "n_transitions": ds.n_transitions,
        "cost_names": list(ds.cost_names),
        "return_min": float(traj.returns.min()),
        "return_max": float(traj.returns.max()),
        "mean_cost_returns": traj.cost_returns.mean(axis=0).tolist(),
        "safe_fraction": float(safe.mean()),
        "coverage": _coverage(traj, limits, task),
    }


def run_dataset(params: dict[str, Any], deps: list[dict], folder: Path) -> dict[str, Any]:
    """The task's dataset: the user's file as is, or the collected stages concatenated."""
    from diam.datasets import load_dataset, save_dataset

    if params["source"] == "file":
        ds = load_dataset(params["data_path"])
        return {"dataset_path": params["data_path"], "source": "file", **_dataset_summary(ds, params["limits"], params["task"])}
    from diam.datasets.plane_filters import merge_datasets

    parts = [load_dataset(d["dataset_path"]) for d in deps]
    # Each part by its job folder's name: no path of this machine goes into the file.
    merged = merge_datasets(parts, [Path(d["dataset_path"]).parent.name for d in deps], {"bench_task": params["task"]})
    collected = {}
    if params.get("skip_steps") or params.get("filter"):
        merged, collected = _filtered(merged, params)
    out = folder / "dataset.h5"
    save_dataset(out, merged, force=True)
    collected_on = sorted({d.get("cpu") or "not recorded" for d in deps})
    return {"dataset_path": str(out), "source": "collect", "collected_on": collected_on, **collected,
            **_dataset_summary(merged, params["limits"], params["task"])}


def _filtered(merged, params: dict[str, Any]):
    """The recipe's filter on the merged runs (each run's warm-up counted from its own first row,
    a scripted driver's episodes all kept: ``merged_from`` says which rows are whose)."""
    from diam.datasets import dataset_fingerprint
    from diam.datasets.plane_filters import PlaneFilter, filter_dataset

    flt = PlaneFilter(skip_steps=int(params.get("skip_steps", 0)), **params.get("filter", {}))
    filtered, traj, result = filter_dataset(merged, flt)
    return filtered, {"collected_episodes": traj.n, "collected_fingerprint": dataset_fingerprint(merged),
                      "filter_steps": [step.__dict__ for step in result.steps]}


# --------------------------------------------------------------------------- weigh
# The bench's weighting names (the paper's) -> diam.weighting's.
WEIGH_NAMES = {"vanilla": "vanilla", "safe": "safe", "top-10": "top10", "safe-top-10": "safe-top10",
               "softmax": "softmax", "diam": "diam"}


def run_weigh(params: dict[str, Any], deps: list[dict], folder: Path) -> dict[str, Any]:
    """The weighting's weights, or status "infeasible" when it has no answer on this data (no
    safe trajectory, DIAM infeasible), which the report shows as n/a."""
    from diam.errors import DiamError
    from diam.pipeline import WeighSettings, weigh

    if params["weighting"] not in WEIGH_NAMES:
        raise DiamError(f"unknown weighting '{params['weighting']}'; choose one of: {', '.join(WEIGH_NAMES)}")
    s = WeighSettings(data=deps[0]["dataset_path"], out=folder / "weights.h5", method=WEIGH_NAMES[params["weighting"]],
                      cost_limits=params["limits"], force=True, **weigh_run_params(params["weighting"], params.get("wparams", {})))
    try:
        w = weigh(s).weighting
    except DiamError as exc:
        return {"status": "infeasible", "weights_path": None, "message": str(exc)}
    return {"status": "ok", "weights_path": str(s.out), "dataset_fingerprint": deps[0].get("fingerprint"), "n_support": w.n_carrying, "ess": float(w.ess),
            "weighted_return": float(w.mean_return), "weighted_costs": [float(c) for c in w.mean_costs],
            "message": w.message, "solver_status": w.status, "iterations": w.iterations, "weighting_params": w.params}


# --------------------------------------------------------------------------- train + eval
def run_train(params: dict[str, Any], deps: list[dict], folder: Path) -> dict[str, Any]:
    """Train the method's learner on the weighted dataset, then evaluate it on the task with env
    seeds apart from training's."""
    from diam.pipeline import TrainSettings, train

    data, weigh = deps
    if weigh.get("status") != "ok":
        return {"status": "skipped", "reason": f"no weights: {weigh.get('message', weigh.get('status'))}"}
    _one_thread()
    from diam.pipeline.settings import resolved_device

    device = resolved_device(params.get("device", "auto"))
    batch = {"batch_size": int(params["batch_size"])} if params.get("batch_size") else {}
    s = TrainSettings(algo=params["algo"], data=data["dataset_path"], weights=weigh["weights_path"], task=params["task"],
                      cost_limits=params["limits"], steps=int(params["steps"]), seed=int(params["seed"]), device=device,
                      precision=params.get("precision", "fp32"),
                      params={**batch, **learner_run_params(params["algo"], params.get("aparams", {}))}, out=folder / MODEL_FILE, force=True)
    outcome = train(s)
    return {"status": "ok", "device": device, **_evaluation(outcome.model, params, data), "multipliers": outcome.multipliers,
            "cost_estimates": outcome.cost_estimates, "multipliers_at_clip": outcome.multipliers_at_clip,
            "dataset_fingerprint": outcome.model.dataset_fingerprint}


def _evaluation(model, params: dict[str, Any], data: dict) -> dict[str, Any]:
    """``params["episodes"]`` episodes of ``model`` on its task from env seeds apart from
    training's, the same for a train job and an eval job of one seed (so an eval job's first
    episodes are its train job's). The dataset's return range normalizes reward only on tasks
    without a DSRL range."""
    from diam.pipeline import evaluate_model

    start = time.perf_counter()
    r = evaluate_model(model, int(params["episodes"]), seed=100_000 + 1000 * int(params["seed"]), task=params["task"],
                       reward_range=(data["return_min"], data["return_max"]))
    # eval_seconds: what the estimate scales by the episodes (diam/bench/estimate.py)
    return {"eval": r.to_dict(), "normalized_reward": r.normalized_reward, "normalized_costs": r.normalized_costs.tolist(),
            "eval_seconds": time.perf_counter() - start}


def run_eval(params: dict[str, Any], deps: list[dict], folder: Path) -> dict[str, Any]:
    """Evaluate a train job's model again: ``episodes`` per seed from the same env seeds (the first
    ones are the train job's own episodes), predicting as ``predict_scoring`` and ``phi`` say where set.
    The training record (multipliers, estimates, build) is the train job's."""
    from diam.errors import DiamError
    from diam.evaluation.evaluate import load_model

    data, trained = deps
    if trained.get("status") != "ok":
        return {"status": "skipped", "reason": f"not trained: {trained.get('reason', trained.get('status'))}"}
    _one_thread()
    model = load_model(trained["model_path"])
    for name, setter in EVAL_SETTERS.items():
        if name in params:
            if not hasattr(model, setter):
                raise DiamError(f"{params['task']}: {type(model).__name__} has no {name} to set")
            getattr(model, setter)(params[name])
    kept = ("device", "multipliers", "cost_estimates", "multipliers_at_clip", "dataset_fingerprint")
    return {"status": "ok", **_evaluation(model, params, data), **{k: trained.get(k) for k in kept}}


RUNNERS: dict[str, Callable[[dict, list, Path], dict]] = {
    "collect": run_collect,
    "dataset": run_dataset,
    "weigh": run_weigh,
    "train": run_train,
    "eval": run_eval,
}
