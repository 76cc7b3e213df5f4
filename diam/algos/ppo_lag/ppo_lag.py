"""PPO-Lagrangian on Stable-Baselines3, with K constraints.

PPO (Schulman et al. 2017) with the Lagrangian method for constrained MDPs (Altman 1999; Ray,
Achiam and Amodei 2019, "Benchmarking Safe Exploration in Deep RL"): a cost critic and cost
GAE per constraint, and the clipped surrogate applied to the combined advantage

    A = (A_r - sum_i lambda_i A_ci) / (1 + sum_i lambda_i)

(the rescaling keeps the step size steady as the multipliers grow). Each lambda_i follows a PID
controller on the mean episode cost against its limit (Stooke, Achiam and Abbeel, ICML 2020).
"""

from __future__ import annotations

import collections
from typing import Any, ClassVar, Sequence, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.utils import explained_variance, obs_as_tensor, safe_mean
from stable_baselines3.common.vec_env import VecEnv
from torch.nn import functional as F

from diam import checks
from diam.errors import DiamError
from diam.algos.ppo_lag.buffers import CostRolloutBuffer
from diam.algos.common.lagrangian import PIDLagrangian
from diam.algos.ppo_lag.fast_paths import FastPaths
from diam.algos.ppo_lag.fast_update import FlatMlpUpdate
from diam.algos.ppo_lag.policies import NumpyMlpActor, PPOLagPolicy

SelfPPOLag = TypeVar("SelfPPOLag", bound="PPOLag")


