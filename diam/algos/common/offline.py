"""The base of every offline learner: an SB3 ``BaseAlgorithm`` that learns from a dataset.

SB3 treats offline RL as out of scope; its ``_setup_learn`` asserts an env and resets it, and its
progress bar needs a training env. This class keeps SB3's API (``learn``, ``predict``, ``save``,
``load``, callbacks, logger, ``evaluate_policy``) but takes its spaces from the dataset's task when
no env is given, counts ``num_timesteps`` in gradient steps and brings its own progress bar.
Subclasses implement ``_setup_networks`` (build ``self.policy`` and optimizers) and
``train_step(batch) -> dict`` (one gradient step, returning figures to log). ``save``/``load``
keep SB3's signatures but load without unpickling (:mod:`diam.algos.common.serialization`), so
every saved attribute must be JSON-able or one of the kinds that module stores.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common import utils
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback
from stable_baselines3.common.type_aliases import MaybeCallback
from stable_baselines3.common.utils import LinearSchedule

from diam import checks
from diam.algos.common.dynamics import fit_dynamics, rollout
from diam.algos.common.params import BATCH, COUNT, OPTIONAL, STEPS, UNIT, Rule, check_args, choice
from diam.algos.common.precision import cast_network_outputs, check_precision, train_autocast
from diam.algos.common.progress import RichProgressCallback
from diam.algos.common.serialization import load_model, save_model
from diam.algos.common.targets import (
    DEFAULT_EPISODE_LENGTH,
    episode_length,
    q_threshold,
    value_per_episode_cost,
    value_per_episode_cost_at_start,
)
from diam.datasets import (
    OfflineDataset,
    Trajectories,
    WeightedTransitionSampler,
    check_cost_limits,
    dataset_fingerprint,
    discounted_to_go,
    load_dataset,
    load_weights,
)
from diam.errors import DiamError


def learning_rate_schedule(value: Any) -> Any:
    """A learner's ``learning_rate`` in the form SB3 takes: a number, a callable schedule, or
    ``'lin_<start>'`` (rl-zoo3's notation, checked by :func:`diam.checks.learning_rate`) as SB3's
    ``LinearSchedule`` from ``<start>`` to 0, which a model file stores as plain state."""
    value = checks.learning_rate(value)
    if isinstance(value, str):
        return LinearSchedule(float(value[len(checks.LINEAR_SCHEDULE_PREFIX):]), 0.0, 1.0)
    return value


@dataclass
class OfflineBatch:
    """A minibatch of transitions as float32 tensors; ``costs`` is (B, K), ``dones`` is (B, 1)."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    rewards: th.Tensor  # (B, 1)
    costs: th.Tensor  # (B, K)
    dones: th.Tensor  # (B, 1): 1 where the episode terminated (not on time-outs)
    # Discounted Monte-Carlo returns-to-go, present when the learner asks for them
    # (``uses_returns_to_go``): (B, 1) and (B, K).
    reward_to_go: th.Tensor | None = None
    cost_to_go: th.Tensor | None = None
    # Length (B, 1) of each row's episode, present when the learner asks (``uses_episode_lengths``).
    episode_length: th.Tensor | None = None
    # The rows' transition indices in the dataset (B,), for what a learner keeps per transition.
    index: th.Tensor | None = None


def spaces_for_dataset(ds: OfflineDataset) -> tuple[spaces.Box, spaces.Box]:
    """The task's own spaces when the dataset names a known task, else bounds read off the data."""
    env_id = ds.env_id
    if env_id:
        from diam.wrappers import make_env

        try:
            env = make_env(env_id)
        except DiamError:
            env = None
        if env is not None:
            obs_space, act_space = env.observation_space, env.action_space
            env.close()
            if obs_space.shape == (ds.obs_dim,) and act_space.shape == (ds.act_dim,):
                return obs_space, act_space
            raise DiamError(
                f"dataset sizes obs {ds.obs_dim}/act {ds.act_dim} do not match task {env_id} "
                f"({obs_space.shape[0]}/{act_space.shape[0]})"
            )
    obs_space = spaces.Box(-np.inf, np.inf, shape=(ds.obs_dim,), dtype=np.float32)
    low = np.minimum(ds.actions.min(axis=0), -1.0)
    high = np.maximum(ds.actions.max(axis=0), 1.0)
    return obs_space, spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


# First states an "initial" cost estimate evaluates the policy at (see initial_observations).
INITIAL_STATES = 256
# Critic warm-up steps of a fresh model when a learner's ``critic_warmup_steps`` is None.
DEFAULT_CRITIC_WARMUP = 1000


class OfflineAlgorithm(BaseAlgorithm):
    """SB3 algorithm trained on a fixed dataset, optionally sampled by trajectory weights.

    :param policy: policy class or alias ("MlpPolicy")
    :param env: optional env (or id); used for spaces and by callbacks, never stepped by ``learn``
    :param dataset: an ``OfflineDataset`` or the path of an HDF5 dataset file
    :param weights: per-trajectory weights (array) or a weights file made for this dataset
    :param cost_limit: episode cost limit, one value or one per constraint
    :param batch_size: transitions per gradient step
    :param gamma: discount factor
    :param precision: "fp32" (default) or "bf16": each gradient step's matmuls in bfloat16, the
        rest in float32 (``diam.algos.common.precision``; needs a CPU with AMX / AVX-512 BF16 or
        a recent GPU). ``predict`` always runs in float32.
    """

    policy_aliases: dict[str, type] = {}
    # Gradient steps `diam train` and the small benchmarks use when none are given.
    default_train_steps: int = 10_000
    # Bumped when a change of defaults changes what ``learn`` produces, so `diam bench` retrains
    # (it enters the train job's key when above 0) instead of reusing results of the old defaults.
    defaults_revision: int = 0
    # Where a revision only changed default values: (the revision before, its values of the
    # settings changed since). `diam bench` then keys a job by that revision's spelling of what it
    # trains, so the results of settings a change leaves alone stay cached (diam.bench.keys).
    defaults_before: tuple[int, dict[str, Any]] | None = None
    # Learners whose critics warm up on Monte-Carlo returns-to-go before TD learning take a
    # ``critic_warmup_steps`` argument (None: ``min(DEFAULT_CRITIC_WARMUP, first learn / 6)``, 0:
    # none); while :attr:`warming_up`, their train_step regresses the critics on the batch's
    # ``reward_to_go`` and ``cost_to_go`` and leaves the actor and multipliers alone.
    critic_warmup_steps: int | None = 0
    _warmup_until: int = 0
    # Each learner's hyperparameter rules, beside its constructor (diam.algos.common.params): the
    # one check for `diam train --param`, the bench and a Python call.
    param_rules: dict[str, Rule] = {"batch_size": BATCH, "gamma": UNIT}
    # The rule of ``critic_warmup_steps`` for the learners that take it.
    warmup_rule = {"critic_warmup_steps": STEPS | OPTIONAL}
    # Learners with critics take ``critic_data``: "weighted" (every network learns from the
    # weighted batch) or "all" (the critics from a second batch drawn uniformly from every
    # transition, so they see what the trajectories the weights leave out cost, while the policy
    # regularizer and the actor follow the weights: the paper's section 4.3 flow).
    critic_data: str = "weighted"
    critic_data_rule = {"critic_data": choice("weighted", "all")}
    # Lagrangian learners whose multipliers can read their policy's cost off a learned dynamics
    # model (``cost_estimate="model"``, :meth:`model_episode_cost`) take these: the model's fit,
    # how often the policy is rolled out in it and from how many of the data's first states.
    dynamics_fit_steps: int = 8000
    model_rollout_every: int = 250
    model_rollout_starts: int = 40
    model_estimate_rule = {"dynamics_fit_steps": STEPS, "model_rollout_every": COUNT, "model_rollout_starts": COUNT}

    @property
    def uses_episode_lengths(self) -> bool:
        """Every batch carries ``episode_length`` (for the "relative" cost estimate)."""
        return getattr(self, "cost_estimate", None) == "relative"

    @property
    def uses_returns_to_go(self) -> bool:
        """Every batch carries ``reward_to_go`` and ``cost_to_go`` (for the critic warm-up)."""
        return self.critic_warmup_steps != 0

    @property
    def warming_up(self) -> bool:
        return self._n_updates < self._warmup_until

    def _check_critic_warmup(self, steps: int | None) -> int | None:
        return STEPS.check(steps, "critic_warmup_steps") if steps is not None else None

    def _plan_critic_warmup(self, total_timesteps: int) -> None:
        # A fresh model warms its critics first (a sixth of a short first run at most, so the
        # actor still trains); a trained one goes on with TD.
        if self._n_updates > 0:
            self._warmup_until = 0
        elif self.critic_warmup_steps is None:
            self._warmup_until = min(DEFAULT_CRITIC_WARMUP, total_timesteps // 6)
        else:
            self._warmup_until = self.critic_warmup_steps

    def __init__(
        self,
        policy: str | type,
        env=None,
        dataset: OfflineDataset | str | None = None,
        weights: np.ndarray | str | None = None,
        cost_limit: float | list[float] = 20.0,
        learning_rate: float = 1e-3,
        batch_size: int = 512,
        gamma: float = 0.99,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        torch_threads: int | None = 1,
        precision: str = "fp32",
        _init_setup_model: bool = True,
    ) -> None:
        check_args(OfflineAlgorithm, locals())
        super().__init__(
            policy=policy,
            env=env,
            learning_rate=learning_rate_schedule(learning_rate),
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            support_multi_env=True,
            supported_action_spaces=(spaces.Box,),
        )
        self.batch_size = batch_size
        self.gamma = gamma
        self.torch_threads = torch_threads
        self.precision = check_precision(precision, self.device)
        # Checked now; one value per constraint once the dataset says how many there are.
        self.cost_limits = np.asarray(checks.cost_limits(cost_limit), dtype=np.float64)
        self.n_costs = self.cost_limits.size
        self.dataset: OfflineDataset | None = None
        self.cost_names: list[str] = ["cost"]
        self.env_id: str | None = None
        self.dataset_path: str | None = None
        self.dataset_fingerprint: str | None = None
        self.dataset_reward_range: tuple[float, float] | None = None
        self.max_episode_steps: int | None = None
        self._sampler: WeightedTransitionSampler | None = None
        self._tensors: dict[str, th.Tensor] | None = None
        if dataset is not None:
            self.set_dataset(dataset, weights)
        if _init_setup_model:
            self._setup_model()

    # ----------------------------------------------------------------- data
    def set_dataset(self, dataset: OfflineDataset | str, weights: np.ndarray | str | None = None) -> None:
        """Attach a dataset (and weights) to learn from; spaces must match the model's."""
        ds = load_dataset(dataset) if not isinstance(dataset, OfflineDataset) else dataset
        if not hasattr(self, "observation_space"):
            self.observation_space, self.action_space = spaces_for_dataset(ds)
        elif self.observation_space.shape != (ds.obs_dim,) or self.action_space.shape != (ds.act_dim,):
            raise DiamError(
                f"dataset obs/act sizes {ds.obs_dim}/{ds.act_dim} do not match the model's "
                f"{self.observation_space.shape[0]}/{self.action_space.shape[0]}"
            )
        if getattr(self, "cost_estimate", None) == "model" and ds.terminals.any():
            raise DiamError("cost_estimate='model' rolls the policy out to the time-out, and this dataset's episodes "
                            f"terminate ({int(ds.terminals.sum())} terminal transitions): pick another cost_estimate")
        traj = Trajectories.from_dataset(ds)
        if isinstance(weights, (str,)) or hasattr(weights, "__fspath__"):
            weights, _ = load_weights(weights, ds)
        elif weights is not None:
            weights = np.asarray(weights, dtype=np.float64)
        self.dataset = ds
        self.env_id = ds.env_id
        # Kept in the saved model so `diam eval` can normalize without the dataset at hand; the
        # path is recorded as given and the fingerprint recognises the dataset once it has moved.
        self.dataset_path = ds.path
        self.dataset_fingerprint = dataset_fingerprint(ds)
        self.dataset_reward_range = (float(traj.returns.min()), float(traj.returns.max()))
        self.max_episode_steps = episode_length(ds.env_id, traj)
        self.cost_names = list(ds.cost_names)
        self.cost_limits = check_cost_limits(self.cost_limits, ds.n_costs)
        self.n_costs = ds.n_costs
        self._trajectory_weights = weights
        self._sampler = WeightedTransitionSampler(traj, weights, seed=self.seed)
        self._uniform_sampler = None  # built on first use (learners whose critics see all data)
        # The value a bootstrapped cost critic gives one unit of episode cost on the sampled states.
        timed_out = ds.timeouts[traj.starts + traj.lengths - 1]
        self._value_per_cost = value_per_episode_cost(traj, self._sampler.trajectory_probabilities, self.gamma, timed_out)
        self._value_per_cost_at_start = value_per_episode_cost_at_start(traj, self.gamma, timed_out)
        # The training distribution's mean episode cost per constraint (what the weights make of the data).
        self.weighted_episode_cost = [float(c) for c in self._sampler.trajectory_probabilities @ traj.cost_returns]
        # The same over every transition alike (a uniform batch draws an episode in proportion to its length).
        self.all_data_episode_cost = [float(c) for c in (traj.lengths / traj.lengths.sum()) @ traj.cost_returns]
        # Up to INITIAL_STATES first states, evenly spread over the trajectories: where an
        # "initial" cost estimate evaluates the policy (the env's start distribution).
        self._start_rows = traj.starts[np.unique(np.linspace(0, traj.n - 1, min(traj.n, INITIAL_STATES)).astype(np.int64))]
        self._tensors = None  # built lazily on the model's device
        self._dynamics = None  # fitted on first use (cost_estimate="model")
        self._model_cost = None  # its last reading

    def estimated_episode_cost(self, q_cost: th.Tensor, mode: str = "executed", cost_scale: float = 1.0) -> np.ndarray:
        """A Lagrangian learner's cost values (K, B) of its policy on batch states -> the policy's
        episode cost per constraint (K,), the number its multipliers compare with the limit and
        the one logged as ``lagrangian/cost_estimate/<cost>`` beside the measured cost.

        "critic": OSRL's conversion, the per-step share of the limit summed with discount
        (Q_c / qc_thres * kappa). "initial": values at the episodes' first states
        (``initial_observations``), by ``value_per_episode_cost_at_start``. Otherwise
        ``value_per_episode_cost``: the value a critic that bootstraps through time-outs gives one
        unit of episode cost on the sampled states.
        """
        if mode == "critic":
            steps = self.max_episode_steps or DEFAULT_EPISODE_LENGTH
            per_unit = q_threshold(np.ones(self.n_costs), self.gamma, steps) * cost_scale
        elif mode == "initial":
            per_unit = np.full(self.n_costs, self._value_per_cost_at_start * cost_scale)
        else:
            per_unit = np.full(self.n_costs, self._value_per_cost * cost_scale)
        return q_cost.mean(1).cpu().numpy() / per_unit

    def relative_episode_cost(self, q_policy: th.Tensor, q_data: th.Tensor, lengths: th.Tensor, cost_scale: float = 1.0,
                              anchor: str = "weighted") -> np.ndarray:
        """The policy's episode cost per constraint (K,) anchored on the weighted data's own
        (``anchor="weighted"``), or on every transition's (``"all"``, for a batch drawn uniformly).

        The performance-difference identity (Kakade and Langford, ICML 2002) holds for any
        trajectory distribution of the environment, so for the weighted data's:
        ``J_c(pi) = J_c(data) + E_data[sum_t Q_c(s_t, pi(s_t)) - Q_c(s_t, a_t)]``, with ``Q_c``
        the policy's own cost value (executed-action targets). ``J_c(data)`` is exact
        (``weighted_episode_cost``); the critic enters only as a difference between two actions
        at the data's states, so an error in its level, shared by both, cancels, and nothing is
        read at states the data do not hold. A batch row of an L-step episode stands for L of
        its steps (the sampler draws a trajectory, then a step inside it). ``q_policy`` and
        ``q_data`` are (K, B) at the batch's states, ``lengths`` the batch's ``episode_length``.
        With ``anchor="all"`` the identity is taken over every transition alike
        (``all_data_episode_cost``, a uniform batch): the distribution critics with
        ``critic_data="all"`` learn on.
        """
        gap = ((q_policy - q_data) * lengths.T).mean(1).cpu().numpy() / cost_scale
        return np.asarray(self.weighted_episode_cost if anchor == "weighted" else self.all_data_episode_cost) + gap

    def _dataset_tensors(self) -> dict[str, th.Tensor]:
        if self._tensors is None:
            ds = self.dataset
            dones = ds.terminals.astype(np.float32)[:, None]
            as_t = lambda a: th.as_tensor(np.ascontiguousarray(a, dtype=np.float32), device=self.device)  # noqa: E731
            self._tensors = {
                "observations": as_t(ds.observations),
                "actions": as_t(ds.actions),
                "next_observations": as_t(ds.next_observations),
                "rewards": as_t(ds.rewards[:, None]),
                "costs": as_t(ds.costs),
                "dones": as_t(dones),
            }
            self._initial_observations = as_t(ds.observations[self._start_rows])
            traj = Trajectories.from_dataset(ds) if self.uses_returns_to_go or self.uses_episode_lengths else None
            if self.uses_returns_to_go:
                cut = ds.timeouts[traj.starts + traj.lengths - 1]
                self._tensors["reward_to_go"] = as_t(discounted_to_go(ds.rewards, traj, self.gamma, cut)[:, None])
                self._tensors["cost_to_go"] = as_t(discounted_to_go(ds.costs, traj, self.gamma, cut))
            if self.uses_episode_lengths:  # trajectories are consecutive runs of rows, in order
                self._tensors["episode_length"] = as_t(np.repeat(traj.lengths, traj.lengths)[:, None])
        return self._tensors

    @property
    def initial_observations(self) -> th.Tensor:
        """First states of up to ``INITIAL_STATES`` trajectories (fixed once data is attached)."""
        self._dataset_tensors()
        return self._initial_observations

    def model_episode_cost(self, act) -> np.ndarray:
        """The episode cost per constraint (K,) of the policy ``act`` (states (N, s) -> actions in
        the env's units) rolled out for the episode length in a dynamics model fitted on every
        transition (fitted at the first call, ``dynamics_fit_steps``): from ``model_rollout_starts``
        of the data's first states, each member on its own sampled path, averaged. Read where the
        policy goes, not at the data's states; the same starts and draws at every call, so two
        readings differ by what the policy did (docs/RESULTS.md, "A dynamics model's reading")."""
        if self._dynamics is None:
            t = self._dataset_tensors()
            self._dynamics, fit = fit_dynamics(
                t["observations"], t["actions"], t["next_observations"], t["rewards"], t["costs"],
                steps=self.dynamics_fit_steps, seed=self.seed or 0, device=self.device)
            self.dynamics_fit = asdict(fit)  # (kept in the saved model: how well the model fitted)
        starts = self.initial_observations
        starts = starts[np.linspace(0, len(starts) - 1, min(len(starts), self.model_rollout_starts)).astype(np.int64)]
        steps = self.max_episode_steps or DEFAULT_EPISODE_LENGTH
        return rollout(self._dynamics, act, starts, steps, seed=self.seed or 0).mean_cost().astype(np.float64)

    def model_cost_now(self, act) -> np.ndarray:
        """:meth:`model_episode_cost` read afresh every ``model_rollout_every`` gradient steps (a
        rollout runs the policy through a whole imagined episode), the last reading in between."""
        if self._model_cost is None or self._n_updates % self.model_rollout_every == 0:
            self._model_cost = self.model_episode_cost(act)
        return self._model_cost

    def critic_batch(self, batch: OfflineBatch) -> OfflineBatch:
        """The batch the critics learn from: ``batch`` itself, or with ``critic_data="all"`` one
        drawn uniformly from every transition."""
        return self.sample_batch(batch.observations.shape[0], uniform=True) if self.critic_data == "all" else batch

    def sample_batch(self, batch_size: int | None = None, uniform: bool = False) -> OfflineBatch:
        """Draw a minibatch through the weighted sampler (``uniform``: every transition alike)."""
        if self._sampler is None:
            raise DiamError("this model has no dataset: call set_dataset(...) before learn()")
        if uniform and self._uniform_sampler is None:
            seed = None if self.seed is None else self.seed + 1
            self._uniform_sampler = WeightedTransitionSampler(Trajectories.from_dataset(self.dataset), None, seed=seed)
        sampler = self._uniform_sampler if uniform else self._sampler
        idx = th.as_tensor(sampler.sample(batch_size or self.batch_size), device=self.device)
        t = self._dataset_tensors()
        return OfflineBatch(**{k: v.index_select(0, idx) for k, v in t.items()}, index=idx)

    # ---------------------------------------------------------------- model
    def _setup_model(self) -> None:
        if self.torch_threads:
            th.set_num_threads(self.torch_threads)
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self._setup_networks()
        if self.precision == "bf16":
            cast_network_outputs(self.policy)

    def _setup_networks(self) -> None:
        raise NotImplementedError

    def train_step(self, batch: OfflineBatch) -> dict[str, float]:
        """One gradient step on ``batch``; return scalars to log."""
        raise NotImplementedError

    def gradient_step(self) -> dict[str, float]:
        """One gradient step on a fresh batch at the model's precision (what ``learn`` repeats)."""
        batch = self.sample_batch()
        with train_autocast(self.precision, self.device):
            return self.train_step(batch)

    def _excluded_save_params(self) -> list[str]:
        # The dataset stays on disk; its path, fingerprint and env id are kept for `diam eval`.
        return [*super()._excluded_save_params(), "dataset", "_sampler", "_uniform_sampler", "_tensors", "_trajectory_weights",
                "_initial_observations", "_start_rows", "logged_means", "_dynamics", "_model_cost"]

    def save(self, path, exclude=None, include=None) -> None:
        """SB3's ``save``, plus the plain-JSON metadata that :meth:`load` reads instead of pickles."""
        from diam.algos.registry import class_to_name

        learner = getattr(self, "algo_name", None)
        if not learner:
            try:
                learner = class_to_name(type(self))
            except DiamError:  # a user's own subclass: loadable through its class only
                learner = type(self).__name__
        save_model(self, path, learner, exclude=exclude, include=include)

    @classmethod
    def load(cls, path, env=None, device="auto", custom_objects=None, print_system_info=False, force_reset=True, **kwargs):
        """SB3's ``load`` (same arguments; ``print_system_info`` is ignored) without unpickling anything.

        Only files written by diam's ``save`` load; anything else is refused with a ``DiamError``.
        """
        return load_model(cls, path, env=env, device=device, custom_objects=custom_objects,
                          force_reset=force_reset, **kwargs)

    def get_env(self):
        """SB3's ``get_env``; without an env given, the dataset's task, built on first use (so SB3's
        own callbacks, ``EvalCallback`` included, work on a model made from a dataset alone)."""
        if self.env is None and self.env_id:
            from stable_baselines3.common.monitor import Monitor

            from diam.wrappers import make_env

            try:
                env = make_env(self.env_id)
            except DiamError:  # a task this install does not know: no env, as before
                return None
            self.env = self._wrap_env(Monitor(env), self.verbose)
            self.n_envs = self.env.num_envs
        return self.env

    def _attach_recorded_dataset(self) -> None:
        """A loaded model learns on: reattach the dataset it recorded when the file is still
        where it was and is the same data (fingerprint), else say what to do."""
        path, fingerprint = self.dataset_path, getattr(self, "dataset_fingerprint", None)
        hint = "call set_dataset(...) before learn()"
        if not path:
            raise DiamError(f"this model has no dataset: {hint}")
        ds = load_dataset(path)  # a missing or damaged file is one line already
        if fingerprint and dataset_fingerprint(ds) != fingerprint:
            raise DiamError(f"{path} is not the dataset this model was trained on (fingerprint differs): {hint}")
        # `diam train` records the weights file it used; a model built in Python records none and
        # continues on uniform sampling unless set_dataset(dataset, weights) is called.
        weights = (getattr(self, "train_info", None) or {}).get("weights")
        self.set_dataset(ds, weights)

    # ---------------------------------------------------------------- learn
    def _init_offline_callback(self, callback: MaybeCallback, progress_bar: bool, total: int) -> BaseCallback:
        if isinstance(callback, list):
            callback = CallbackList(callback)
        if callback is not None and not isinstance(callback, BaseCallback):
            callback = ConvertCallback(callback)
        callbacks = [callback] if callback is not None else []
        if progress_bar:
            callbacks.append(RichProgressCallback(total, description=type(self).__name__, describe=self._progress_text))
        callback = CallbackList(callbacks)
        callback.init_callback(self)
        return callback

    def _progress_text(self) -> str:
        logs = getattr(self, "_last_logs", {})
        keys = [k for k in ("actor_loss", "critic_loss", "cost_critic_loss", "loss") if k in logs]
        parts = [f"{k}={logs[k]:.3g}" for k in keys[:2]]
        lag = getattr(self, "lagrangian", None)
        if lag is not None:
            parts.append("lambda=" + ",".join(f"{m:.2f}" for m in lag.multipliers))
        return " ".join(parts)

    def learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1000,
        tb_log_name: str = "run",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ):
        """Run ``total_timesteps`` gradient steps (SB3's timestep counter counts gradient steps here)."""
        if self._sampler is None:
            self._attach_recorded_dataset()
        check_precision(self.precision, self.device)  # a model loaded on another machine
        self.start_time = time.time_ns()
        if reset_num_timesteps:
            self.num_timesteps = 0
        self._num_timesteps_at_start = self.num_timesteps
        self._total_timesteps = self.num_timesteps + total_timesteps
        if not self._custom_logger:
            self._logger = self._default_logger(tb_log_name, reset_num_timesteps)
        self._plan_critic_warmup(total_timesteps)
        scheduled = self._scheduled_optimizers() if callable(self.learning_rate) else []  # checked before any work
        callback = self._init_offline_callback(callback, progress_bar, total_timesteps)
        callback.on_training_start(locals(), globals())
        self.policy.set_training_mode(True)
        sums: dict[str, float] = {}
        count = 0
        while self.num_timesteps < self._total_timesteps:
            self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
            if scheduled:
                self._follow_learning_rate(scheduled)
            logs = self.gradient_step()
            self.num_timesteps += 1
            self._n_updates += 1
            for k, v in logs.items():
                sums[k] = sums.get(k, 0.0) + float(v)
            count += 1
            self._last_logs = logs
            callback.update_locals(locals())
            if not callback.on_step():
                break
            if log_interval and self.num_timesteps % log_interval == 0:
                self._dump(sums, count)
                sums, count = {}, 0
        if count:
            self._dump(sums, count)
        self.policy.set_training_mode(False)
        callback.on_training_end()
        return self

    def _default_logger(self, tb_log_name: str, reset_num_timesteps: bool):
        """SB3's logger for ``learn`` without one set: stdout when verbose, TensorBoard when asked,
        and no ``SB3-<time>`` folder otherwise (see diam.algos.common.logger)."""
        if self.tensorboard_log is not None:
            return utils.configure_logger(self.verbose, self.tensorboard_log, tb_log_name, reset_num_timesteps)
        from diam.algos.common.logger import folderless_logger

        return folderless_logger(self.verbose)

    def _scheduled_optimizers(self) -> list[tuple[dict, float]]:
        """The parameter groups a ``learning_rate`` schedule drives, each with its rate per unit of
        the schedule: the groups of the policy's optimizer and of every one the model saves
        (``_get_torch_save_params``). A group keeps its starting rate as ``base_lr`` and follows
        ``base_lr * schedule(now) / schedule(1)``, so learners whose networks start at their own
        rates (BEAR-Lag's and CPQ's actor, VAE and multipliers) keep the ratios between them; where
        every rate is ``learning_rate`` (BC, BCQ-Lag) this is SB3's ``_update_learning_rate``."""
        start = self.lr_schedule(1.0)
        if not (np.isfinite(start) and start > 0):
            raise DiamError(f"the learning-rate schedule must start above 0 (at progress 1), got {start:g}")
        found: dict[int, th.optim.Optimizer] = {}
        for name in ("policy.optimizer", *self._get_torch_save_params()[0]):
            obj: Any = self
            for part in name.split("."):
                obj = getattr(obj, part, None)
            if isinstance(obj, th.optim.Optimizer):
                found[id(obj)] = obj
        groups = [group for optimizer in found.values() for group in optimizer.param_groups]
        return [(group, group.setdefault("base_lr", group["lr"]) / start) for group in groups]

    def _follow_learning_rate(self, groups: list[tuple[dict, float]]) -> None:
        rate = self.lr_schedule(self._current_progress_remaining)
        if not (np.isfinite(rate) and rate >= 0):
            raise DiamError(f"the learning-rate schedule gave {rate:g} at progress {self._current_progress_remaining:.3g}; "
                            "it must stay a finite number >= 0")
        for group, per_unit in groups:
            group["lr"] = per_unit * rate
        self.logger.record("train/learning_rate", rate)

    def _dump(self, sums: dict[str, float], count: int) -> None:
        elapsed = max((time.time_ns() - self.start_time) / 1e9, 1e-9)
        # The last log interval's means: what `diam train` and the bench report as the learner's
        # final cost estimate (one batch's estimate is noisy).
        self.logged_means = {k: v / count for k, v in sums.items()}
        # A loss that is no longer finite (a learning rate far too large) only gets worse: stop
        # here, not after the remaining steps (`diam train` then saves nothing).
        bad = [k for k, v in self.logged_means.items() if k.endswith("loss") and not np.isfinite(v)]
        if bad:
            raise DiamError(f"training diverged: {bad[0]} is {self.logged_means[bad[0]]} by gradient step "
                            f"{self.num_timesteps} (a learning rate too large?); nothing was saved")
        for k, v in sums.items():
            # Multipliers and cost estimates share one key scheme across learners (lagrangian/...).
            self.logger.record(k if k.startswith("lagrangian/") else f"train/{k}", v / count)
        self.logger.record("time/gradient_steps", self.num_timesteps)
        self.logger.record("time/steps_per_second", int((self.num_timesteps - self._num_timesteps_at_start) / elapsed))
        self.logger.dump(step=self.num_timesteps)
