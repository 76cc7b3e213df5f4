"""A subprocess VecEnv whose workers can also run a whole rollout segment on their own.

SB3's :class:`SubprocVecEnv` is lockstep: every env step is one pipe round trip, and with
small networks and a fast simulator that round trip costs about as much as the step itself.
:class:`SegmentVecEnv` speaks the same protocol (so every VecEnv call, ``evaluate_policy`` and
PPOLag's ordinary rollout loop work on it) and adds :meth:`SegmentVecEnv.run_segments`: each
worker gets a :class:`~diam.algos.ppo_lag.policies.NumpyMlpActor` copy of the policy and its
share of the sampling noise, steps its env ``T`` times with no round trip, and answers with the
segment's arrays in one message. Finished episodes are streamed to the main process as they end
(written at once, so a kill loses at most the episodes of the last few dozen steps), and handed
on in a fixed order, (end step, env index), whatever order the workers' messages arrive in.
"""

from __future__ import annotations

import heapq
import multiprocessing as mp
import traceback
from multiprocessing.connection import wait as wait_for
from typing import Any, Callable

import numpy as np
from stable_baselines3.common.vec_env import SubprocVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper

from diam.collection.signals import die_with_parent, signals_deferred, signals_ignored

# Without an episode end, a worker reports its progress every this many steps, so the main
# process can write the other workers' episodes that end earlier (see _writable).
TICK_EVERY = 64


