"""``diam collect`` as a library call: train PPO-Lagrangian and log every finished episode.

Coverage follows DSRL (Liu et al. 2023, "Datasets and Benchmarks for Offline Safe RL"): their
data come from online agents trained under many cost limits so the dataset spans the
reward-cost plane. Here a cost-limit *schedule* splits the step budget into stages; in
``continue`` mode one agent sees the limits in turn (loose limits first give the tempting
high-reward, high-cost episodes, tight limits later the conservative ones), in ``restart`` mode
each stage is a fresh agent (several runs appended to one file).
"""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from diam.errors import DiamError

# -- envs ---------------------------------------------------------------------------------
def _worker_env(task_id: str):
    """Build one monitored env; in a SubprocVecEnv worker also pin torch to one thread and
    leave Ctrl-C to the main process, which closes the writer and the workers in order."""
    import sys

    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    import multiprocessing as mp

    if mp.parent_process() is not None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    from stable_baselines3.common.monitor import Monitor

    from diam.wrappers import make_env

    return Monitor(make_env(task_id))


def make_vec_env(task_id: str, n_envs: int, start_method: str | None = None):
    """One env in-process (no IPC cost), several in worker processes to use every core: a
    :class:`SegmentVecEnv`, where PPOLag runs each rollout as one segment per worker."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from diam.collection.segment_env import SegmentVecEnv

    fns = [partial(_worker_env, task_id) for _ in range(n_envs)]
    if n_envs == 1:
        return DummyVecEnv(fns)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if start_method is None:
        import multiprocessing as mp

        # fork: workers inherit the imported modules (torch, SB3, pybullet's Python side) and
        # start in well under a second; forkserver/spawn re-import torch in every worker. Safe
        # here because no env and no torch op exists in this process yet.
        start_method = "fork" if "fork" in mp.get_all_start_methods() else None
    return SegmentVecEnv(fns, start_method=start_method)


# -- the run (settings checked by diam.pipeline.CollectSettings) -------------------------
@dataclass
class CollectResult:
    out: Path
    agent_path: Path
    n_episodes: int
    n_transitions: int
    env_steps: int
    seconds: float
    interrupted: bool
    multipliers: list[float]
    cost_names: list[str]
    save_seconds: float = 0.0  # of ``seconds``, spent saving the agent (after every update)
    n_saves: int = 0

    @property
    def steps_per_second(self) -> float:
        return self.env_steps / max(self.seconds, 1e-9)


class _Run:
    """One run's bookkeeping: the record saved with the agent and the file's ``runs`` entry."""

    def __init__(self, plan, writer, recorder, agent_path: Path, attrs: dict, model) -> None:
        from diam.collection.progress import close_killed_runs

        self.plan, self.writer, self.recorder, self.agent_path = plan, writer, recorder, agent_path
        self.index = plan.run
        self.stage, self.stage_t0 = plan.stage, model.num_timesteps if model is not None else 0
        self.seed = 0
        self.trained_before = 0  # steps this run trained in its earlier stages
        self.trained_saved = 0  # steps this run trained up to the last save
        self.save_seconds, self.saves = 0.0, 0
        self.entry = {**attrs, "run": self.index, "first_row": writer.n, "first_episode": plan.n_episodes,
                      "first_step": plan.steps_done, "seeds": [],
                      "episodes": 0, "transitions": 0, "env_steps": 0, "trained_steps": 0, "end": "running"}
        earlier = writer.attr("runs", [])[:-1]  # the writer appended ``attrs`` for this run
        self.earlier = close_killed_runs(earlier, plan)
        self._write_entry()

    def start_stage(self, stage: int, seed: int, model) -> None:
        self.stage, self.seed, self.stage_t0 = stage, seed, model.num_timesteps
        self.entry["seeds"].append(seed)

    def _trained(self, model) -> int:
        return self.trained_before + model.num_timesteps - self.stage_t0

    def steps_done(self, model) -> int:
        """Env steps of the schedule trained, this run and the earlier ones."""
        return self.plan.steps_done + self._trained(model)

    def save(self, model) -> None:
        """Save the agent with where the run stands, and update the run's entry in the file."""
        from diam.collection.progress import Progress, save_agent

        t0 = time.perf_counter()
        progress = Progress(
            run=self.index,
            seed=self.seed,
            stage=self.stage,
            steps_done=self.steps_done(model),
            dataset_episodes=self.plan.n_episodes + self.recorder.n_episodes,
            dataset_transitions=self.writer.n,
        )
        save_agent(model, self.agent_path, progress)
        self.trained_saved = self._trained(model)
        self._write_entry()
        self.saves += 1
        self.save_seconds += time.perf_counter() - t0

    def end_stage(self, model) -> None:
        """The stage's last update is saved too (the checkpoint callback saves before rollouts)."""
        self.trained_before = self._trained(model)
        self.stage_t0 = model.num_timesteps
        self.save(model)

    def _write_entry(self, end: str = "running") -> None:
        rec = self.recorder
        self.entry.update(
            episodes=rec.n_episodes,
            transitions=rec.n_transitions,
            # Segment workers report their steps once per segment: an interrupted one left its
            # finished episodes but not its step count.
            env_steps=max(rec.n_steps_seen, rec.n_transitions),
            trained_steps=self.trained_saved,
            save_seconds=round(self.save_seconds, 3),
            end=end,
        )
        self.writer.set_attr("runs", [*self.earlier, self.entry])

    def finish(self, end: str) -> None:
        self._write_entry(end)


