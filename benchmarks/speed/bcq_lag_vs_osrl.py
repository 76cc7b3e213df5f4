"""BCQ-Lag against OSRL's BCQ-L: gradient updates/s of both, measured in the same run.

Configuration (issue 12's, after OSRL's BallCircle one): batch 512, actor and critics 2x256, VAE
2x400 with latent 2 x act_dim, 10 sampled next actions, 2 reward + 2 cost critics (OSRL:
``num_q=1, num_qc=1``, one double-Q pair each), one torch thread, obs 8 / act 2. OSRL's own
BallCircle config (examples/configs/bcql_configs.py) sets ``num_q=2, num_qc=2``, i.e. 4 + 4
critics: ``--critics 4`` gives both learners that many.
Both learn from the same small random dataset (20,000 transitions); each update includes drawing
its batch. diam's model is built by bcq_lag_speed.make_model with ``critic_warmup_steps=0``, so
every timed step is a temporal-difference step (the warm-up steps are cheaper).

The peer is installed at run time, never vendored: ``pip install --no-deps --target
<tmp>/diam_osrl_lib_0.1.0 osrl-lib==0.1.0`` (system ``python3 -m pip``, else ``uv pip``), cached
under the system temp dir between runs. Its one import of ``fsrl`` (``fsrl.utils.DummyLogger``,
``WandbLogger``) is served by a stub module; nothing else of fsrl is used by BCQ-L's training step.

Rounds alternate OSRL, diam, OSRL, diam, ... (``--seconds`` each), each segment preceded by the
one-thread matmul rate (bcq_lag_speed.matmul_rate), so machine load affects both alike. Reported:
updates/s per round, medians, the diam/OSRL ratio (median of per-round ratios), and each one's
achieved GFLOP/s (FlopCounterMode count of its own step) over the one-thread matmul rate. A third
learner, "diam bf16", is the same diam model at ``precision="bf16"`` (where the CPU has native
bfloat16 matmuls: AMX or AVX-512 BF16).

    .venv/bin/python benchmarks/speed/bcq_lag_vs_osrl.py --rounds 3 --out benchmarks/speed/results/bcq_lag_vs_osrl.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import types

import numpy as np
import torch as th

from bcq_lag_speed import flops_per_step, make_model, matmul_rate, step_rate

from diam.algos.common.precision import bf16_supported
from report_lines import publish

OSRL_VERSION = "0.1.0"
T = 20_000  # transitions in the random dataset (as bcq_lag_speed.make_model)
OBS_DIM, ACT_DIM = 8, 2


# ---------------------------------------------------------------- the peer
def install_osrl(cache: str | None = None) -> str:
    """osrl-lib==0.1.0 without dependencies in a cached folder under the system temp dir."""
    target = cache or os.path.join(tempfile.gettempdir(), f"diam_osrl_lib_{OSRL_VERSION}")
    if os.path.isfile(os.path.join(target, "osrl", "algorithms", "bcql.py")):
        return target
    staging = tempfile.mkdtemp(prefix="diam_osrl_install_", dir=os.path.dirname(target))
    spec = f"osrl-lib=={OSRL_VERSION}"
    commands = []
    if shutil.which("python3"):
        commands.append(["python3", "-m", "pip", "install", "--quiet", "--no-deps", "--target", staging, spec])
    if shutil.which("uv"):
        commands.append(["uv", "pip", "install", "--quiet", "--no-deps", "--python", sys.executable, "--target", staging, spec])
    errors = []
    for cmd in commands:
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode == 0 and os.path.isfile(os.path.join(staging, "osrl", "algorithms", "bcql.py")):
            try:
                os.rename(staging, target)
            except OSError:  # another run installed it meanwhile
                shutil.rmtree(staging, ignore_errors=True)
            return target
        errors.append(f"{' '.join(cmd)}: {res.stderr.strip()[-500:]}")
    shutil.rmtree(staging, ignore_errors=True)
    raise SystemExit("could not install osrl-lib:\n" + "\n".join(errors))


def stub_fsrl() -> None:
    """OSRL's algorithms import ``from fsrl.utils import DummyLogger, WandbLogger``; the trainer
    only calls ``logger.store(**stats)``."""
    if "fsrl" in sys.modules:
        return

    class DummyLogger:
        def __init__(self, *args, **kwargs) -> None:
            pass

        def store(self, **kwargs) -> None:
            pass

        def __getattr__(self, name):  # any other logger call is a no-op
            return lambda *args, **kwargs: None

    fsrl = types.ModuleType("fsrl")
    utils = types.ModuleType("fsrl.utils")
    utils.DummyLogger = DummyLogger
    utils.WandbLogger = DummyLogger
    fsrl.utils = utils
    sys.modules["fsrl"] = fsrl
    sys.modules["fsrl.utils"] = utils


def import_osrl_bcql(path: str):
    stub_fsrl()
    if path not in sys.path:
        sys.path.insert(0, path)
    mod = importlib.import_module("osrl.algorithms.bcql")
    return mod.BCQL, mod.BCQLTrainer, importlib.import_module("osrl").__file__


class OSRLLearner:
    """OSRL's BCQL + BCQLTrainer in the BallCircle configuration, fed random batches drawn from a
    fixed random dataset (cheaper than OSRL's own DataLoader over a TransitionDataset, so this
    favours the peer)."""

    def __init__(self, BCQL, BCQLTrainer, batch: int = 512, critics: int = 2, seed: int = 0) -> None:
        th.manual_seed(seed)
        rng = np.random.default_rng(seed)
        self.model = BCQL(
            state_dim=OBS_DIM, action_dim=ACT_DIM, max_action=1.0,
            a_hidden_sizes=[256, 256], c_hidden_sizes=[256, 256], vae_hidden_sizes=400,
            sample_action_num=10, gamma=0.99, tau=0.005, phi=0.05, lmbda=0.75, beta=0.5,
            PID=[0.1, 0.003, 0.001], num_q=critics // 2, num_qc=critics // 2, cost_limit=20, episode_len=200,
            device="cpu",
        )
        self.trainer = BCQLTrainer(self.model, env=None, actor_lr=1e-4, critic_lr=1e-4, vae_lr=1e-4, device="cpu")
        f = lambda a: th.as_tensor(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
        self.data = [
            f(rng.normal(size=(T, OBS_DIM))),  # observations
            f(rng.normal(size=(T, OBS_DIM))),  # next observations
            f(rng.uniform(-1, 1, size=(T, ACT_DIM))),  # actions
            f(rng.uniform(size=T)),  # rewards (B,) as OSRL's TransitionDataset gives them
            f(rng.uniform(size=T) < 0.2),  # costs
            f(np.zeros(T)),  # done
        ]
        self.batch = batch

    def sample_batch(self):
        idx = th.randint(0, T, (self.batch,))
        return [x.index_select(0, idx) for x in self.data]

    def train_step(self, batch) -> None:
        self.trainer.train_one_step(*batch)

    def gradient_step(self) -> None:
        self.train_step(self.sample_batch())


# ---------------------------------------------------------------- measuring
def segment(learner, seconds: float) -> tuple[float, float]:
    th.set_num_threads(1)
    ref = max(matmul_rate(512), matmul_rate(5120))
    return step_rate(learner, seconds), ref


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=5.0, help="seconds of training per learner per round")
    ap.add_argument("--osrl-params", action="store_true",
                    help="diam with OSRL's BCQ-L parameters (target_action='separate', cost_estimate='critic', "
                         "pessimistic_cost_mix=False) instead of its defaults")
    ap.add_argument("--critics", type=int, default=2, choices=[2, 4, 6, 8],
                    help="reward critics and cost critics each (OSRL num_q = num_qc = critics / 2)")
    ap.add_argument("--no-bf16", action="store_true",
                    help="leave out the third learner, diam at precision='bf16' (timed where the CPU multiplies "
                         "bfloat16 natively: AMX or AVX-512 BF16)")
    ap.add_argument("--osrl-cache", default=None, help="folder for the osrl-lib install (default: under the temp dir)")
    ap.add_argument("--note", default="", help="a line on the machine's state, written into the report")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    th.set_num_threads(1)
    start = dt.datetime.now(dt.timezone.utc)
    load_start = os.getloadavg()
    BCQL, BCQLTrainer, osrl_file = import_osrl_bcql(install_osrl(args.osrl_cache))

    diam_kw = {"critic_warmup_steps": 0}
    if args.critics != 2:
        diam_kw["policy_kwargs"] = {"vae_arch": (400, 400), "n_reward_critics": args.critics, "n_cost_critics": args.critics}
    if args.osrl_params:
        diam_kw.update(target_action="separate", cost_estimate="critic", pessimistic_cost_mix=False)
    learners = {
        "OSRL": OSRLLearner(BCQL, BCQLTrainer, critics=args.critics),
        "diam": make_model(n_costs=1, batch=512, samples=10, threads=1, **diam_kw),
    }
    if not args.no_bf16 and bf16_supported(th.device("cpu")):
        learners["diam bf16"] = make_model(n_costs=1, batch=512, samples=10, threads=1, precision="bf16", **diam_kw)
    names = list(learners)
    extra = names[2:]
    flops = {k: flops_per_step(v) for k, v in learners.items()}
    for learner in learners.values():
        for _ in range(3):  # warm up (allocator, first-call overheads)
            learner.gradient_step()
    th.set_num_threads(1)

    rows = []
    for r in range(args.rounds):
        row = {"round": r + 1}
        for name, learner in learners.items():  # OSRL first, then diam (then the probe), every round
            sps, ref = segment(learner, args.seconds)
            row[name] = sps
            row[f"{name}_ref"] = ref
            row[f"{name}_frac"] = sps * flops[name] / 1e9 / ref
        row["ratio"] = row["diam"] / row["OSRL"]
        for name in extra:
            row[f"{name}_ratio"] = row[name] / row["OSRL"]
        rows.append(row)
        print(f"round {r + 1}: OSRL {row['OSRL']:.2f}/s, diam {row['diam']:.2f}/s, ratio {row['ratio']:.2f}, "
              f"1-thread matmul {row['OSRL_ref']:.1f} / {row['diam_ref']:.1f} GFLOP/s", flush=True)
    load_end = os.getloadavg()

    med = lambda key: statistics.median(r[key] for r in rows)  # noqa: E731
    ratio = med("ratio")
    cmd = f".venv/bin/python benchmarks/speed/bcq_lag_vs_osrl.py --rounds {args.rounds} --seconds {args.seconds}"
    if args.osrl_params:
        cmd += " --osrl-params"
    if args.critics != 2:
        cmd += f" --critics {args.critics}"
    if args.no_bf16:
        cmd += " --no-bf16"
    if args.out:
        cmd += f" --out {args.out}"
    lines = [
        "# BCQ-Lag against OSRL's BCQ-L: updates/s in the same run",
        "",
        f"Command: `{cmd}`" + (" (with a --note)" if args.note else ""),
        "",
        f"Run at {start:%Y-%m-%d %H:%M} UTC. Machine: {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, torch {th.__version__}, Python {platform.python_version()}; "
        f"load average at the start {load_start[0]:.1f} / {load_start[1]:.1f} / {load_start[2]:.1f}, "
        f"at the end {load_end[0]:.1f} / {load_end[1]:.1f} / {load_end[2]:.1f} (1 / 5 / 15 min).",
    ]
    if args.note:
        lines += ["", args.note]
    lines += [
        "",
        f"Peer: osrl-lib {OSRL_VERSION} installed with --no-deps at run time ({os.path.dirname(os.path.dirname(osrl_file))}), "
        "`fsrl` stubbed; `BCQL(state_dim=8, action_dim=2, max_action=1, a_hidden_sizes=[256, 256], "
        "c_hidden_sizes=[256, 256], vae_hidden_sizes=400, sample_action_num=10, "
        f"num_q={args.critics // 2}, num_qc={args.critics // 2}, episode_len=200, cost_limit=20)` and "
        "`BCQLTrainer(...).train_one_step(obs, next_obs, actions, rewards, costs, done)`.",
        "diam: `BCQLag` from bcq_lag_speed.make_model (batch 512, 10 samples, VAE 2x400, actor and critics 2x256, "
        f"{args.critics} reward + {args.critics} cost critics in one ensemble), `{', '.join(f'{k}={v!r}' for k, v in diam_kw.items())}`, "
        "`gradient_step()` (a fresh batch and one train_step, as `learn` runs them); \"diam bf16\": the same model at "
        "`precision='bf16'` (matmuls in bfloat16 under autocast, weights, Adam and losses float32).",
        "Both: one torch thread, batch 512 drawn from a 20,000-transition random dataset (obs 8 / act 2) inside the timed loop.",
        f"Rounds alternate OSRL then diam, {args.seconds:g} s each, each segment preceded by the 1-thread matmul rate "
        "(best of 512x256x256 and 5120x256x256); a learner's fraction is its achieved GFLOP/s "
        "(FlopCounterMode matmul FLOPs of its own step x updates/s) over the rate measured just before it.",
        "",
        "| round | " + " | ".join(f"{n} updates/s" for n in names) + " | diam / OSRL | "
        + "".join(f"{n} / OSRL | " for n in extra)
        + " | ".join(f"{n} GFLOP/s (of matmul)" for n in names) + " | 1-thread matmul before " + " / ".join(names) + " |",
        "|---|" + "---|" * (2 * len(names) + 2 + len(extra)),
    ]
    for r in rows:
        lines.append(
            f"| {r['round']} | " + " | ".join(f"{r[n]:.2f}" for n in names) + f" | {r['ratio']:.2f}x | "
            + "".join(f"{r[f'{n}_ratio']:.2f}x | " for n in extra)
            + " | ".join(f"{r[n] * flops[n] / 1e9:.1f} ({r[f'{n}_frac']:.0%})" for n in names) + " | "
            + " / ".join(f"{r[f'{n}_ref']:.1f}" for n in names) + " |"
        )
    lines += [
        "",
        "| | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
        "| GFLOP per update | " + " | ".join(f"{flops[n] / 1e9:.2f}" for n in names) + " |",
        "| updates/s (median) | " + " | ".join(f"{med(n):.2f}" for n in names) + " |",
        "| achieved GFLOP/s (median) | " + " | ".join(f"{med(n) * flops[n] / 1e9:.1f}" for n in names) + " |",
        "| of the 1-thread matmul rate (median) | " + " | ".join(f"{med(f'{n}_frac'):.0%}" for n in names) + " |",
        "| 1-thread matmul GFLOP/s (median) | " + " | ".join(f"{med(f'{n}_ref'):.1f}" for n in names) + " |",
        "",
        f"diam / OSRL updates/s: **{ratio:.2f}x** (median of the per-round ratios; "
        f"min {min(r['ratio'] for r in rows):.2f}x, max {max(r['ratio'] for r in rows):.2f}x); "
        f"target >= 2.5x: {'met' if ratio >= 2.5 else 'not met'}.",
    ]
    for n in extra:
        lines.append(f"{n} / OSRL updates/s: **{med(f'{n}_ratio'):.2f}x** (median of the per-round ratios; min "
                     f"{min(r[f'{n}_ratio'] for r in rows):.2f}x, max {max(r[f'{n}_ratio'] for r in rows):.2f}x); "
                     f"target >= 2.5x: {'met' if med(f'{n}_ratio') >= 2.5 else 'not met'}. Its GFLOP/s counts the same "
                     "matmul FLOPs against the float32 matmul rate, so it can pass 100%.")
    publish(lines, args.out)


if __name__ == "__main__":
    main()
