"""What each job kind does. Heavy imports (torch, simulators) happen here, inside the worker.

Each runner takes the job's parameters, the results of the jobs it depends on (in order) and its
own folder, and returns a JSON-able dict; ``jobs.run_job`` adds bookkeeping and stores it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np


def resolve_device(device: str) -> str:
    """'auto': the GPU when there is one, else the CPU (nothing requires a GPU)."""
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def _one_thread() -> None:
    # Workers run side by side on few cores: one torch thread each is fastest (DESIGN: two threads
    # on one 256x256 matmul ran 30x slower than one).
    import torch

    torch.set_num_threads(1)


# --------------------------------------------------------------------------- collect
def run_collect(params: dict[str, Any], deps: list[dict], folder: Path) -> dict[str, Any]:
    """One PPO-Lagrangian agent through its cost-limit schedule; every finished episode is kept."""
    from diam.bench import adapters

    _one_thread()
    out = folder / "dataset.h5"
    info = adapters.collect(
        task=params["task"],
        steps=int(params["steps"]),
        schedule=[list(st) for st in params["schedule"]],
        seed=int(params["seed"]),
        out=out,
    )
    return {"dataset_path": str(out), **info}


# --------------------------------------------------------------------------- dataset
def _dataset_summary(ds, limits: list[float]) -> dict[str, Any]:
    from diam.datasets import Trajectories

    traj = Trajectories.from_dataset(ds)
    safe = (traj.cost_returns <= np.asarray(limits)).all(axis=1)
    return {
        "n_trajectories": traj.n,
        "n_transitions": ds.n_transitions,
        "cost_names": list(ds.cost_names),
        "return_min": float(traj.returns.min()),
        "return_max": float(traj.returns.max()),
        "mean_cost_returns": traj.cost_returns.mean(axis=0).tolist(),
        "safe_fraction": float(safe.mean()),
    }


def run_dataset(params: dict[str, Any], deps: list[dict], folder: Path) -> dict[str, Any]:
    """The task's dataset: the user's file as is, or the collected stages concatenated."""
    from diam.datasets import OfflineDataset, load_dataset, save_dataset

    if params["source"] == "file":
        ds = load_dataset(params["path"])
        return {"dataset_path": params["path"], "source": "file", **_dataset_summary(ds, params["limits"])}
    parts = [load_dataset(d["dataset_path"]) for d in deps]
    keys = ("observations", "next_observations", "actions", "rewards", "costs", "terminals", "timeouts")
    merged = OfflineDataset(
        **{k: np.concatenate([getattr(p, k) for p in parts]) for k in keys},
        cost_names=list(parts[0].cost_names),
        attrs={**parts[0].attrs, "merged_from": [d["dataset_path"] for d in deps], "bench_task": params["task"]},
    )
    out = folder / "dataset.h5"
    save_dataset(out, merged, force=True)
    return {"dataset_path": str(out), "source": "collect", **_dataset_summary(merged, params["limits"])}


# --------------------------------------------------------------------------- weigh
def run_weigh(params: dict[str, Any], deps: list[dict], folder: Path) -> dict[str, Any]:
    from diam.bench import adapters
    from diam.datasets import Trajectories, load_dataset

    ds = load_dataset(deps[0]["dataset_path"])
    traj = Trajectories.from_dataset(ds)
    weights, info = adapters.compute_weights(traj, params["weighting"], params["limits"], params.get("wparams", {}))
    if weights is None:
        return {"status": "infeasible", "weights_path": None, **info}
    path = folder / "weights.npy"
    np.save(path, weights)
    w = weights / weights.sum()
    return {
        "status": "ok",
        "weights_path": str(path),
        "n_support": int((w > 0).sum()),
        "ess": float(1.0 / np.sum(w**2)),
        "weighted_return": float(w @ traj.returns),
        "weighted_costs": (w @ traj.cost_returns).tolist(),
        **info,
    }


# --------------------------------------------------------------------------- train + eval
def run_train(params: dict[str, Any], deps: list[dict], folder: Path) -> dict[str, Any]:
    from diam.algos.registry import algorithm_class
    from diam.bench import adapters
    from diam.datasets import load_dataset
    from diam.wrappers import resolve_task

    data, weigh = deps
    if weigh.get("status") != "ok":
        return {"status": "skipped", "reason": f"no weights: {weigh.get('message', weigh.get('status'))}"}
    _one_thread()
    info = resolve_task(params["task"])
    ds = load_dataset(data["dataset_path"])
    if not ds.env_id:  # a DSRL file names no env; the experiment says which task it is
        ds.attrs["env_id"] = info.task_id
    weights = np.load(weigh["weights_path"])
    device = resolve_device(params.get("device", "auto"))
    cls = algorithm_class(params["algo"])
    model = cls(
        "MlpPolicy",
        dataset=ds,
        weights=weights,
        cost_limit=params["limits"],
        seed=int(params["seed"]),
        device=device,
        **({"batch_size": int(params["batch_size"])} if params.get("batch_size") else {}),
        **params.get("aparams", {}),
    )
    model.learn(int(params["steps"]))
    model.save(folder / "model.zip")
    reward_range = (data["return_min"], data["return_max"])  # used only for tasks without a DSRL range
    ev = adapters.evaluate(
        model,
        task=info.task_id,
        episodes=int(params["episodes"]),
        seed=int(params["seed"]),
        cost_limits=params["limits"],
        cost_names=list(info.cost_names),
        reward_range=reward_range,
    )
    return {"status": "ok", "device": device, **ev}


RUNNERS: dict[str, Callable[[dict, list, Path], dict]] = {
    "collect": run_collect,
    "dataset": run_dataset,
    "weigh": run_weigh,
    "train": run_train,
}
