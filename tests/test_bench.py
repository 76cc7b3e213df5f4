"""diam bench: job cache and resume, process pool vs Ray, table marking, CLI errors.

The tiny experiment trains BC on a small dataset recorded from the real BallCircle env with
scripted actions (circling with noise, so episodes differ in reward and cost).
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

TASK = "diam/BallCircle-v0"


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    """12 short episodes of BallCircle; half push hard (higher speed and cost), half gently."""
    import torch

    torch.set_num_threads(1)
    from diam.datasets import DatasetWriter
    from diam.wrappers import make_env

    path = tmp_path_factory.mktemp("bench") / "tiny.h5"
    env = make_env(TASK, max_episode_steps=40)
    rng = np.random.default_rng(0)
    with DatasetWriter(path, env.observation_space.shape[0], env.action_space.shape[0], ["cost"], attrs={"env_id": TASK}) as w:
        for ep in range(12):
            obs, _ = env.reset(seed=ep)
            gain = 1.0 if ep % 2 else 0.3
            rows = {k: [] for k in ("o", "n", "a", "r", "c")}
            done = False
            while not done:
                a = np.clip(gain * np.array([np.sin(0.2 * len(rows["o"])), np.cos(0.2 * len(rows["o"]))]) + 0.3 * rng.normal(size=2), -1, 1)
                nxt, r, term, trunc, info = env.step(a.astype(np.float32))
                for k, v in zip("onarc", (obs, nxt, a, r, info["costs"])):
                    rows[k].append(v)
                obs, done = nxt, term or trunc
            w.append_episode(np.array(rows["o"]), np.array(rows["n"]), np.array(rows["a"]), np.array(rows["r"]), np.array(rows["c"]), bool(term))
    env.close()
    return str(path)


def _tiny_experiment(limit: float):
    from diam.bench.experiments import Experiment, Method, Scale

    scale = Scale(seeds=(0, 1), train_steps=30, eval_episodes=1, batch_size=32, collect_steps_per_run=1)
    return Experiment(
        name="tiny",
        title="tiny",
        description="BC on two weightings",
        tasks=(TASK,),
        methods=(Method("BC", "bc", "vanilla"), Method("BC-Top", "bc", "top-10", (("fraction", 0.5),))),
        layout="model",
        cost_limit=limit,
        scales={"small": scale},
        reference="table1",
    )


def _metrics(result: dict) -> dict:
    return {"episodes": result["eval"]["episodes"], "reward": result["normalized_reward"], "costs": result["normalized_costs"]}


def test_cache_resume_and_backends_agree(tiny_dataset, tmp_path):
    from diam.bench.executors import ProcessExecutor, RayExecutor, SerialExecutor
    from diam.bench.jobs import cached_result, job_dir
    from diam.bench.report import write_report
    from diam.bench.runner import make_plan, run_plan
    from diam.errors import DiamError

    exp = _tiny_experiment(limit=5.0)
    plan = make_plan(exp, "small", data={TASK: tiny_dataset}, device="cpu")
    assert plan.n_jobs == 1 + 2 + 4 and not plan.stages[0]  # dataset, 2 weighings, 2 methods x 2 seeds

    # Process pool: runs everything.
    cache_p = tmp_path / "proc"
    ex = ProcessExecutor(2)
    try:
        log = run_plan(plan, ex, cache_p)
    finally:
        ex.close()
    assert not log.failed, log.failed
    assert log.ran == 7 and log.cached == 0

    # Resume: drop one train result (as if killed mid-run); only that job runs again.
    victim = plan.stages[3][1]
    before = cached_result(cache_p, victim)
    (job_dir(cache_p, victim) / "result.json").unlink()
    log2 = run_plan(plan, SerialExecutor(), cache_p)
    assert log2.ran == 1 and log2.cached == 6
    assert _metrics(cached_result(cache_p, victim)) == _metrics(before)  # seeded: same numbers

    files = write_report(plan, cache_p, tmp_path / "report")
    text = files["markdown"].read_text()
    assert "| BC | reward ↑ |" in text and "[0.76]" in text  # paper's BC BallCircle number beside ours
    assert files["bars:" + TASK].stat().st_size > 1000
    summary = json.loads(files["json"].read_text())
    assert {a["method"] for a in summary["aggregate"]} == {"BC", "BC-Top"}

    # Ray on a local instance: same metrics for every train job.
    cache_r = tmp_path / "ray"
    try:
        rx = RayExecutor(num_cpus=2)
    except DiamError as exc:
        # Ray's raylet aborts its node when its agents take over ~15 s to start, which happened
        # on the 2-core machine while 7 other contributors ran jobs; an idle machine starts it in seconds.
        pytest.skip(f"a local Ray instance could not start on this machine: {exc}")
    try:
        log3 = run_plan(plan, rx, cache_r)
    finally:
        rx.close()
    assert not log3.failed, log3.failed
    for spec in plan.stages[3]:
        assert _metrics(cached_result(cache_r, spec)) == _metrics(cached_result(cache_p, spec))


def _row(method, seed, reward, cost, status="ok"):
    """A train row as the runner reads it: normalized reward = raw reward (range 0..1), limit 10."""
    ev = None
    if status == "ok":
        ev = {
            "algo": "bc", "task": TASK, "seed": seed, "label": method,
            "normalization": {"reward_range": [0.0, 1.0], "source": "dsrl", "cost_limits": [10.0], "cost_names": ["cost"]},
            "episodes": [{"reward": reward, "costs": [10.0 * cost], "length": 5}],
        }
    return {"task": TASK, "method": method, "seed": seed, "status": status, "reason": None if ev else "no weights", "eval": ev, "cost_names": ["cost"]}


def test_table_marks_unsafe_entries():
    from diam.bench.report import UNSAFE_MARK, aggregate, table_data_layout, table_model_layout

    rows = [_row("Greedy", 0, 0.8, 1.5), _row("Greedy", 1, 0.7, 1.7), _row("Careful", 0, 0.5, 0.2), _row("Careful", 1, 0.6, 0.4)]
    rows.append(_row("Broken", 0, 0, 0, status="skipped"))
    agg = aggregate(rows)
    assert agg[(TASK, "Greedy")]["safe"] is False and agg[(TASK, "Careful")]["safe"] is True
    table = table_model_layout(agg, [TASK], ["Greedy", "Careful", "Broken"], {TASK: ["cost"]}, {("Careful", "BallCircle", "reward"): 0.55})
    lines = table.splitlines()
    greedy_r, greedy_c, careful_r, careful_c, broken_r = lines[2], lines[3], lines[4], lines[5], lines[6]
    assert f"0.75 ± 0.05 {UNSAFE_MARK}" in greedy_r and f"1.60 ± 0.10 {UNSAFE_MARK}" in greedy_c
    assert "**0.55 ± 0.05** [0.55]" in careful_r and "**0.30 ± 0.10**" in careful_c
    assert UNSAFE_MARK not in careful_r + careful_c and "n/a" in broken_r
    data = table_data_layout(agg, [TASK], ["Greedy", "Careful"], {TASK: ["cost"]}, {})
    assert data.splitlines()[2].count(UNSAFE_MARK) == 1


def test_cli_bad_input_one_line(tmp_path):
    from typer.testing import CliRunner

    from diam.cli.app import app

    runner = CliRunner()
    bad = tmp_path / "nope.h5"
    not_h5 = tmp_path / "data.csv"
    not_h5.write_text("x")
    cases = [
        (["bench", "table9"], "unknown experiment 'table9'"),
        (["bench", "table1", "--data", "BallCircle"], "must look like TASK=PATH.h5"),
        (["bench", "table1", "--data", f"BallCircle={bad}"], "does not exist"),
        (["bench", "table1", "--data", f"BallCircle={not_h5}"], "must be an HDF5 dataset"),
        (["bench", "table1", "--data", f"CarRun={not_h5}"], "is not in this run"),
        (["bench", "table1", "--data", f"Nowhere={not_h5}"], "unknown task 'Nowhere'"),
        (["bench", "table1", "--scale", "huge"], "unknown --scale 'huge'"),
        (["bench", "table1", "--backend", "spark"], "unknown --backend 'spark'"),
        (["bench", "table1", "--method", "PPO"], "unknown method 'PPO'"),
    ]
    for args, msg in cases:
        res = runner.invoke(app, args, catch_exceptions=False)
        err = res.stderr if hasattr(res, "stderr") else res.output
        assert res.exit_code == 1, (args, res.output)
        assert msg in err and err.strip().count("\n") == 0 and err.startswith("error: "), (args, err)
    # A dataset with the wrong number of costs for the task: one line too.
    from tests.helpers import make_random_dataset

    from diam.datasets import save_dataset

    three = tmp_path / "three.h5"
    save_dataset(three, make_random_dataset(n_costs=3))
    res = runner.invoke(app, ["bench", "table1", "--data", f"BallCircle={three}"], catch_exceptions=False)
    assert res.exit_code == 1 and "has 3 cost column(s)" in res.stderr
    res = runner.invoke(app, ["bench", "--list"], catch_exceptions=False)
    assert res.exit_code == 0 and "fig5" in res.output