class PPOLag(FastPaths, PPO):
    """PPO-Lagrangian: ``PPOLag("MlpPolicy", env, cost_limit=[20.0])``.

    The env must report ``info["costs"]`` (a (K,) vector, as every diam task does) or a scalar
    ``info["cost"]``. ``cost_limit`` has one entry per constraint (a number is K = 1); it is a
    limit on the undiscounted episode cost. Every other argument is PPO's.

    :param cost_limit: episode-cost limit per constraint, each > 0.
    :param pid_kp, pid_ki, pid_kd: PID gains of the multiplier update (Stooke et al. 2020).
    :param init_multiplier: starting value of every multiplier.
    :param max_multiplier: upper bound of every multiplier.
    :param cost_vf_coef: weight of the cost critics' loss (default: ``vf_coef``).
    :param cost_gamma: discount of cost returns (default: ``gamma``).
    :param cost_names: names for logging (default: read ``cost_names`` from the env).
    :param fast_actor: act during rollouts with a numpy copy of the policy (plain MLP policies on
        CPU only; the same function, about 3x cheaper per step for these small networks).
    :param fast_update: run the minibatch update with hand-written gradients on flat buffers
        (:class:`~diam.algos.ppo_lag.fast_update.FlatMlpUpdate`: plain MLP trunks of the same
        shape, diagonal-Gaussian actions, Adam; the same loss and gradient to float rounding,
        several times cheaper per minibatch for small networks); otherwise autograd's.

    The loops here are SB3's, with costs added; the two fast paths (a rollout as one segment per
    env worker, the flat minibatch update) live in :class:`~diam.algos.ppo_lag.fast_paths.FastPaths`.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": PPOLagPolicy}  # type: ignore[assignment]
    policy: PPOLagPolicy
    rollout_buffer: CostRolloutBuffer

    def __init__(
        self,
        policy: str | type[PPOLagPolicy],
        env,
        cost_limit: float | Sequence[float] = 25.0,
        pid_kp: float = 0.05,
        pid_ki: float = 0.01,
        pid_kd: float = 0.05,
        init_multiplier: float = 0.0,
        max_multiplier: float = 100.0,
        cost_vf_coef: float | None = None,
        cost_gamma: float | None = None,
        cost_names: Sequence[str] | None = None,
        fast_actor: bool = True,
        fast_update: bool = True,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        limits = np.asarray(checks.cost_limits(cost_limit), dtype=np.float64)
        self.cost_limit = limits
        self.n_costs = int(limits.size)
        self.pid_kp, self.pid_ki, self.pid_kd = pid_kp, pid_ki, pid_kd
        self.init_multiplier, self.max_multiplier = init_multiplier, max_multiplier
        self.cost_vf_coef = cost_vf_coef
        self.cost_gamma = cost_gamma
        self.cost_names = list(cost_names) if cost_names is not None else None
        self.fast_actor = fast_actor
        self.fast_update = fast_update
        super().__init__(policy, env, _init_setup_model=False, **kwargs)
        if self.cost_names is None:
            self.cost_names = _env_cost_names(self.env, self.n_costs)
        if len(self.cost_names) != self.n_costs:
            raise ValueError(f"{len(self.cost_limit)} cost limits for {len(self.cost_names)} costs {self.cost_names}")
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self.rollout_buffer_class = CostRolloutBuffer
        self.rollout_buffer_kwargs = {
            **self.rollout_buffer_kwargs,
            "n_costs": self.n_costs,
            "cost_gamma": self.cost_gamma,
        }
        self.policy_kwargs = {**self.policy_kwargs, "n_costs": self.n_costs}
        if "optimizer_kwargs" not in self.policy_kwargs and self.policy_kwargs.get("optimizer_class", th.optim.Adam) is th.optim.Adam:
            # SB3's Adam settings (eps 1e-5); the fused kernel is the same update in one pass and
            # took 40% less CPU time in train() than the per-parameter loop with these small nets.
            self.policy_kwargs["optimizer_kwargs"] = {"eps": 1e-5, **({"fused": True} if _fused_adam_ok(self.device) else {})}
        super()._setup_model()
        # On load, the saved multiplier state arrives before _setup_model runs: keep it.
        current = getattr(self, "lagrangian", None)
        if current is None or current.n_constraints != self.n_costs:
            self.lagrangian = PIDLagrangian(
                self.cost_limit,
                kp=self.pid_kp,
                ki=self.pid_ki,
                kd=self.pid_kd,
                init_multiplier=self.init_multiplier,
                max_multiplier=self.max_multiplier,
            )
        self.ep_cost_buffer: collections.deque = collections.deque(maxlen=self._stats_window_size)
        self._rollout_ep_costs: list[np.ndarray] = []
        self._ep_cost_acc = np.zeros((self.n_envs, self.n_costs), dtype=np.float64)

    # -- public extras --------------------------------------------------------------------
    @property
    def multipliers(self) -> np.ndarray:
        """Current Lagrange multipliers, one per constraint."""
        return self.lagrangian.multipliers.copy()

    def set_cost_limit(self, cost_limit: float | Sequence[float]) -> None:
        """Change the limits (e.g. a schedule over training); the multipliers keep their state."""
        limits = np.asarray(checks.cost_limits(cost_limit, self.n_costs, broadcast=False), dtype=np.float64)
        self.cost_limit = limits
        self.lagrangian.set_cost_limits(limits)

    # -- rollout ------------------------------------------------------------------------
    def _costs_from_infos(self, infos: list[dict]) -> np.ndarray:
        costs = np.empty((len(infos), self.n_costs), dtype=np.float64)
        for i, info in enumerate(infos):
            c = info.get("costs")
            if c is None:
                c = info.get("cost", 0.0)
            if np.size(c) != self.n_costs:
                raise ValueError(
                    f"the env reports {np.size(c)} cost(s) in info['costs'], PPOLag has {self.n_costs} cost limit(s)"
                )
            costs[i] = c
        return costs

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        rollout_buffer: RolloutBuffer,
        n_rollout_steps: int,
    ) -> bool:
        """SB3's rollout loop, also reading ``info["costs"]`` and the cost critics.

        Local names match SB3's (``new_obs``, ``rewards``, ``dones``, ``infos``,
        ``clipped_actions``) so callbacks such as the episode recorder work unchanged;
        ``costs`` (n_envs, K) is added.
        """
        assert self._last_obs is not None, "No previous observation was provided"
        assert isinstance(rollout_buffer, CostRolloutBuffer)
        self.policy.set_training_mode(False)
        n_steps = 0
        rollout_buffer.reset()
        if self.use_sde:
            self.policy.reset_noise(env.num_envs)
        callback.on_rollout_start()
        box = isinstance(self.action_space, spaces.Box)
        low, high = (self.action_space.low, self.action_space.high) if box else (None, None)
        # The policy's weights only change in train(): act with a numpy copy of them.
        actor = NumpyMlpActor.from_policy(self.policy) if self.fast_actor and self.device.type == "cpu" else None
        if actor is not None and getattr(env, "supports_segments", False):
            return self._collect_segments(env, callback, rollout_buffer, n_rollout_steps, actor)
        segments = n_env_steps = None  # (set by the segment path; callbacks read them from locals)

        while n_steps < n_rollout_steps:
            if self.use_sde and self.sde_sample_freq > 0 and n_steps % self.sde_sample_freq == 0:
                self.policy.reset_noise(env.num_envs)
            if actor is not None:
                actions, values, cost_values, log_probs = actor(self._last_obs)
            else:
                with th.no_grad():
                    obs_tensor = obs_as_tensor(self._last_obs, self.device)  # type: ignore[arg-type]
                    actions, values, cost_values, log_probs = self.policy.forward_with_costs(obs_tensor)
                actions = actions.cpu().numpy()
            clipped_actions = actions
            if box:
                if self.policy.squash_output:
                    clipped_actions = self.policy.unscale_action(clipped_actions)
                else:
                    clipped_actions = np.clip(actions, low, high)

            new_obs, rewards, dones, infos = env.step(clipped_actions)
            costs = self._costs_from_infos(infos)
            self.num_timesteps += env.num_envs

            callback.update_locals(locals())
            if not callback.on_step():
                return False

            self._update_info_buffer(infos, dones)
            self._track_episode_costs(costs, dones)
            n_steps += 1

            if isinstance(self.action_space, spaces.Discrete):
                actions = actions.reshape(-1, 1)

            # Bootstrap reward and cost values at time-limit ends (SB3 issue #633).
            cost_rewards = costs.astype(np.float32)
            for idx in np.flatnonzero(dones):
                info = infos[idx]
                if info.get("terminal_observation") is not None and info.get("TimeLimit.truncated", False):
                    terminal_obs = self.policy.obs_to_tensor(info["terminal_observation"])[0]
                    with th.no_grad():
                        v, cv = self.policy.predict_values_with_costs(terminal_obs)  # type: ignore[arg-type]
                    rewards[idx] += self.gamma * v[0].item()
                    cost_gamma = self.gamma if self.cost_gamma is None else self.cost_gamma
                    cost_rewards[idx] += cost_gamma * cv[0].cpu().numpy()

            if actor is not None:
                rollout_buffer.add_numpy(
                    self._last_obs, actions, rewards, self._last_episode_starts, values, log_probs, cost_rewards, cost_values
                )
            else:
                rollout_buffer.add_costs(cost_rewards, cost_values)
                rollout_buffer.add(
                    self._last_obs,  # type: ignore[arg-type]
                    actions,
                    rewards,
                    self._last_episode_starts,  # type: ignore[arg-type]
                    values,
                    log_probs,
                )
            self._last_obs = new_obs  # type: ignore[assignment]
            self._last_episode_starts = dones

        values, cost_values = self._finish_rollout(rollout_buffer, new_obs, dones)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def _finish_rollout(self, buf: CostRolloutBuffer, new_obs, dones: np.ndarray):
        """Both rollout paths end alike: bootstrap from the last observation, GAE, multipliers.
        Returns the last values (kept in the caller's locals for callbacks, as SB3 does)."""
        with th.no_grad():
            values, cost_values = self.policy.predict_values_with_costs(obs_as_tensor(new_obs, self.device))  # type: ignore[arg-type]
        buf.compute_returns_and_advantage(last_values=values, dones=dones, last_cost_values=cost_values)
        self._update_multipliers()
        return values, cost_values

    def _track_episode_costs(self, costs: np.ndarray, dones: np.ndarray) -> None:
        self._ep_cost_acc += costs
        for idx in np.flatnonzero(dones):
            ep = self._ep_cost_acc[idx].copy()
            self._rollout_ep_costs.append(ep)
            self.ep_cost_buffer.append(ep)
            self._ep_cost_acc[idx] = 0.0

    def _update_multipliers(self) -> None:
        # The PID reads the episodes that ended in this rollout; with none (episodes longer
        # than a rollout) the multipliers hold.
        if self._rollout_ep_costs:
            self.lagrangian.update(np.mean(self._rollout_ep_costs, axis=0))
            self._rollout_ep_costs = []

    def _setup_learn(self, total_timesteps, callback=None, reset_num_timesteps=True, tb_log_name="run", progress_bar=False):
        custom = self._custom_logger
        if not custom and self.tensorboard_log is None:
            # SB3's default would make an empty tempdir/SB3-<time> folder on every learn.
            from diam.algos.common.logger import folderless_logger

            self.set_logger(folderless_logger(self.verbose))
        try:
            out = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        finally:
            self._custom_logger = custom
        if reset_num_timesteps or self._ep_cost_acc.shape[0] != self.n_envs:
            # The env was reset: costs of unfinished episodes start over.
            self._ep_cost_acc = np.zeros((self.n_envs, self.n_costs), dtype=np.float64)
        return out

    # -- update -------------------------------------------------------------------------
    def train(self) -> None:
        """PPO's update with the Lagrangian advantage and the cost critics' loss.

        Same maths as SB3's ``PPO.train``; the rollout is turned into tensors once per update
        and minibatches are index views of them, and losses are summed as tensors and read
        out once at the end (SB3 converts and syncs per minibatch, which dominates with
        small networks on a CPU). With ``fast_update`` and a plain MLP policy the minibatch
        step is :class:`FlatMlpUpdate` (the same loss and gradient, hand-written, on flat
        buffers); otherwise it is autograd's.
        """
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        clip_range_vf = None
        if self.clip_range_vf is not None:
            clip_range_vf = self.clip_range_vf(self._current_progress_remaining)  # type: ignore[operator]
        data = self._rollout_tensors()
        flat = FlatMlpUpdate.build(self.policy, self.policy.optimizer) if self.fast_update else None
        if flat is not None:
            sums, n_batches, loss = self._train_flat(flat, data, clip_range, clip_range_vf)
        else:
            sums, n_batches, loss = self._train_autograd(data, clip_range, clip_range_vf)
        self._log_train(sums, n_batches, loss, clip_range, clip_range_vf)
        self._check_finite()

    def _check_finite(self) -> None:
        """A learning rate too large (collect --lr 1e30) leaves NaN or inf in the networks after one
        update, and the next rollout fed NaN actions to the env (Bullet fails on a bare assert).
        Stop where they first appear, before any rollout of this policy: the episodes recorded so
        far stay, and the last agent saved is the one before this update."""
        if not all(bool(th.isfinite(p).all()) for p in self.policy.parameters()):
            lr = self.policy.optimizer.param_groups[0]["lr"]
            raise DiamError(f"PPO-Lagrangian diverged: its networks hold NaN or inf after the update at "
                            f"{self.num_timesteps} env steps (is the learning rate {lr:g} too large?)")

    def _minibatch_advantages(self, advantages: th.Tensor, cost_adv: th.Tensor, lambdas: th.Tensor, scale: float) -> th.Tensor:
        if self.normalize_advantage and len(advantages) > 1:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
            cost_adv = (cost_adv - cost_adv.mean(dim=0)) / (cost_adv.std(dim=0) + 1e-8)
        # Lagrangian advantage, rescaled by 1 / (1 + sum lambda).
        return (advantages - cost_adv @ lambdas) * scale

    def _train_autograd(self, data: dict, clip_range: float, clip_range_vf: float | None):
        cost_vf_coef = self.vf_coef if self.cost_vf_coef is None else self.cost_vf_coef
        lambdas = th.as_tensor(self.lagrangian.multipliers, dtype=th.float32, device=self.device)
        scale = 1.0 / (1.0 + float(self.lagrangian.multipliers.sum()))
        n = data["advantages"].shape[0]
        batch_size = self.batch_size or n
        discrete = isinstance(self.action_space, spaces.Discrete)
        sums = th.zeros(6, device=self.device)  # pg, value, cost value, entropy, clip fraction, kl
        n_batches = 0
        approx_kl_divs: list[float] = []
        continue_training = True
        loss = th.zeros((), device=self.device)
        params = list(self.policy.parameters())
        for epoch in range(self.n_epochs):
            order = th.as_tensor(np.random.permutation(n), device=self.device)
            # One gather per tensor and epoch; minibatches are then slices (views) of it.
            shuffled = {key: value[order] for key, value in data.items()}
            for start in range(0, n, batch_size):
                idx = slice(start, start + batch_size)
                obs = shuffled["observations"][idx]
                actions = shuffled["actions"][idx]
                if discrete:
                    actions = actions.long().flatten()
                values, cost_values, log_prob, entropy = self.policy.evaluate_actions_with_costs(obs, actions)
                values = values.flatten()
                advantages = self._minibatch_advantages(shuffled["advantages"][idx], shuffled["cost_advantages"][idx], lambdas, scale)

                old_log_prob = shuffled["log_probs"][idx]
                log_ratio = log_prob - old_log_prob
                ratio = th.exp(log_ratio)
                policy_loss_1 = advantages * ratio
                policy_loss_2 = advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
                policy_loss = -th.min(policy_loss_1, policy_loss_2).mean()

                returns, cost_returns = shuffled["returns"][idx], shuffled["cost_returns"][idx]
                if clip_range_vf is None:
                    values_pred, cost_values_pred = values, cost_values
                else:
                    old_values, old_cost_values = shuffled["values"][idx], shuffled["cost_values"][idx]
                    values_pred = old_values + th.clamp(values - old_values, -clip_range_vf, clip_range_vf)
                    cost_values_pred = old_cost_values + th.clamp(cost_values - old_cost_values, -clip_range_vf, clip_range_vf)
                value_loss = F.mse_loss(returns, values_pred)
                cost_value_loss = F.mse_loss(cost_returns, cost_values_pred)
                entropy_loss = -th.mean(-log_prob) if entropy is None else -th.mean(entropy)
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss + cost_vf_coef * cost_value_loss

                with th.no_grad():
                    approx_kl_div = th.mean((ratio - 1) - log_ratio)
                    clip_fraction = th.mean((th.abs(ratio - 1) > clip_range).float())
                    sums += th.stack([policy_loss, value_loss, cost_value_loss, entropy_loss, clip_fraction, approx_kl_div]).detach()
                n_batches += 1
                if self.target_kl is not None:
                    kl = float(approx_kl_div)
                    approx_kl_divs.append(kl)
                    if kl > 1.5 * self.target_kl:
                        continue_training = False
                        if self.verbose >= 1:
                            print(f"Early stopping at step {epoch} due to reaching max kl: {kl:.2f}")
                        break

                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(params, self.max_grad_norm, foreach=True)
                self.policy.optimizer.step()
            self._n_updates += 1
            if not continue_training:
                break

        return sums, n_batches, loss

    def _log_train(self, sums: th.Tensor, n_batches: int, loss: th.Tensor, clip_range: float, clip_range_vf: float | None) -> None:
        means = (sums / max(n_batches, 1)).cpu().numpy()
        explained_var = explained_variance(self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten())
        self.logger.record("train/policy_gradient_loss", float(means[0]))
        self.logger.record("train/value_loss", float(means[1]))
        self.logger.record("train/cost_value_loss", float(means[2]))
        self.logger.record("train/entropy_loss", float(means[3]))
        self.logger.record("train/clip_fraction", float(means[4]))
        self.logger.record("train/approx_kl", float(means[5]))
        self.logger.record("train/loss", loss.item())
        self.logger.record("train/explained_variance", explained_var)
        if hasattr(self.policy, "log_std"):
            self.logger.record("train/std", th.exp(self.policy.log_std).mean().item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
        if clip_range_vf is not None:
            self.logger.record("train/clip_range_vf", clip_range_vf)

    def _rollout_tensors(self) -> dict[str, th.Tensor]:
        buf = self.rollout_buffer
        k = self.n_costs

        def flat(a: np.ndarray, tail: tuple = ()) -> th.Tensor:
            a = a.swapaxes(0, 1).reshape(-1, *tail) if not buf.generator_ready else a.reshape(-1, *tail)
            return th.as_tensor(np.ascontiguousarray(a), device=self.device)

        obs = flat(buf.observations, buf.obs_shape)
        if obs.dtype == th.float64:
            obs = obs.float()
        return {
            "observations": obs,
            "actions": flat(buf.actions, (buf.action_dim,)).float(),
            "values": flat(buf.values),
            "log_probs": flat(buf.log_probs),
            "advantages": flat(buf.advantages),
            "returns": flat(buf.returns),
            "cost_values": flat(buf.cost_values, (k,)),
            "cost_advantages": flat(buf.cost_advantages, (k,)),
            "cost_returns": flat(buf.cost_returns, (k,)),
        }

    def dump_logs(self, iteration: int = 0) -> None:
        assert self.cost_names is not None
        for i, name in enumerate(self.cost_names):
            # The same keys as the offline learners; the cost the PID sees is the episodes' mean.
            self.logger.record(f"lagrangian/multiplier/{name}", float(self.lagrangian.multipliers[i]))
            self.logger.record(f"lagrangian/cost_limit/{name}", float(self.cost_limit[i]))
            if len(self.ep_cost_buffer) > 0:
                mean_cost = safe_mean([c[i] for c in self.ep_cost_buffer])
                self.logger.record(f"rollout/ep_cost_mean_{name}", mean_cost)
                self.logger.record(f"lagrangian/cost_estimate/{name}", mean_cost)
        super().dump_logs(iteration)

    def learn(  # type: ignore[override]
        self: SelfPPOLag,
        total_timesteps: int,
        callback=None,
        log_interval: int = 1,
        tb_log_name: str = "PPOLag",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfPPOLag:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_rollout_ep_costs", "_ep_cost_acc", "ep_cost_buffer"]

    def save(self, path, exclude=None, include=None) -> None:
        """SB3's ``save``, plus the plain-JSON metadata that :meth:`load` reads instead of pickles."""
        from diam.algos.common.serialization import save_model

        save_model(self, path, "ppo-lag", exclude=exclude, include=include)

    @classmethod
    def load(cls, path, env=None, device="auto", custom_objects=None, print_system_info=False, force_reset=True, **kwargs):
        """SB3's ``load`` (``print_system_info`` is ignored) that never unpickles: a file not written
        by diam's ``save``, or a damaged one, is refused with a ``DiamError``."""
        from diam.algos.common.serialization import load_model

        return load_model(cls, path, env=env, device=device, custom_objects=custom_objects,
                          force_reset=force_reset, **kwargs)


def _fused_adam_ok(device) -> bool:
    try:
        th.optim.Adam([th.zeros(1, device=device, requires_grad=True)], fused=True)
        return True
    except (RuntimeError, TypeError, ValueError):
        return False


def _env_cost_names(env: VecEnv | None, n_costs: int) -> list[str]:
    if env is not None:
        try:
            names = list(env.get_attr("cost_names", indices=[0])[0])
            if len(names) == n_costs:
                return names
        except (AttributeError, IndexError):
            pass
    return ["cost"] if n_costs == 1 else [f"cost_{i}" for i in range(n_costs)]
