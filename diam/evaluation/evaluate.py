"""Evaluate saved or in-memory diam models on their own task, and an SB3 callback that does it
periodically during training."""

from __future__ import annotations

import os
from typing import Sequence

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from diam.errors import DiamError
from diam.evaluation.metrics import EvalResult, Normalization, normalization_for_model
from diam.evaluation.rollout import make_eval_env, run_episodes


def load_model(path: str | os.PathLike, device: str = "cpu"):
    """Load a diam model file of any registered learner (the class is read from its metadata).

    Nothing in the file is unpickled (see :mod:`diam.algos.common.serialization`); a file that is
    not a diam model, or is damaged, gives a ``DiamError``.
    """
    from diam.algos.common.serialization import read_model_file
    from diam.algos.registry import ALGORITHMS, algorithm_class

    learner = read_model_file(path).learner
    if learner not in ALGORITHMS:
        raise DiamError(f"{path} holds a '{learner}' model, not one of diam's offline learners ({', '.join(ALGORITHMS)})")
    return algorithm_class(learner).load(path, device=device)


def _check_fits(model, env, task: str, model_path: str | None) -> None:
    """Refuse a model whose spaces differ from its task's (a model from elsewhere, a renamed task)."""
    for kind in ("observation", "action"):
        want = getattr(getattr(model, f"{kind}_space", None), "shape", None)
        got = getattr(getattr(env, f"{kind}_space", None), "shape", None)
        if want is not None and got is not None and want != got:
            raise DiamError(f"{model_path or 'the model'} takes {kind}s of shape {want}, task {task} has {got}")


def task_for_spaces(task: str, obs_dim: int, act_dim: int, what: str) -> str:
    """The task id of ``task``, refused when its registered sizes differ from ``what``'s."""
    from diam.wrappers import resolve_task

    info = resolve_task(task)
    if (info.obs_dim is not None and info.obs_dim != obs_dim) or (info.act_dim is not None and info.act_dim != act_dim):
        raise DiamError(f"task {info.task_id} has obs {info.obs_dim} / act {info.act_dim}; {what} has obs {obs_dim} / act {act_dim}")
    return info.task_id


def task_for_dataset(task: str, ds, what: str, hint: str = "") -> str:
    """The task id of ``task`` for the dataset ``ds``, refused when its sizes differ or when the
    file records another task diam knows (an id diam does not know, such as another library's
    name, leaves ``task`` to decide)."""
    from diam.wrappers import resolve_task

    task_id = task_for_spaces(task, ds.obs_dim, ds.act_dim, what)
    if ds.env_id:
        try:
            recorded = resolve_task(str(ds.env_id)).task_id
        except DiamError:
            recorded = None
        if recorded is not None and recorded != task_id:
            raise DiamError(f"{what} records task {recorded}, not {task_id}{hint}")
    return task_id


def model_task(model) -> str:
    env_id = getattr(model, "env_id", None)
    if not env_id:
        raise DiamError("the model does not record its task (its dataset had no env_id); pass --task")
    return env_id


def evaluate_model(
    model,
    n_episodes: int = 10,
    seed: int | None = 0,
    env=None,
    n_envs: int = 1,
    deterministic: bool = True,
    algo: str | None = None,
    model_path: str | None = None,
    label: str | None = None,
    normalization: Normalization | None = None,
) -> EvalResult:
    """Roll out ``model`` on ``env`` (default: its own task) and normalize the result."""
    norm = normalization or normalization_for_model(model)
    task = model_task(model) if env is None or not isinstance(env, str) else env
    if env is None or isinstance(env, str):
        env = make_eval_env(task, n_envs)
    _check_fits(model, env, task, model_path)
    episodes = run_episodes(model, env, n_episodes, seed=seed, deterministic=deterministic,
                            n_costs=len(norm.cost_names))
    if algo is None:
        algo = getattr(model, "algo_name", None) or type(model).__name__
    if label is None:  # the row name given at training (e.g. BC-Safe for BC on Safe weights)
        label = (getattr(model, "train_info", None) or {}).get("label")
    return EvalResult(algo=algo, task=task, seed=seed, normalization=norm, episodes=episodes,
                      model_path=model_path, label=label)


