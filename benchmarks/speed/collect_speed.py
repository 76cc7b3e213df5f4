"""Env steps/s of `diam collect` against the bare env.step loop and plain SB3 PPO, and of --n-envs 2 against 1.

All variants run in one process, interleaved round by round (so a change in machine load hits
them alike), with the same task, PPO settings (SB3 defaults: 2048 steps per update, batch 64,
10 epochs) and one torch thread. Wall timings cover training only (not env or worker start-up).

On a shared, overloaded machine wall-clock rates mostly measure the other jobs, so CPU time is
recorded too: main-process CPU seconds per env step (load-insensitive) and, with workers, their
CPU seconds (env start-up included). For --n-envs 2 the rollout runs as one segment per worker
(SegmentVecEnv): the workers step their envs in parallel while the main process waits (it only
writes the episodes they stream), then the main process trains while the workers wait. On an
idle machine with a core per worker the wall time per env step is therefore estimated as
main CPU + worker CPU / n_envs; the main process's episode writing overlaps the workers, so the
estimate errs on the slow side.

    uv run --frozen --all-extras python benchmarks/speed/collect_speed.py --steps 20480 --rounds 3 \
        --out benchmarks/speed/results/collect_speed.md
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path
from report_lines import publish

os.environ.setdefault("OMP_NUM_THREADS", "1")


def _cpu():
    import resource

    return time.process_time(), resource.getrusage(resource.RUSAGE_CHILDREN)


def _cpu_delta(before):
    import resource

    p0, c0 = before
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() - p0, (c1.ru_utime + c1.ru_stime) - (c0.ru_utime + c0.ru_stime)


def plain_ppo(task: str, steps: int, seed: int, threads: int) -> dict:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from diam.wrappers import make_env

    torch.set_num_threads(threads)
    env = DummyVecEnv([lambda: Monitor(make_env(task))])
    model = PPO("MlpPolicy", env, seed=seed, device="cpu")
    before = _cpu()
    t0 = time.perf_counter()
    model.learn(steps)
    dt = time.perf_counter() - t0
    main_cpu, _ = _cpu_delta(before)
    env.close()
    n = model.num_timesteps
    return {"wall": n / dt, "main_cpu": main_cpu / n, "worker_cpu": 0.0, "n_envs": 1}


def bare_env_loop(task: str, steps: int, seed: int) -> dict:
    """The env alone: random actions in a plain ``env.step`` loop, resets included (the ceiling a
    collector's env steps/s can approach)."""
    from diam.wrappers import make_env

    env = make_env(task)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    actions = [env.action_space.sample() for _ in range(1024)]
    before = _cpu()
    t0 = time.perf_counter()
    for i in range(steps):
        _, _, term, trunc, _ = env.step(actions[i % 1024])
        if term or trunc:
            env.reset()
    dt = time.perf_counter() - t0
    main_cpu, _ = _cpu_delta(before)
    env.close()
    return {"wall": steps / dt, "main_cpu": main_cpu / steps, "worker_cpu": 0.0, "n_envs": 1}


def diam_collect(task: str, steps: int, seed: int, n_envs: int, threads: int, folder: str) -> dict:
    from diam.pipeline import CollectSettings, collect

    out = Path(folder) / f"bench_{n_envs}_{time.time_ns()}.h5"
    cfg = CollectSettings(task=task, steps=steps, out=out, cost_limits=[20.0], n_envs=n_envs, seed=seed,
                          torch_threads=threads, checkpoint_every=0)
    before = _cpu()
    res = collect(cfg)
    main_cpu, worker_cpu = _cpu_delta(before)
    n = res.env_steps
    return {"wall": res.steps_per_second, "main_cpu": main_cpu / n, "worker_cpu": worker_cpu / n, "n_envs": n_envs}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="SafetyBallCircle-v0")
    p.add_argument("--steps", type=int, default=20480)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=1, help="torch threads in the main process")
    p.add_argument("--also-two-threads", action="store_true", help="also time diam collect with 2 torch threads")
    p.add_argument("--out", default=None, help="markdown file for the results")
    args = p.parse_args()

    variants = {
        "bare env.step loop (1 env)": lambda d: bare_env_loop(args.task, args.steps, 0),
        "SB3 PPO (1 env)": lambda d: plain_ppo(args.task, args.steps, 0, args.threads),
        "diam collect --n-envs 1": lambda d: diam_collect(args.task, args.steps, 0, 1, args.threads, d),
        "diam collect --n-envs 2": lambda d: diam_collect(args.task, args.steps, 0, 2, args.threads, d),
    }
    if args.also_two_threads:
        variants["diam collect --n-envs 1, 2 torch threads"] = lambda d: diam_collect(args.task, args.steps, 0, 1, 2, d)
    runs: dict[str, list[dict]] = {k: [] for k in variants}
    load = []
    with tempfile.TemporaryDirectory() as folder:
        for r in range(args.rounds):
            for name, fn in variants.items():
                m = fn(folder)
                runs[name].append(m)
                load.append(os.getloadavg()[0])
                wall_, main_, work_ = m["wall"], 1e3 * m["main_cpu"], 1e3 * m["worker_cpu"]
                print(f"round {r + 1} {name}: {wall_:,.0f} env steps/s wall, main CPU {main_:.3f} ms/step, "
                      f"worker CPU {work_:.3f} ms/step", flush=True)

    def est(m):  # estimated idle-machine env steps/s from CPU time
        return 1.0 / (m["main_cpu"] + m["worker_cpu"] / m["n_envs"])

    wall = {k: [m["wall"] for m in v] for k, v in runs.items()}
    idle = {k: [est(m) for m in v] for k, v in runs.items()}
    med = {k: statistics.median(v) for k, v in wall.items()}
    med_idle = {k: statistics.median(v) for k, v in idle.items()}
    a, b, c = "SB3 PPO (1 env)", "diam collect --n-envs 1", "diam collect --n-envs 2"
    r1 = [x / y for x, y in zip(wall[b], wall[a])]
    r2 = [x / y for x, y in zip(wall[c], wall[b])]
    e1 = [x / y for x, y in zip(idle[b], idle[a])]
    e2 = [x / y for x, y in zip(idle[c], idle[b])]
    e0 = [x / y for x, y in zip(idle[b], idle["bare env.step loop (1 env)"])]
    lines = [
        "# diam collect speed",
        "",
        f"Command: `uv run --frozen --all-extras python benchmarks/speed/collect_speed.py --task {args.task} "
        f"--steps {args.steps} --rounds {args.rounds} --threads {args.threads}"
        f"{' --also-two-threads' if args.also_two_threads else ''}`",
        "",
        f"Machine: {os.cpu_count()} cores, {platform.machine()}, shared with other jobs: load average during the run "
        f"{min(load):.1f} to {max(load):.1f}. Run at {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "",
        "| variant | wall env steps/s per round | main CPU ms/step | worker CPU ms/step | idle estimate steps/s |",
        "|---|---|---|---|---|",
    ]
    for k, v in runs.items():
        cols = [
            ", ".join(f"{m_['wall']:,.0f}" for m_ in v),
            ", ".join(f"{1e3 * m_['main_cpu']:.3f}" for m_ in v),
            ", ".join(f"{1e3 * m_['worker_cpu']:.3f}" for m_ in v),
            ", ".join(f"{est(m_):,.0f}" for m_ in v),
        ]
        lines.append(f"| {k} | " + " | ".join(cols) + " |")
    lines += [
        "",
        f"- diam collect --n-envs 1 / the bare env.step loop, CPU time per step: {med_idle[b] / med_idle['bare env.step loop (1 env)']:.2f}x; "
        f"per round {', '.join(f'{x:.2f}' for x in e0)}. Target >= 0.80x.",
        f"- diam collect / SB3 PPO, wall clock: {med[b] / med[a]:.2f}x (medians); per round {', '.join(f'{x:.2f}' for x in r1)}.",
        f"- diam collect / SB3 PPO, CPU time per step (load-insensitive): {med_idle[b] / med_idle[a]:.2f}x; per round "
        f"{', '.join(f'{x:.2f}' for x in e1)}. Target >= 0.85x.",
        f"- --n-envs 2 / --n-envs 1, wall clock under this load: {med[c] / med[b]:.2f}x; per round {', '.join(f'{x:.2f}' for x in r2)}.",
        f"- --n-envs 2 / --n-envs 1, idle-machine estimate from CPU time: {med_idle[c] / med_idle[b]:.2f}x; per round "
        f"{', '.join(f'{x:.2f}' for x in e2)}. Target >= 1.5x.",
    ]
    if len(variants) > 4:
        d = "diam collect --n-envs 1, 2 torch threads"
        lines.append(f"- 2 torch threads / 1 (--n-envs 1), wall: {med[d] / med[b]:.2f}x; CPU-time estimate {med_idle[d] / med_idle[b]:.2f}x.")
    publish(lines, args.out)


if __name__ == "__main__":
    main()
