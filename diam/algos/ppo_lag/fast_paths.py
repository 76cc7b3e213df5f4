"""PPO-Lagrangian's two fast paths, beside SB3's loops in :mod:`diam.algos.ppo_lag.ppo_lag`.

Both compute what the plain loops compute (tested against them): a rollout collected as one
segment per env worker instead of a pipe round trip per step, and the minibatch update on flat
buffers with hand-written gradients (:class:`~diam.algos.ppo_lag.fast_update.FlatMlpUpdate`)
instead of autograd's. :class:`FastPaths` is a mixin of :class:`~diam.algos.ppo_lag.ppo_lag.PPOLag`
and reads its attributes.
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from diam.algos.ppo_lag.buffers import CostRolloutBuffer
from diam.algos.ppo_lag.fast_update import FlatMlpUpdate
from diam.algos.ppo_lag.policies import NumpyMlpActor


class FastPaths:
    """``_collect_segments`` and ``_train_flat`` of PPOLag."""

    def _collect_segments(
        self, env, callback: BaseCallback, rollout_buffer: CostRolloutBuffer, n_rollout_steps: int, actor: NumpyMlpActor
    ) -> bool:
        """The rollout as one segment per worker: same maths and data as the loop in
        :meth:`collect_rollouts`, without a pipe round trip per step.

        ``env`` is any VecEnv with ``supports_segments`` and ``run_segments`` (diam's is
        :class:`diam.collection.segment_env.SegmentVecEnv`; the learner does not import it).
        The sampling noise is drawn here, in the order the step loop draws it, so a seed gives
        the same rollout whatever the workers' timing. Callbacks that have a
        ``record_episode(episode)`` method get every finished episode as it arrives (see
        ``run_segments``); ``on_step`` is called once per segment, with ``segments`` (the
        workers' arrays) and ``n_env_steps`` in the locals.
        """
        n, T = env.num_envs, n_rollout_steps
        act_dim = int(np.prod(self.action_space.shape))
        noise = np.random.standard_normal((T, n, act_dim)).astype(np.float32)
        listeners = [cb for cb in _flat_callbacks(callback) if hasattr(cb, "record_episode")]

        def on_episode(i: int, t: int, episode: dict) -> None:
            for cb in listeners:
                cb.record_episode(episode)

        try:
            segments = env.run_segments(actor, noise, self.n_costs, on_episode if listeners else None)
        except BaseException:
            self._last_obs = None  # the workers stopped mid-segment: the next learn() resets them
            raise

        buf = rollout_buffer
        assert buf.buffer_size == T and buf.n_envs == n
        gamma = self.gamma
        cost_gamma = self.gamma if self.cost_gamma is None else self.cost_gamma
        ends = []  # (step, env, info, episode cost)
        for i, seg in enumerate(segments):
            rewards = seg["rewards"].copy()
            cost_rewards = seg["costs"].astype(np.float32)
            # Bootstrap reward and cost values at time-limit ends (SB3 issue #633).
            for t, timeout, terminal_obs, _ in seg["ends"]:
                if timeout and terminal_obs is not None:
                    with th.no_grad():
                        v, cv = self.policy.predict_values_with_costs(self.policy.obs_to_tensor(terminal_obs)[0])  # type: ignore[arg-type]
                    rewards[t] += gamma * v[0].item()
                    cost_rewards[t] += cost_gamma * cv[0].cpu().numpy()
            buf.observations[:, i] = seg["observations"].reshape(T, *buf.obs_shape)
            buf.actions[:, i] = seg["actions"].reshape(T, buf.action_dim)
            buf.rewards[:, i] = rewards
            buf.episode_starts[0, i] = self._last_episode_starts[i]
            buf.episode_starts[1:, i] = seg["dones"][:-1]
            buf.values[:, i] = seg["values"]
            buf.log_probs[:, i] = seg["log_probs"]
            buf.cost_rewards[:, i] = cost_rewards
            buf.cost_values[:, i] = seg["cost_values"]
            # Episode costs, summed step by step as the loop does.
            start = 0
            for t, _, _, info in seg["ends"]:
                ep = np.cumsum(np.concatenate([self._ep_cost_acc[i][None], seg["costs"][start : t + 1]]), axis=0)[-1]
                ends.append((t, i, info, ep))
                self._ep_cost_acc[i] = 0.0
                start = t + 1
            if start < T:
                self._ep_cost_acc[i] = np.cumsum(np.concatenate([self._ep_cost_acc[i][None], seg["costs"][start:]]), axis=0)[-1]
        buf.pos, buf.full = T, True
        ends.sort(key=lambda e: (e[0], e[1]))
        for _, _, _, ep in ends:
            self._rollout_ep_costs.append(ep)
            self.ep_cost_buffer.append(ep)
        if ends:
            self._update_info_buffer([e[2] for e in ends], np.ones(len(ends), dtype=bool))
        self.num_timesteps += T * n
        new_obs = np.stack([seg["last_obs"] for seg in segments])
        dones = np.array([bool(seg["dones"][-1]) for seg in segments])
        n_env_steps = T * n
        self._last_obs = new_obs  # type: ignore[assignment]
        self._last_episode_starts = dones
        callback.update_locals(locals())
        if not callback.on_step():
            return False

        values, cost_values = self._finish_rollout(buf, new_obs, dones)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def _train_flat(self, flat: FlatMlpUpdate, data: dict, clip_range: float, clip_range_vf: float | None):
        cost_vf_coef = self.vf_coef if self.cost_vf_coef is None else self.cost_vf_coef
        scale = 1.0 / (1.0 + float(self.lagrangian.multipliers.sum()))
        # A = (A_r - lambda . A_c) * scale as one product with [1, -lambda] * scale.
        weights = th.as_tensor(np.concatenate([[1.0], -self.lagrangian.multipliers]) * scale, dtype=th.float32, device=self.device)
        cat = lambda a, b: th.cat([data[a].unsqueeze(1), data[b]], dim=1)  # noqa: E731
        data = {
            "observations": data["observations"],
            "actions": data["actions"],
            "log_probs": data["log_probs"],
            "advantages": cat("advantages", "cost_advantages"),
            "returns": cat("returns", "cost_returns"),
            "values": cat("values", "cost_values"),
        }
        n = data["advantages"].shape[0]
        batch_size = self.batch_size or n
        flat.begin(clip_range, clip_range_vf, self.vf_coef, cost_vf_coef, self.ent_coef, self.max_grad_norm)
        eps = th.tensor(1e-8, device=self.device)
        stats, entropies, sizes = [], [], []
        continue_training = True
        for epoch in range(self.n_epochs):
            order = th.as_tensor(np.random.permutation(n), device=self.device)
            shuffled = [value[order] for value in data.values()]
            for start in range(0, n, batch_size):
                obs, actions, old_log_prob, adv, returns, old_values = (v[start : start + batch_size] for v in shuffled)
                b = obs.shape[0]
                if self.normalize_advantage and b > 1:
                    std, mean = th.std_mean(adv, dim=0)
                    adv = (adv - mean).div_(std.add_(eps)) @ weights
                else:
                    adv = adv @ weights
                sums, entropy = flat.minibatch(obs, actions, old_log_prob, adv, returns, old_values)
                stats.append(sums)
                entropies.append(entropy)
                sizes.append(b)
                if self.target_kl is not None:
                    kl = float(sums[1]) / b
                    if kl > 1.5 * self.target_kl:
                        continue_training = False
                        if self.verbose >= 1:
                            print(f"Early stopping at step {epoch} due to reaching max kl: {kl:.2f}")
                        break
                flat.clip_and_step()
            self._n_updates += 1
            if not continue_training:
                break
        flat.store()
        if not stats:
            return th.zeros(6, device=self.device), 0, th.zeros((), device=self.device)
        per_batch = flat.loss_stats(th.stack(stats), th.stack(entropies), th.tensor(sizes, dtype=th.float32, device=self.device))
        pg, vl, cvl, ent = per_batch[-1, :4]
        loss = pg + self.ent_coef * ent + self.vf_coef * vl + cost_vf_coef * cvl
        return per_batch.sum(dim=0), len(stats), loss


def _flat_callbacks(callback: BaseCallback) -> list[BaseCallback]:
    from stable_baselines3.common.callbacks import CallbackList

    if isinstance(callback, CallbackList):
        return [c for cb in callback.callbacks for c in _flat_callbacks(cb)]
    return [callback]