def _file_logger(log_dir: Path | None):
    """The SB3 logger every stage writes to: CSV and TensorBoard in ``log_dir`` (the way `diam
    train` logs), or None for the folder-less one. A resume starts progress.csv over."""
    if log_dir is None:
        return None
    from stable_baselines3.common.logger import configure

    return configure(str(log_dir), ["csv", "tensorboard"])


def _load_agent(path: Path, venv, device: str, n_costs: int):
    from diam.algos.ppo_lag.ppo_lag import PPOLag

    model = PPOLag.load(path, env=venv, device=device)  # a damaged file: one-line DiamError
    if model.n_costs != n_costs:
        raise DiamError(f"cannot resume with {path}: it has {model.n_costs} costs, the task {n_costs}")
    model._last_obs = None  # a fresh env: learn() must reset it
    return model


def run_collect(cfg, progress: bool = False, extra_callbacks: Sequence[Any] = ()) -> CollectResult:
    """Train PPOLag on ``cfg.task`` and append every finished episode to ``cfg.out``; ``cfg`` is a
    :class:`diam.pipeline.CollectSettings` (every value already checked).

    With ``cfg.resume`` the run continues the file and its agent where they stand (see
    :mod:`diam.collection.progress`): ``cfg.steps`` counts the whole collection, earlier runs
    included, and only the steps still owed are trained, with seeds no earlier run used.
    """
    from diam.collection.progress import fresh_plan, plan_resume, run_seed
    from diam.wrappers import resolve_task

    info = resolve_task(cfg.task)
    stages, stage_steps = cfg.stages(), cfg.stage_steps()
    out, agent_path = Path(cfg.out), cfg.agent_path
    # Read and check what a resume continues before anything is built or written.
    plan = plan_resume(out, agent_path, info.task_id, stage_steps) if cfg.resume and out.exists() else fresh_plan()
    import torch

    from diam.algos.ppo_lag.ppo_lag import PPOLag
    from diam.collection.callbacks import Checkpoint, RichProgress
    from diam.collection.recorder import EpisodeRecorder
    from diam.collection.signals import signals_ignored
    from diam.datasets.format import DatasetWriter

    torch.set_num_threads(cfg.torch_threads)
    cost_names = list(info.cost_names)
    n_steps = cfg.rollout_steps // cfg.n_envs
    ppo_kwargs = dict(
        n_steps=n_steps,
        batch_size=cfg.batch_size,
        n_epochs=cfg.n_epochs,
        learning_rate=cfg.learning_rate,
        pid_kp=cfg.pid[0],
        pid_ki=cfg.pid[1],
        pid_kd=cfg.pid[2],
        device=cfg.device,
        **cfg.ppo_kwargs,
    )
    if cfg.log_std_init != 0.0:
        ppo_kwargs["policy_kwargs"] = {**ppo_kwargs.get("policy_kwargs", {}), "log_std_init": cfg.log_std_init}
    attrs = {
        "env_id": info.task_id,
        "cost_names": cost_names,
        "cost_limits": stages[0],
        "cost_limit_schedule": stages,
        "schedule_mode": cfg.schedule_mode,
        "stage_steps": stage_steps,
        "seed": cfg.seed,
        "steps": cfg.steps,
        "n_envs": cfg.n_envs,
        "algo": "PPOLag",
        "ppo": {k: v for k, v in ppo_kwargs.items() if k != "device"},
        "collected_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    # Stage i covers schedule steps [bounds[i], bounds[i + 1]); a resume trains what is owed.
    bounds = np.cumsum([0, *stage_steps])

    venv = make_vec_env(info.task_id, cfg.n_envs)
    obs_dim = int(np.prod(venv.observation_space.shape))
    act_dim = int(np.prod(venv.action_space.shape))
    writer = recorder = run = model = logger = None
    end = "failed"
    t0 = time.perf_counter()
    seconds = 0.0
    try:
        loaded = None
        if plan.agent is not None:
            loaded = _load_agent(plan.agent, venv, cfg.device, len(cost_names))
        writer = DatasetWriter(out, obs_dim, act_dim, cost_names, attrs=attrs, resume=cfg.resume, force=cfg.force)
        recorder = EpisodeRecorder(writer, len(cost_names))
        logger = _file_logger(cfg.log_dir)
        run = _Run(plan, writer, recorder, agent_path, attrs, loaded)
        callbacks: list[Any] = [recorder, Checkpoint(run.save, cfg.checkpoint_every)]
        bar = RichProgress(cfg.steps - plan.steps_done, recorder, cost_names) if progress else None
        if bar is not None:
            callbacks.append(bar)
        callbacks.extend(extra_callbacks)
        model = loaded
        model_stage = plan.stage if loaded is not None else None  # restart mode: a fresh agent per stage
        reseeded = False
        t0 = time.perf_counter()
        if bar is not None:
            bar.start()
        try:
            for i, limits in enumerate(stages):
                todo = int(bounds[i + 1] - max(bounds[i], plan.steps_done + run.trained_before))
                if todo <= 0:
                    continue
                seed = run_seed(cfg.seed, run.index, i)
                if model is None or (cfg.schedule_mode == "restart" and i != model_stage):
                    model = PPOLag("MlpPolicy", venv, cost_limit=limits, cost_names=cost_names, seed=seed, **ppo_kwargs)
                    reset = True
                else:
                    model.set_cost_limit(limits)
                    reset = False
                    if model is loaded and not reseeded:
                        # The saved agent: its envs, sampling noise and minibatches from this
                        # run's seed (load restored the seed of the run that saved it).
                        model.seed, reseeded = seed, True
                        model.set_random_seed(seed)
                model_stage = i
                if logger is not None:
                    model.set_logger(logger)
                run.start_stage(i, seed, model)
                if bar is not None:
                    bar.set_stage(i, len(stages), limits)
                model.learn(todo, callback=list(callbacks), reset_num_timesteps=reset)
                run.end_stage(model)
            end = "finished"
        finally:
            if bar is not None:
                bar.stop()
    except KeyboardInterrupt:
        end = "interrupted"
    except DiamError as exc:  # a diverged update: say that the finished episodes were kept
        if recorder is None or not recorder.n_episodes:
            raise
        raise DiamError(f"{exc}; the {recorder.n_episodes} episodes finished before it are kept in {out}") from None
    finally:
        with signals_ignored():
            seconds = time.perf_counter() - t0
            if run is not None:
                if model is not None and end != "finished" and (run.saves == 0 or cfg.checkpoint_every <= 0):
                    run.save(model)  # otherwise the save after the last update stands
                run.finish(end)
            if writer is not None:
                writer.close()
            if logger is not None:
                logger.close()
            venv.close()
    return CollectResult(
        out=out,
        agent_path=agent_path,
        n_episodes=recorder.n_episodes if recorder else 0,
        n_transitions=recorder.n_transitions if recorder else 0,
        env_steps=recorder.n_steps_seen if recorder else 0,
        seconds=seconds,
        interrupted=end == "interrupted",
        multipliers=model.multipliers.tolist() if model is not None else [],
        cost_names=cost_names,
        save_seconds=run.save_seconds if run else 0.0,
        n_saves=run.saves if run else 0,
    )