class _Worker:
    """The worker side: one env, its current observation, and the episode it is in."""

    def __init__(self, remote, env) -> None:
        self.remote = remote
        self.env = env
        self.obs: Any = None
        # Rows of the running episode from earlier segments (obs, clipped actions, rewards,
        # costs), or None when its start is unknown (lockstep steps were taken in it).
        self.carry: tuple[np.ndarray, ...] | None = None

    # -- the lockstep protocol (SB3's SubprocVecEnv commands) ---------------------------
    def handle(self, cmd: str, data: Any) -> bool:
        env = self.env
        if cmd == "step":
            obs, reward, terminated, truncated, info = env.step(data)
            done = terminated or truncated
            info["TimeLimit.truncated"] = truncated and not terminated
            reset_info: dict = {}
            if done:
                info["terminal_observation"] = obs
                obs, reset_info = env.reset()
            # A segment cannot record an episode it did not see from the start.
            self.carry = None if not done else ()
            self.obs = obs
            self.remote.send((obs, reward, done, info, reset_info))
        elif cmd == "reset":
            seed, options = data
            obs, reset_info = env.reset(seed=seed, **({"options": options} if options else {}))
            self.obs, self.carry = obs, ()
            self.remote.send((obs, reset_info))
        elif cmd == "segment":
            self.run_segment(**data)
        elif cmd == "render":
            self.remote.send(env.render())
        elif cmd == "get_spaces":
            self.remote.send((env.observation_space, env.action_space))
        elif cmd == "env_method":
            name, args, kwargs = data
            self.remote.send(env.get_wrapper_attr(name)(*args, **kwargs))
        elif cmd == "get_attr":
            self.remote.send(env.get_wrapper_attr(data))
        elif cmd == "has_attr":
            try:
                env.get_wrapper_attr(data)
                self.remote.send(True)
            except AttributeError:
                self.remote.send(False)
        elif cmd == "set_attr":
            setattr(env, data[0], data[1])
            self.remote.send(None)
        elif cmd == "is_wrapped":
            from stable_baselines3.common.env_util import is_wrapped

            self.remote.send(is_wrapped(env, data))
        elif cmd == "close":
            env.close()
            return False
        else:
            raise NotImplementedError(f"`{cmd}` is not implemented in the segment worker")
        return True

    # -- a whole segment ----------------------------------------------------------------
    def run_segment(self, actor, noise: np.ndarray, n_costs: int, record: bool, stop, row: int = 0, n_rows: int = 1) -> None:
        """Step ``len(noise)`` times with ``actor``; send ("ep", ...) at each episode end when
        ``record``, ("tick", n) now and then, and ("done", n, arrays) at the end (or as soon as
        ``stop`` is set, with the steps taken so far)."""
        env, remote = self.env, self.remote
        n_steps, act_dim = noise.shape
        space = env.observation_space
        low, high = env.action_space.low, env.action_space.high
        obs_buf = np.empty((n_steps, *space.shape), dtype=space.dtype)
        actions = np.empty((n_steps, act_dim), dtype=np.float32)
        clipped = np.empty((n_steps, act_dim), dtype=np.float32)
        values = np.empty(n_steps, dtype=np.float32)
        cost_values = np.empty((n_steps, n_costs), dtype=np.float32)
        log_probs = np.empty(n_steps, dtype=np.float32)
        rewards = np.empty(n_steps, dtype=np.float64)
        costs = np.empty((n_steps, n_costs), dtype=np.float64)
        dones = np.zeros(n_steps, dtype=bool)
        ends: list[tuple[int, bool, Any, dict]] = []  # (step, timeout, terminal obs, info)
        start = 0  # first row of the running episode in this segment
        last_report = 0
        # The actor sees a batch shaped as in the lockstep loop (one row per env, ours at
        # ``row``): BLAS then sums in the same order and the numbers are bit for bit the same.
        batch = np.zeros((n_rows, int(np.prod(space.shape))), dtype=np.float32)
        noise_batch = np.zeros((n_rows, act_dim), dtype=np.float32)
        obs = self.obs
        t = 0
        while t < n_steps:
            if stop.value:
                break
            batch[row] = obs
            noise_batch[row] = noise[t]
            a, v, cv, lp = actor(batch, noise_batch)
            actions[t], values[t], cost_values[t], log_probs[t] = a[row], v[row], cv[row], lp[row]
            act = np.clip(a[row], low, high)
            clipped[t] = act
            obs_buf[t] = obs
            obs, reward, terminated, truncated, info = env.step(act)
            rewards[t] = reward
            c = info.get("costs")
            if c is None:
                c = info.get("cost", 0.0)
            if np.size(c) != n_costs:
                raise ValueError(
                    f"the env reports {np.size(c)} cost(s) in info['costs'], PPOLag has {n_costs} cost limit(s)"
                )
            costs[t] = c
            if terminated or truncated:
                dones[t] = True
                timeout = bool(truncated and not terminated)
                info["TimeLimit.truncated"] = timeout
                ends.append((t, timeout, obs, info))
                if record and self.carry is not None:
                    remote.send(("ep", t + 1, t, self._episode(obs_buf, clipped, rewards, costs, start, t + 1, obs, timeout)))
                    last_report = t + 1
                self.carry = ()
                start = t + 1
                obs, _ = env.reset()
            t += 1
            if record and t - last_report >= TICK_EVERY:
                remote.send(("tick", t))
                last_report = t
        self.obs = obs
        if self.carry is not None:
            self.carry = self._rows(obs_buf, clipped, rewards, costs, start, t)
        remote.send(("done", t, {
            "observations": obs_buf[:t], "actions": actions[:t], "values": values[:t],
            "cost_values": cost_values[:t], "log_probs": log_probs[:t], "rewards": rewards[:t],
            "costs": costs[:t], "dones": dones[:t], "last_obs": obs,
            "ends": [(s, timeout, term_obs if timeout else None, info) for s, timeout, term_obs, info in ends],
        }))

    def _rows(self, obs_buf, clipped, rewards, costs, start: int, stop: int) -> tuple[np.ndarray, ...]:
        """The running episode's rows so far: the carry plus this segment's [start, stop)."""
        new = (
            np.asarray(obs_buf[start:stop], dtype=np.float32).reshape(stop - start, int(np.prod(obs_buf.shape[1:]))),
            clipped[start:stop],
            rewards[start:stop].astype(np.float32),
            costs[start:stop].astype(np.float32),
        )
        if not self.carry:
            return tuple(a.copy() for a in new)
        return tuple(np.concatenate([old, a]) for old, a in zip(self.carry, new))

    def _episode(self, obs_buf, clipped, rewards, costs, start, stop, terminal_obs, timeout) -> dict:
        obs, act, rew, cost = self._rows(obs_buf, clipped, rewards, costs, start, stop)
        next_obs = np.empty_like(obs)
        next_obs[:-1] = obs[1:]
        next_obs[-1] = np.asarray(terminal_obs, dtype=np.float32).reshape(-1)
        return {"observations": obs, "next_observations": next_obs, "actions": act, "rewards": rew,
                "costs": cost, "terminated": not timeout}


def _segment_worker(remote, parent_remote, env_fn_wrapper: CloudpickleWrapper, stop) -> None:
    from stable_baselines3.common.vec_env.patch_gym import _patch_env

    die_with_parent()
    parent_remote.close()
    worker = _Worker(remote, _patch_env(env_fn_wrapper.var()))
    while True:
        try:
            cmd, data = remote.recv()
        except (EOFError, KeyboardInterrupt):
            break
        if cmd == "segment":
            data = {**data, "stop": stop}
            try:
                worker.handle(cmd, data)
            except Exception:
                remote.send(("error", traceback.format_exc()))
            continue
        try:
            if not worker.handle(cmd, data):
                remote.close()
                break
        except (EOFError, BrokenPipeError, KeyboardInterrupt):
            break


