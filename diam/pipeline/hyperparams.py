"""Hyperparameter files in rl-zoo3's spirit: one YAML file, a block per task, a block per learner.

    # hp.yml
    default:            # every task
      bcq-lag:
        batch_size: 128
    BallCircle:         # a task id or any alias diam accepts
      bcq-lag:
        n_action_samples: 7
        policy_kwargs: {net_arch: [256, 256]}

``diam train --config hp.yml`` takes the ``default`` block, then the task's, then ``--param``
(later wins), and checks the result by the same rules as ``--param``. Every ``diam train`` writes
the hyperparameters it resolved, defaults included, as ``config.yaml`` beside its logs, in this
format, so ``--config <log dir>/config.yaml`` repeats the run. YAML is read with ``safe_load``:
a file can hold data only, never code.
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any, Mapping

from diam import checks
from diam.algos.common.params import RESERVED_PARAMS
from diam.errors import DiamError

# A learner name that means "this learner on these weights" (paper Table 1's BC-Safe): the one
# place that says so, for `diam train`, the bench and Python alike.
PRESETS: dict[str, tuple[str, str]] = {"bc-safe": ("bc", "safe")}


DEFAULT_BLOCK = "default"


def _mapping(value: Any, where: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
        raise DiamError(f"{where} must be a mapping of names to values")
    return dict(value)


def read_config(path: str | Path) -> dict[str, dict[str, dict[str, Any]]]:
    """The file's blocks, {task key: {learner: params}}, each key checked to name a task or learner."""
    import yaml

    from diam.algos.registry import ALGORITHMS
    from diam.wrappers import resolve_task

    path = checks.input_file(path, "config file")
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise DiamError(f"config file {path} is not valid YAML ({str(exc).splitlines()[0]})") from None
    blocks = _mapping(doc, f"config file {path}")
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for task, learners in blocks.items():
        if task != DEFAULT_BLOCK:
            resolve_task(task)  # an unknown task is a typo, not a block to skip
        out[task] = {}
        for algo, params in _mapping(learners, f"config block '{task}'").items():
            if algo.lower() not in (*ALGORITHMS, *PRESETS):
                raise DiamError(f"config block '{task}': unknown learner '{algo}'; choose one of: {', '.join([*ALGORITHMS, *PRESETS])}")
            out[task][algo.lower()] = _mapping(params, f"config block '{task}' / '{algo}'")
    return out


def config_params(path: str | Path, task: str | None, algo: str) -> dict[str, Any]:
    """The learner's parameters for ``task`` from the file: the default block, then the task's
    (matched by any of its names); ``policy_kwargs`` merge key by key."""
    from diam.wrappers import resolve_task

    blocks = read_config(path)
    task_id = resolve_task(task).task_id if task else None
    ordered = [blocks.get(DEFAULT_BLOCK, {})] + [v for k, v in blocks.items()
                                                 if k != DEFAULT_BLOCK and task_id is not None
                                                 and resolve_task(k).task_id == task_id]
    merged: dict[str, Any] = {}
    for learners in ordered:
        merged = merge_params(merged, learners.get(algo.lower(), {}))
    return merged


def merge_params(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """``override`` over ``base``; their ``policy_kwargs`` merge key by key."""
    out = dict(base)
    for k, v in override.items():
        if k == "policy_kwargs" and isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = {**out[k], **v}
        else:
            out[k] = v
    return out


def resolved_params(algo: str, params: Mapping[str, Any]) -> dict[str, Any]:
    """Every constructor hyperparameter of the learner: its default, or the value given."""
    from diam.algos.registry import algorithm_class

    signature = inspect.signature(algorithm_class(algo).__init__).parameters
    out = {k: p.default for k, p in signature.items()
           if k not in RESERVED_PARAMS and p.default is not inspect.Parameter.empty and _plain(p.default)
           and not (k == "policy_kwargs" and p.default is None)}  # None: the policy's own defaults
    return merge_params(out, params)


def _plain(value: Any) -> bool:
    """Values YAML writes as data (no callables, no objects)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return True
    if isinstance(value, (list, tuple)):
        return all(_plain(v) for v in value)
    if isinstance(value, Mapping):
        return all(isinstance(k, str) and _plain(v) for k, v in value.items())
    return False


def write_config(path: Path, task: str | None, algo: str, params: Mapping[str, Any], run: Mapping[str, Any]) -> Path:
    """``config.yaml``: the run's resolved hyperparameters as a block ``--config`` reads back, and
    the rest of its settings (data, steps, seed, limits) as a comment header."""
    import yaml

    from diam.utils_io import atomic_path

    values = {k: (list(v) if isinstance(v, tuple) else v) for k, v in resolved_params(algo, params).items()}
    header = "".join(f"# {k}: {v}\n" for k, v in run.items())
    body = yaml.safe_dump({task or DEFAULT_BLOCK: {algo: values}}, sort_keys=True, default_flow_style=None)
    with atomic_path(path, force=True) as tmp:
        tmp.write_text("# written by diam train: `diam train ... --config this-file` repeats these hyperparameters\n"
                       + header + body, encoding="utf-8")
    return path