def evaluate_models(paths: Sequence[str | os.PathLike], n_episodes: int, seeds: Sequence[int] = (0,),
                    n_envs: int = 1, on_result=None, target_return: float | None = None,
                    target_costs: Sequence[float] | None = None, task: str | None = None,
                    device: str = "cpu") -> list[EvalResult]:
    """Every model with every env seed; ``on_result(result)`` is called after each one.

    ``target_return`` / ``target_costs`` set the return targets of return-conditioned models (CDT).
    ``task`` replaces each model's recorded task (models trained on a file that named none); its
    observation and action sizes must match the model's.
    """
    results = []
    envs: dict[str, object] = {}
    override = task
    for path in paths:
        model = load_model(path, device=device)
        if override is not None:
            model.env_id = task_for_spaces(override, int(np.prod(model.observation_space.shape)),
                                           int(np.prod(model.action_space.shape)), str(path))
        if target_return is not None or target_costs is not None:
            if not hasattr(model, "set_targets"):
                raise DiamError(f"{path}: reward/cost targets apply to return-conditioned models (CDT) only")
            model.set_targets(target_return, target_costs)
        task = model_task(model)
        if task not in envs:  # one env per task, reused (building Bullet envs is slow)
            envs[task] = make_eval_env(task, n_envs)
        for seed in seeds:
            r = evaluate_model(model, n_episodes, seed=seed, env=envs[task], model_path=str(path))
            r.task = task
            results.append(r)
            if on_result is not None:
                on_result(r)
    for env in envs.values():
        env.close()
    return results


class CostEvalCallback(BaseCallback):
    """Every ``eval_freq`` gradient steps, roll out the policy and log reward and every cost.

    Logs ``eval/reward``, ``eval/normalized_reward``, ``eval/cost/<name>``,
    ``eval/normalized_cost/<name>`` and ``eval/safe`` to the SB3 logger (stdout, CSV, TensorBoard),
    and keeps every result in ``self.results``. With ``best_model_save_path`` it saves the model
    whenever an evaluation is safe and more rewarding than every safe one before (the cost-aware
    counterpart of SB3's ``EvalCallback(best_model_save_path=...)``). Build the env before any
    rich display starts.
    """

    def __init__(self, eval_env, eval_freq: int = 1000, n_eval_episodes: int = 5, seed: int | None = 0,
                 normalization: Normalization | None = None, best_model_save_path: str | os.PathLike | None = None,
                 verbose: int = 0) -> None:
        super().__init__(verbose)
        # SB3's EvalCallback keeps the most rewarding model; here only safe ones compete.
        self.best_model_save_path = best_model_save_path
        self.best_safe_reward: float | None = None
        self.eval_env = eval_env
        self.eval_freq = int(eval_freq)
        self.n_eval_episodes = int(n_eval_episodes)
        self.seed = seed
        self.normalization = normalization
        self.results: list[tuple[int, EvalResult]] = []

    def _evaluate(self) -> None:
        norm = self.normalization or normalization_for_model(self.model)
        training = self.model.policy.training
        self.model.policy.set_training_mode(False)
        r = evaluate_model(self.model, self.n_eval_episodes, seed=self.seed, env=self.eval_env, normalization=norm)
        self.model.policy.set_training_mode(training)
        self.results.append((self.num_timesteps, r))
        log = self.logger.record
        log("eval/reward", r.reward)
        log("eval/normalized_reward", r.normalized_reward)
        for name, c, nc in zip(norm.cost_names, r.cost, r.normalized_costs):
            log(f"eval/cost/{name}", float(c))
            log(f"eval/normalized_cost/{name}", float(nc))
        log("eval/safe", int(r.safe))
        # SB3's CSV rows carry no step of their own: name it, so curves line evaluations up.
        log("time/gradient_steps", self.num_timesteps)
        self.logger.dump(self.num_timesteps)
        if r.safe and (self.best_safe_reward is None or r.normalized_reward > self.best_safe_reward):
            self.best_safe_reward = float(r.normalized_reward)
            if self.best_model_save_path is not None:
                from diam.utils_io import atomic_path

                with atomic_path(self.best_model_save_path, force=True) as tmp:
                    with open(tmp, "wb") as fh:
                        self.model.save(fh)

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self._evaluate()
        return True

    @property
    def last(self) -> EvalResult | None:
        return self.results[-1][1] if self.results else None


def summarize(result: EvalResult) -> str:
    """One line: normalized reward and costs."""
    costs = ", ".join(f"{n}={c:.2f}" for n, c in zip(result.normalization.cost_names, result.normalized_costs))
    return f"reward {result.normalized_reward:.3f} (raw {result.reward:.1f}), cost {costs}, {'safe' if result.safe else 'UNSAFE'}"


__all__ = ["CostEvalCallback", "evaluate_model", "evaluate_models", "load_model", "model_task", "summarize", ]