class SegmentVecEnv(SubprocVecEnv):
    """:class:`SubprocVecEnv` plus :meth:`run_segments` (whole rollout segments per worker).

    ``supports_segments`` tells PPOLag it may use them; every other call is lockstep as in SB3.
    """

    supports_segments = True

    def __init__(self, env_fns: list[Callable], start_method: str | None = None) -> None:
        # SubprocVecEnv's attributes, with our worker (it does not let us pick the target).
        self.waiting = False
        self.closed = False
        if start_method is None:
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        ctx = mp.get_context(start_method)
        self._stop = ctx.RawValue("b", 0)
        self.remotes, self.work_remotes = zip(*[ctx.Pipe() for _ in env_fns])
        self.processes = []
        for work_remote, remote, env_fn in zip(self.work_remotes, self.remotes, env_fns):
            args = (work_remote, remote, CloudpickleWrapper(env_fn), self._stop)
            process = ctx.Process(target=_segment_worker, args=args, daemon=True)  # type: ignore[attr-defined]
            process.start()
            self.processes.append(process)
            work_remote.close()
        self.remotes[0].send(("get_spaces", None))
        observation_space, action_space = self.remotes[0].recv()
        VecEnv.__init__(self, len(env_fns), observation_space, action_space)

    def run_segments(
        self,
        actor,
        noise: np.ndarray,
        n_costs: int,
        on_episode: Callable[[int, int, dict], None] | None = None,
    ) -> list[dict]:
        """Run ``len(noise)`` steps in every worker, env ``i`` acting with ``noise[:, i]``.

        ``on_episode(env_index, step, episode)`` gets every episode that ends, in the order
        (step, env index), as soon as no earlier one can still arrive; ``episode`` has the
        recorder's fields (``observations``, ``next_observations`` with the terminal observation
        last, clipped ``actions``, ``rewards``, ``costs`` (L, K), ``terminated``). Episodes that
        began before the last reset are not reported (their start is unknown).

        Returns one dict per env: ``observations``, ``actions`` (as sampled), ``values``,
        ``cost_values``, ``log_probs``, ``rewards``, ``costs``, ``dones``, ``last_obs``, and
        ``ends``: (step, timeout, terminal observation if timeout else None, info) per episode
        end. On any exception (Ctrl-C included) the workers stop at their next step; after a
        KeyboardInterrupt every episode they finished is still handed to ``on_episode``.
        """
        n = self.num_envs
        assert noise.shape[1] == n, (noise.shape, n)
        self._stop.value = 0
        for i, remote in enumerate(self.remotes):
            remote.send(("segment", {"actor": actor, "noise": np.ascontiguousarray(noise[:, i]), "n_costs": int(n_costs),
                                     "record": on_episode is not None, "row": i, "n_rows": n}))
        progress = [0] * n
        results: list[dict | None] = [None] * n
        pending: list[tuple[int, int, dict]] = []
        errors: list[str] = []

        def receive(i: int) -> None:
            with signals_deferred():  # a whole message or none: a half-read one desyncs the pipe
                msg = self.remotes[i].recv()
            if msg[0] == "error":
                errors.append(msg[1])
                results[i] = {}
                progress[i] = np.inf
                return
            progress[i] = msg[1]
            if msg[0] == "ep":
                heapq.heappush(pending, (msg[2], i, msg[3]))
            elif msg[0] == "done":
                results[i] = msg[2]
                progress[i] = np.inf

        def flush(everything: bool = False) -> None:
            while pending and (everything or _writable(pending[0][0], pending[0][1], progress)):
                with signals_deferred():  # an episode taken off the heap is an episode handed on
                    t, i, ep = heapq.heappop(pending)
                    if on_episode is not None:
                        on_episode(i, t, ep)

        try:
            while any(r is None for r in results):
                index = {self.remotes[i]: i for i in range(n) if results[i] is None}
                for conn in wait_for(list(index)):
                    receive(index[conn])
                if errors:
                    raise RuntimeError(f"a segment worker failed:\n{errors[0]}")
                flush()
        except BaseException as exc:
            self._stop.value = 1
            with signals_ignored():
                while any(r is None for r in results):
                    index = {self.remotes[i]: i for i in range(n) if results[i] is None}
                    ready = wait_for(list(index), timeout=120)
                    if not ready:
                        raise RuntimeError("segment workers did not stop in 120 s") from exc
                    for conn in ready:
                        receive(index[conn])
                if isinstance(exc, KeyboardInterrupt):
                    flush(everything=True)
            raise
        flush(everything=True)
        return results  # type: ignore[return-value]


def _writable(t: int, i: int, progress: list) -> bool:
    """Can the episode that env ``i`` ended at step ``t`` go out in (step, env) order?

    Worker ``j``'s messages arrive in order and carry how many steps it has taken, so every
    episode it ended at a step < progress[j] is known. Earlier in the order are the episodes
    ending before ``t`` and those ending at ``t`` in envs with a smaller index.
    """
    return all(p >= t + (1 if j < i else 0) for j, p in enumerate(progress) if j != i)
