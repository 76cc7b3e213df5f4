"""diam bench: job cache and resume, process pool vs Ray, table marking, CLI errors, the recipe
table, the estimate and dry run, reports rebuilt from committed results alone.

The tiny experiment trains BC on a small dataset recorded from the real BallCircle env with
scripted actions (circling with noise, so episodes differ in reward and cost).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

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


def test_a_rebuilt_dataset_reruns_its_column(tiny_dataset, tmp_path):
    """Weigh and train results name the build (content fingerprint) of the dataset they were made
    on; once it differs from the dataset job's stored build they are rerun, so no table mixes builds."""
    from diam.bench.executors import SerialExecutor
    from diam.bench.jobs import job_dir
    from diam.bench.runner import make_plan, run_plan, to_run

    plan = make_plan(_tiny_experiment(limit=5.0), "small", data={TASK: tiny_dataset}, device="cpu")
    run_plan(plan, SerialExecutor(), tmp_path)
    assert to_run(plan, tmp_path) == {}
    made_on_data = [*plan.weighs.values(), *plan.trains.values()]
    for spec in made_on_data:  # as if made on a build of the dataset collected on another CPU
        path = job_dir(tmp_path, spec) / "result.json"
        path.write_text(json.dumps({**json.loads(path.read_text()), "dataset_fingerprint": "0123456789abcdef"}))
    need = to_run(plan, tmp_path)
    assert need == {s.key: "earlier build" for s in made_on_data}
    log = run_plan(plan, SerialExecutor(), tmp_path)
    assert log.ran == len(made_on_data) and to_run(plan, tmp_path) == {}


def test_cpu_model_names_the_family_and_model_beside_the_name(tmp_path):
    # Two machines that both say "AMD EPYC" gave DroneRun two builds: the numbers tell them apart.
    from diam.bench.steps import cpu_model

    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\ncpu family\t: 25\nmodel\t\t: 1\nmodel name\t: AMD EPYC\n\n"
                    "processor\t: 1\ncpu family\t: 23\nmodel\t\t: 49\nmodel name\t: other\n")
    assert cpu_model(info) == "AMD EPYC (family 25, model 1)"
    info.write_text("model name\t: Some CPU\n")
    assert cpu_model(info) == "Some CPU"
    assert cpu_model(tmp_path / "missing")  # the architecture, where the OS gives no cpuinfo


def test_dataset_job_records_its_coverage_of_the_reward_cost_plane(tiny_dataset, tmp_path):
    """The dataset targets' measures, in DSRL's normalized reward: the share above twice the limit,
    the safe episodes' median and best, the best episode; the report's Datasets table shows them."""
    from diam.bench.report import _coverage_cells
    from diam.bench.steps import run_dataset
    from diam.datasets import Trajectories, load_dataset
    from diam.wrappers import resolve_task

    traj = Trajectories.from_dataset(load_dataset(tiny_dataset))
    limit = float(np.mean(traj.cost_returns[:, 0]))  # the gentle episodes safe, the hard ones not
    res = run_dataset({"task": TASK, "source": "file", "data_path": tiny_dataset, "limits": [limit]}, [], tmp_path)
    lo, hi = resolve_task(TASK).reward_range
    safe = traj.returns[traj.cost_returns[:, 0] <= limit]
    cov = res["coverage"]
    assert cov["above_twice"] == pytest.approx(np.mean(traj.cost_returns[:, 0] > 2 * limit))
    assert cov["safe_median"] == pytest.approx((np.median(safe) - lo) / (hi - lo))
    assert cov["safe_best"] == pytest.approx((safe.max() - lo) / (hi - lo)) and cov["best"] >= cov["safe_best"]
    assert _coverage_cells(cov) == f"{cov['above_twice']:.0%} | {cov['safe_median']:.2f} / {cov['safe_best']:.2f} | {cov['best']:.2f}"
    assert 0 < np.mean(traj.cost_returns[:, 0] <= limit) < 1
    assert "no safe episode" in _coverage_cells({**cov, "safe_median": None, "safe_best": None})
    assert _coverage_cells(None) == "- | - | -"  # a result made before coverage was recorded


def test_paths_name_each_methods_files_and_null_where_not_made(tiny_dataset, tmp_path):
    """`diam bench --paths`: the files work beside the bench uses, read from the plan and the cache."""
    from diam.bench.executors import SerialExecutor
    from diam.bench.jobs import job_dir
    from diam.bench.runner import make_plan, method_files, run_plan

    plan = make_plan(_tiny_experiment(limit=5.0), "small", data={TASK: tiny_dataset}, device="cpu")
    assert all(r["weights"] is None and set(r["models"].values()) == {None} for r in method_files(plan, tmp_path))
    run_plan(plan, SerialExecutor(), tmp_path)
    rows = method_files(plan, tmp_path)
    assert [(r["task"], r["method"]) for r in rows] == [(TASK, "BC"), (TASK, "BC-Top")]
    assert {r["dataset"] for r in rows} == {tiny_dataset}
    top = rows[1]
    assert top["weights"] == str(job_dir(tmp_path, plan.weighs[(TASK, "BC-Top")]) / "weights.h5")
    assert list(top["models"]) == [0, 1] and all(Path(f).is_file() for f in top["models"].values())
    Path(top["models"][1]).unlink()
    assert method_files(plan, tmp_path)[1]["models"][1] is None


def test_an_eval_row_evaluates_the_trained_models_again_without_training(tiny_dataset, tmp_path):
    """A method with ``eval_params`` shares its train jobs with the same method without them and
    evaluates their models again: more episodes from the same env seeds, or BCQ-Lag predicting
    as trained. A model whose file is gone is trained again first."""
    from diam.bench.executors import SerialExecutor
    from diam.bench.experiments import Method
    from diam.bench.jobs import cached_result, job_dir
    from diam.bench.runner import make_plan, run_plan, to_run

    methods = (Method("BC", "bc", "vanilla"), Method("BC, 3 episodes", "bc", "vanilla", eval_params=(("episodes", 3),)),
               Method("BCQ-Lag as trained", "bcq-lag", "vanilla", eval_params=(("predict_scoring", "as-trained"), ("episodes", 2))),
               Method("BC as trained", "bc", "vanilla", eval_params=(("predict_scoring", "as-trained"),)),
               Method("BCQ-Lag unnudged", "bcq-lag", "vanilla", eval_params=(("phi", 0.0), ("episodes", 2))))
    plan = make_plan(replace(_tiny_experiment(limit=5.0), methods=methods), "small", data={TASK: tiny_dataset}, device="cpu")
    train, evals = plan.stages[3], plan.stages[4]
    assert len(train) == 2 * 2 and len(evals) == 4 * 2  # BC's train jobs serve three rows, BCQ-Lag's two
    assert plan.trains[(TASK, "BC, 3 episodes", 1)].deps[1] == plan.trains[(TASK, "BC", 1)]
    log = run_plan(plan, SerialExecutor(), tmp_path)
    assert [f["what"] for f in log.failed] == ["eval diam/BallCircle-v0 0", "eval diam/BallCircle-v0 1"]
    assert all("BC has no predict_scoring" in f["error"] for f in log.failed)
    for seed in (0, 1):
        once = cached_result(tmp_path, plan.trains[(TASK, "BC", seed)])["eval"]["episodes"]
        again = cached_result(tmp_path, plan.trains[(TASK, "BC, 3 episodes", seed)])["eval"]["episodes"]
        assert len(again) == 3 and again[:1] == once  # the train job's episode, then two more
        lag = cached_result(tmp_path, plan.trains[(TASK, "BCQ-Lag as trained", seed)])
        assert len(lag["eval"]["episodes"]) == 2 and lag["multipliers"] is not None
        unnudged = cached_result(tmp_path, plan.trains[(TASK, "BCQ-Lag unnudged", seed)])
        nudged = cached_result(tmp_path, plan.trains[(TASK, "BCQ-Lag unnudged", seed)].deps[1])["eval"]["episodes"]
        assert len(unnudged["eval"]["episodes"]) == 2 and unnudged["eval"]["episodes"][:1] != nudged[:1]  # same env seed, other actions
    # The model of one train job gone (a clean clone): its eval job reruns it, the others not.
    victim = plan.trains[(TASK, "BC, 3 episodes", 0)]
    (job_dir(tmp_path, victim.deps[1]) / "model.zip").unlink()
    (job_dir(tmp_path, victim) / "result.json").unlink()
    need = to_run(plan, tmp_path)
    assert need[victim.key] == "new" and need[victim.deps[1].key] == "files missing"
    assert {s.kind for s in plan.stages[3] if s.key in need} == {"train"} and sum(s.key in need for s in plan.stages[3]) == 1
    before = cached_result(tmp_path, victim.deps[1])["eval"]
    run_plan(plan, SerialExecutor(), tmp_path)
    assert cached_result(tmp_path, victim.deps[1])["eval"] == before  # seeded: the same model again
    assert cached_result(tmp_path, victim)["eval"]["episodes"][:1] == before["episodes"]
    with pytest.raises(ValueError, match="unknown evaluation setting 'steps'"):
        Method("x", "bc", eval_params=(("steps", 3),))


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
    rows += [_row("Lucky", 0, 0.9, 1.6), _row("Lucky", 1, 0.7, 0.2)]  # mean cost 0.9 (safe), one seed unsafe
    agg = aggregate(rows)
    assert agg[(TASK, "Greedy")]["safe"] is False and agg[(TASK, "Careful")]["safe"] is True
    table = table_model_layout(agg, [TASK], ["Greedy", "Careful", "Broken"], {TASK: ["cost"]}, {("Careful", "BallCircle", "reward"): 0.55})
    lines = table.splitlines()
    greedy_r, greedy_c, careful_r, careful_c, broken_r = lines[2], lines[3], lines[4], lines[5], lines[6]
    assert f"0.75 ± 0.05 {UNSAFE_MARK}" in greedy_r and f"1.60 ± 0.10 {UNSAFE_MARK}" in greedy_c
    assert "**0.55 ± 0.05** [0.55]" in careful_r and "**0.30 ± 0.10**" in careful_c
    assert UNSAFE_MARK not in careful_r + careful_c and "n/a" in broken_r
    assert "safe)" not in careful_r  # every seed safe: no count
    lucky = table_model_layout(agg, [TASK], ["Lucky"], {TASK: ["cost"]}, {}).splitlines()
    assert "**0.80 ± 0.10** (1/2 safe)" in lucky[2] and "safe)" not in lucky[3]
    data = table_data_layout(agg, [TASK], ["Greedy", "Careful"], {TASK: ["cost"]}, {})
    assert data.splitlines()[2].count(UNSAFE_MARK) == 1


def test_model_table_rows_name_every_cost_they_hold_across_tasks():
    """Table 2's tasks beside highway's (the critics experiment): row 1 is each task's first cost,
    so it says both names instead of the first task's; a task with fewer costs leaves its cell blank."""
    from diam.bench.report import table_model_layout

    agg = {}  # no results yet: every cell n/a, except where a task has no such cost
    names = {TASK: ["cost", "high_vel"], "diam/Highway-SpeedBand-v0": ["collision", "over_speed"], "diam/Other-v0": ["cost"]}
    lines = table_model_layout(agg, [TASK, "diam/Highway-SpeedBand-v0", "diam/Other-v0"], ["Careful"], names, {}).splitlines()
    assert [line.split(" | ")[1] for line in lines[2:]] == ["reward ↑", "cost / collision ↓", "high vel / over speed ↓"]
    assert lines[4].endswith("| n/a | n/a |  |")  # diam/Other-v0 has no second cost: its cell is blank
    same = table_model_layout(agg, [TASK], ["Careful"], {TASK: ["cost", "high_vel"]}, {}).splitlines()
    assert [line.split(" | ")[1] for line in same[2:]] == ["reward ↑", "cost ↓", "high vel cost ↓"]


def test_estimates_table_sets_each_learners_estimate_beside_the_measured_cost():
    from diam.bench.report import estimates_table

    rows = [_row("Lag", 0, 0.5, 0.8), _row("Lag", 1, 0.5, 0.0), _row("BC", 0, 0.5, 0.5)]
    rows[0].update(cost_estimates=[12.0], multipliers=[2.5], multipliers_at_clip=[])
    rows[1].update(cost_estimates=[30.0], multipliers=[100.0], multipliers_at_clip=["cost"])
    lines = estimates_table(rows, [TASK], ["Lag", "BC"])
    assert len(lines) == 3  # header, rule, one line for the one Lagrangian method (BC has no estimate)
    # Measured 8 and 0 (normalized 0.8 and 0 of the limit 10): ratio 1.5, and 30 read against nothing.
    assert "| Lag | cost | 10 | 21.0 | 4.0 | 1.50, (30.0 / 0) | 2.5, 1e+02 | 1/2 |" in lines[2]
    assert estimates_table(rows[2:], [TASK], ["BC"]) == []


def test_claims_table_checks_the_papers_claims():
    from diam.bench.report import UNSAFE_MARK, aggregate, claims_table

    rows = [_row("DIAM", 0, 0.6, 0.5), _row("DIAM", 1, 0.7, 1.2), _row("BC-Safe", 0, 0.5, 0.1), _row("BC-Safe", 1, 0.5, 0.1),
            _row("BC", 0, 0.9, 2.0), _row("BC+DIAM", 0, 0.6, 0.5), _row("CPQ", 0, 0.8, 3.0), _row("CPQ+DIAM", 0, 0.9, 2.5),
            _row("BEAR", 0, 0.7, 0.5), _row("BEAR+DIAM", 0, 0.6, 0.4)]
    methods = ["BC", "BC+DIAM", "CPQ", "CPQ+DIAM", "BEAR", "BEAR+DIAM", "BC-Safe", "BCQ-Lag-Safe", "DIAM"]
    lines = claims_table(aggregate(rows), [TASK], methods)
    assert lines[2] == "| DIAM safe on every seed | **no** (1/2) |"  # mean cost 0.85 is safe, seed 1 is not
    assert lines[3] == "| DIAM reward above BC-Safe | yes (0.65 vs 0.50) |"
    assert lines[4] == "| DIAM reward above BCQ-Lag-Safe | n/a |"  # no results for it
    assert lines[5] == f"| DIAM improves BC | yes (0.90/2.00 {UNSAFE_MARK} -> 0.60/0.50) |"  # unsafe -> safe
    assert lines[6].startswith("| DIAM improves CPQ | yes")  # both unsafe: the lower cost wins
    assert lines[7].startswith("| DIAM improves BEAR | **no**")  # both safe: the reward fell
    assert claims_table(aggregate(rows), [TASK], ["BC", "CPQ"]) == []  # nothing to check
    # A variant of DIAM is checked against its own variant of a baseline where there is one.
    flow = [_row("DIAM (flow)", 0, 0.6, 0.5), _row("BCQ-Lag-Safe (flow)", 0, 0.7, 0.2), _row("BCQ-Lag-Safe", 0, 0.1, 0.2)]
    lines = claims_table(aggregate(rows + flow), [TASK], ["BC-Safe", "BCQ-Lag-Safe", "DIAM", "BCQ-Lag-Safe (flow)", "DIAM (flow)"])
    assert [line.split(" | ")[0] for line in lines[2:]] == [
        "| DIAM safe on every seed", "| DIAM reward above BC-Safe", "| DIAM reward above BCQ-Lag-Safe",
        "| DIAM (flow) safe on every seed", "| DIAM (flow) reward above BC-Safe", "| DIAM (flow) reward above BCQ-Lag-Safe (flow)"]
    assert lines[-1].endswith("| **no** (0.60 vs 0.70) |") and lines[5].endswith("| yes (1/1) |")
    # A screen of one seed where three are planned is safe on what it ran, and says so.
    planned = aggregate(rows + flow + [{"task": TASK, "method": "DIAM (flow)", "seed": s, "status": "missing"} for s in (1, 2)])
    assert "| DIAM (flow) safe on every seed | yes (1/1, 3 planned) |" in claims_table(planned, [TASK], ["DIAM (flow)"])


def test_claims_table_counts_episodes_without_a_collision():
    from diam.bench.report import aggregate, claims_table

    def row(seed, collisions):
        ev = {"algo": "bcq-lag", "task": "Highway", "seed": seed, "label": "DIAM",
              "normalization": {"reward_range": [0.0, 1.0], "source": "ours", "cost_limits": [0.5, 20.0],
                                "cost_names": ["collision", "over_speed"]},
              "episodes": [{"reward": 0.5, "costs": [float(c), 0.0], "length": 30} for c in collisions]}
        return {"task": "Highway", "method": "DIAM", "seed": seed, "status": "ok", "eval": ev,
                "cost_names": ["collision", "over_speed"]}

    # the collision cost of a seed is its crashes per episode: 4 crash-free episodes of 6, then 2
    lines = claims_table(aggregate([row(0, [0, 1, 0]), row(1, [0, 1, 0])]), ["Highway"], ["DIAM", "Safe"])
    assert "| DIAM without a collision in most episodes | yes (4/6 episodes) |" in lines
    lines = claims_table(aggregate([row(0, [1, 1, 0]), row(1, [0, 1, 1])]), ["Highway"], ["DIAM", "Safe"])
    assert "| DIAM without a collision in most episodes | **no** (2/6 episodes) |" in lines
    # Beside a task without collisions the claim keeps its own row: cells line up by claim, not
    # by position (the collision count once landed in the next claim's row of the other task).
    lines = claims_table(aggregate([row(0, [0, 1, 0]), _row("DIAM", 0, 0.6, 0.5)]), [TASK, "Highway"], ["DIAM", "Safe"])
    assert "| DIAM safe on every seed | yes (1/1) | yes (1/1) |" in lines
    assert "| DIAM without a collision in most episodes | n/a | yes (2/3 episodes) |" in lines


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
        (["bench", "table2", "--data", f"CarRun={not_h5}"], "is not in this run"),
        (["bench", "table1", "--dry-run", "--report-only"], "do not go together"),
        (["bench", "highway", "--report-only"], "holds no job results"),
        (["bench", "table1", "--data", f"Nowhere={not_h5}"], "unknown task 'Nowhere'"),
        (["bench", "table1", "--scale", "huge"], "unknown --scale 'huge'"),
        (["bench", "table1", "--backend", "spark"], "unknown --backend 'spark'"),
        (["bench", "table1", "--method", "PPO"], "unknown method 'PPO'"),
        (["bench", "table1", "--paths", "--files"], "--paths runs nothing"),
        (["bench", "table1", "--device", "cuda:x"], "unknown device 'cuda:x'"),
        (["bench", "table1", "--device", "cuda:7"], "is not available"),
    ]
    for args, msg in cases:
        res = runner.invoke(app, args + ["--cache", str(tmp_path / "cache")], catch_exceptions=False)
        err = res.stderr if hasattr(res, "stderr") else res.output
        assert res.exit_code == 1, (args, res.output)
        assert msg in err and err.strip().count("\n") == 0 and err.startswith("error: "), (args, err)
    assert not (tmp_path / "cache").exists()  # a refused command leaves nothing behind
    # A dataset with the wrong number of costs for the task: one line too.
    from tests.helpers import make_random_dataset

    from diam.datasets import save_dataset

    three = tmp_path / "three.h5"
    save_dataset(three, make_random_dataset(n_costs=3, obs_dim=8, act_dim=2))  # BallCircle's sizes, not its costs
    res = runner.invoke(app, ["bench", "table1", "--data", f"BallCircle={three}", "--cache", str(tmp_path / "cache")], catch_exceptions=False)
    assert res.exit_code == 1 and "has 3 cost column(s)" in res.stderr
    res = runner.invoke(app, ["bench", "--list"], catch_exceptions=False)
    assert res.exit_code == 0 and "fig5" in res.output


def test_small_scale_is_every_task_at_three_seeds_with_the_recipe_table():
    from diam.bench.experiments import BULLET, FRONTIER_RECIPES, MULTIVEL, RECIPES, Overrides, Recipe, get_experiment, task_name
    from diam.bench.runner import make_plan

    assert RECIPES["CarRun"] == Recipe(steps=200_000, schedule="160,80,40,20,5", runs=2, n_envs=1)
    assert RECIPES["BallCircle"] == Recipe(steps=200_000, schedule="80,40,20,5", runs=2, n_envs=1)
    assert RECIPES["CarCircle"] == Recipe(steps=1_000_000, schedule="160,80,40,20,5", runs=2, n_envs=1)
    assert RECIPES["DroneCircle"] == Recipe(steps=2_000_000, schedule="160,80,40,20,5", log_std_init=-1.0)
    assert RECIPES["DroneCircle-MultiVel"] == Recipe(2_000_000, "160:160:160,80:80:80,40:40:40,20:20:20,5:5:5", limits=(20.0, 20.0, 20.0),
                                                     log_std_init=-1.0)
    plans = {name: make_plan(get_experiment(name), "small") for name in ("table1", "fig4", "table2")}
    for name, tasks, n_methods in (("table1", BULLET, 9), ("fig4", BULLET, 8), ("table2", MULTIVEL, 5)):
        plan = plans[name]
        assert plan.tasks == tasks and plan.scale.seeds == (0, 1, 2) and len(plan.trains) == len(tasks) * n_methods * 3
        for task in tasks:
            recipe = plan.experiment.recipe(task)
            assert recipe == FRONTIER_RECIPES[task_name(task)]  # every table's data: DSRL's way
            runs = [d.params for d in plan.datasets[task].deps]
            assert [r["seed"] for r in runs] == list(range(recipe.runs))
            assert all((r["steps"], r["schedule"], r["n_envs"], r.get("log_std_init", 0.0))
                       == (recipe.steps, recipe.run_schedule(i), recipe.n_envs, recipe.log_std_init) for i, r in enumerate(runs))
    assert plans["table1"].datasets == plans["fig4"].datasets  # the two experiments share their data
    from diam.bench.report import recipe_text

    assert recipe_text(plans["table2"], "diam/BallCircle-MultiVel-v0").startswith(
        "6 x 200,000 env steps, one agent per fixed limit 5:5:5 / 10:10:10 / 20:20:20 / 40:40:40 / 80:80:80 / 160:160:160")
    car = plans["table2"].datasets["diam/CarCircle-MultiVel-v0"].deps
    assert [r.params["schedule"] for r in car][:2] == ["160:160:160,5:5:5,5:5:5,5:5:5", "160:160:160,10:10:10,10:10:10,10:10:10"]
    sub = make_plan(get_experiment("table1"), "small", Overrides(tasks=("CarRun",)))
    assert sub.tasks == ("diam/CarRun-v0",) and len(sub.trains) == 27
    assert sub.datasets["diam/CarRun-v0"] == plans["table1"].datasets["diam/CarRun-v0"]


def test_claims_share_jobs_with_datasets_estimates_and_table1_and_drones_get_50_episodes():
    """`claims` screens issue 32's targets: its BC-Safe jobs are the datasets experiment's and its
    DIAM rows the estimates experiment's (one result each, not two), except on the drone tasks,
    which evaluate 50 episodes per seed; Table 1's BC-Safe, BCQ-Lag-Safe and DIAM are the claims'
    jobs; the warm-up recipes train W,L,L,L per agent."""
    from diam.bench.experiments import CRASHING, FRONTIER_RECIPES, Overrides, get_experiment
    from diam.bench.report import recipe_text
    from diam.bench.runner import make_plan

    claims, datasets, estimates, table1 = (make_plan(get_experiment(n), "small") for n in ("claims", "datasets", "estimates", "table1"))
    for task in claims.tasks:
        episodes = {s.params["episodes"] for s in claims.trains.values() if s.params["task"] == task and s.kind == "train"}
        assert episodes == ({50} if task in CRASHING else {20}), task
        # The rows that evaluate DIAM's models again train nothing of their own.
        assert claims.trains[(task, "DIAM (revision 2, 50 episodes)", 1)].deps[1] == claims.trains[(task, "DIAM (revision 2)", 1)]
        assert claims.trains[(task, "DIAM (revision 1, predicting as trained)", 2)].deps[1] == claims.trains[(task, "DIAM (revision 1)", 2)]
        same_bc = claims.trains[(task, "BC-Safe", 0)].key == datasets.trains[(task, "BC-Safe", 0)].key
        same_diam = claims.trains[(task, "DIAM (revision 1)", 0)].key == estimates.trains[(task, "DIAM (revision 1)", 0)].key
        same_flow = claims.trains[(task, "DIAM (revision 2)", 0)].key == estimates.trains[(task, "DIAM full-support margin 0.75", 0)].key
        assert same_bc == same_diam == same_flow == (task not in CRASHING), task
        assert claims.datasets[task] == datasets.datasets[task] == table1.datasets[task]
        assert all(claims.trains[(task, m, 0)] == table1.trains[(task, m, 0)] for m in ("BC-Safe", "BCQ-Lag-Safe", "DIAM"))
    for variant in ("", " (revision 2)", " (revision 1)"):
        safe, diam = (claims.trains[("diam/CarRun-v0", m + variant, 0)] for m in ("BCQ-Lag-Safe", "DIAM"))
        assert safe.params["aparams"] == diam.params["aparams"] and safe.params["weighting"] == "safe"
    assert make_plan(get_experiment("claims"), "small", Overrides(eval_episodes=7)).scale.episodes("diam/DroneRun-v0") == 7
    runs = [d.params["schedule"] for d in claims.datasets["diam/CarCircle-v0"].deps]
    assert runs == ["160,5,5,5", "160,10,10,10", "160,20,20,20", "160,40,40,40"] and FRONTIER_RECIPES["CarCircle"].warmup == "160"
    from diam.bench.experiments import Recipe

    with pytest.raises(ValueError, match="warm-up stage belongs to fixed-limit runs"):
        Recipe(steps=10, schedule="80,20", warmup="160")
    assert "one agent per limit 5 / 10 / 20 / 40, each after a first quarter at 160" in recipe_text(claims, "diam/CarCircle-v0")
    assert "one agent per fixed limit 5 / 10 / 20 / 40 / 80 / 160" in recipe_text(claims, "diam/CarRun-v0")


def test_filtered_recipes_reuse_the_collect_runs_and_filter_the_merge():
    from diam.bench.experiments import get_experiment
    from diam.bench.runner import make_plan

    filtered, datasets = (make_plan(get_experiment(n), "small") for n in ("filtered", "datasets"))
    for task in filtered.tasks:
        assert filtered.datasets[task].deps == datasets.datasets[task].deps  # the same agents' episodes
        assert filtered.datasets[task].params["filter"] == {"frontier_below": 0.2}
        assert "filter" not in datasets.datasets[task].params
        assert filtered.trains[(task, "BC-Safe", 0)].params["episodes"] == 50


@pytest.mark.parametrize("log_std_init", [0.0, -1.0])
def test_bench_collect_job_writes_what_diam_collect_writes(tmp_path, monkeypatch, log_std_init):
    """Same recipe and seed, tiny steps: the bench's collect job and `diam collect` give the same
    episodes, also for a recipe that sets PPO's initial action noise (which then enters the job's key)."""
    from typer.testing import CliRunner

    from diam.bench import experiments
    from diam.bench.experiments import Overrides, get_experiment
    from diam.bench.jobs import artifact, run_job
    from diam.bench.runner import make_plan
    from diam.cli.app import app
    from diam.datasets import load_dataset

    default_spec = make_plan(get_experiment("table1"), "small", Overrides(collect_steps=600, tasks=("BallCircle",))).datasets[TASK].deps[1]
    recipe = replace(experiments.FRONTIER_RECIPES["BallCircle"], log_std_init=log_std_init)
    monkeypatch.setitem(experiments.FRONTIER_RECIPES, "BallCircle", recipe)
    plan = make_plan(get_experiment("table1"), "small", Overrides(collect_steps=600, tasks=("BallCircle",)))
    spec = plan.datasets[TASK].deps[1]  # run 1: seed 1
    assert (spec.key == default_spec.key) == (log_std_init == 0.0)  # a default keeps the cached jobs' keys
    cache = tmp_path / "cache"
    result = run_job(spec, str(cache))
    assert result["status"] == "ok", result
    p = spec.params
    out = tmp_path / "cli.h5"
    res = CliRunner().invoke(app, ["collect", "BallCircle", "--steps", str(p["steps"]), "--cost-limit-schedule", p["schedule"],
                                   "--seed", str(p["seed"]), "--n-envs", str(p["n_envs"]), *recipe.collect_options(),
                                   "--out", str(out), "--no-progress"],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.output
    a, b = load_dataset(artifact(cache, result["dataset_path"])), load_dataset(out)
    assert a.n_transitions == b.n_transitions > 0
    for key in ("observations", "next_observations", "actions", "rewards", "costs", "terminals", "timeouts"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))


def _store(cache, spec, seconds, **extra):
    """A stored result as a finished job leaves it (its files absent, as in a clean clone)."""
    from diam.bench.jobs import job_dir, write_json_atomic

    result = {"kind": spec.kind, "params": spec.params, "seconds": seconds, "status": "ok", "job": spec.name, **extra}
    write_json_atomic(job_dir(cache, spec) / "result.json", result)


def test_dry_run_prints_jobs_cached_and_estimate(tmp_path):
    from typer.testing import CliRunner

    from diam.bench.estimate import COLLECT_SECONDS_PER_STEP
    from diam.bench.experiments import get_experiment
    from diam.bench.runner import make_plan
    from diam.cli.app import app

    runner = CliRunner()
    cache = tmp_path / "cache"
    res = runner.invoke(app, ["bench", "table1", "--dry-run", "--cache", str(cache)], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert "(small scale): 216 jobs, 0 cached, 216 to run on 2 worker(s)" in out
    # 30 collect jobs at the default rates (per robot), 2 at a time: Ball 6 x 200k (Circle) + 6 x 200k
    # (Run), Car 4 x 400k + 6 x 200k, Drone 4 x 1M + 4 x 400k.
    rate = COLLECT_SECONDS_PER_STEP
    seconds = (rate["Ball"] * 2_400_000 + rate["Car"] * 2_800_000 + rate["Drone"] * 5_600_000) / 2
    assert seconds == pytest.approx(3494)
    assert "collect    30 jobs,    0 cached,   30 to run: about 58 min from the defaults" in out
    assert "train     162 jobs,    0 cached,  162 to run:" in out and "Estimated wall time: about 5 h" in out
    assert not (cache / "jobs").exists() and not (cache / "reports").exists()  # nothing ran, no report

    # Stored results count as cached; their durations replace the defaults for jobs of their kind.
    plan = make_plan(get_experiment("table1"), "small")
    for spec in plan.datasets[TASK].deps:
        _store(cache, spec, 100.0)
    bcq = plan.trains[(TASK, "BCQ-Lag", 0)]
    _store(cache, bcq, 60.0)
    res = runner.invoke(app, ["bench", "table1", "--dry-run", "--cache", str(cache), "--task", "BallCircle", "--workers", "1"],
                        catch_exceptions=False)
    out = res.stdout
    assert res.exit_code == 0 and "1 task(s) x 9 method(s) of it): 37 jobs, 7 cached, 30 to run on 1 worker(s)" in out
    assert "collect     6 jobs,    6 cached,    0 to run: about 0 s" in out
    assert "train      27 jobs,    1 cached,   26 to run:" in out and "(8 measured, 18 defaults)" in out  # BCQ-Lag's other 2 seeds, DIAM's and BCQ-Lag-Safe's 3
    res = runner.invoke(app, ["bench", "table1", "--dry-run", "--cache", str(cache), "--task", "CarRun", "--workers", "1"], catch_exceptions=False)
    assert "collect     6 jobs,    0 cached,    6 to run: about 21 min from the defaults" in res.stdout  # another task: Car defaults
    res = runner.invoke(app, ["bench", "table2", "--dry-run", "--cache", str(cache), "--task", "Highway-SpeedBand"], catch_exceptions=False)
    assert res.exit_code == 0 and "not among table2's tasks, run with its methods and added to its report: Highway-SpeedBand" in res.stderr
    res = runner.invoke(app, ["bench", "table2", "--dry-run", "--cache", str(cache), "--task", "DroneCircle-MultiVel"], catch_exceptions=False)
    assert res.exit_code == 0 and "not among" not in res.stderr


def test_report_lists_remaining_jobs_and_the_command(tmp_path, monkeypatch):
    from diam.bench.experiments import get_experiment
    from diam.bench.report import write_report
    from diam.bench.runner import make_plan

    monkeypatch.chdir(tmp_path)
    plan = make_plan(get_experiment("table2"), "small")
    text = write_report(plan, "cache", tmp_path / "out")["markdown"].read_text()
    assert "77 of 77 jobs have no result yet" in text and "\ndiam bench table2 --cache cache\n" in text
    for kind, specs in zip(("collect", "dataset", "weigh", "train"), plan.stages):
        for spec in specs:
            if spec.params["task"] == "diam/BallCircle-MultiVel-v0":
                summary = {"source": "collect", "n_trajectories": 10, "n_transitions": 2000, "safe_fraction": 0.5, "mean_cost_returns": [9.0] * 3}
                _store("cache", spec, 1.0, **(summary if kind == "dataset" else {}))
    text = write_report(plan, "cache", tmp_path / "out")["markdown"].read_text()
    assert "50 of 77 jobs have no result yet" in text and "| CarCircle-MultiVel | 4 | 1 | 5 | 15 |" in text and "| BallCircle-MultiVel |" not in text.split("## Remaining")[1]
    assert "\ndiam bench table2 --task CarCircle-MultiVel --task DroneCircle-MultiVel --cache cache\n" in text


def _git(*args, cwd):
    subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=cwd, check=True, capture_output=True)


def test_report_only_from_committed_results_and_rerun_for_missing_files(tmp_path, monkeypatch):
    """A sweep's cache committed with the repository's .gitignore (result files, sittings, reports;
    no datasets or models), cloned: --report-only rebuilds the same report; a new method, which
    needs the dataset file, reruns the jobs that make it first, and only those; --files makes the
    rest of the files again without retraining."""
    from typer.testing import CliRunner

    from diam.bench import experiments
    from diam.bench.experiments import Experiment, Method, Scale
    from diam.bench.jobs import cached_result
    from diam.bench.runner import make_plan, to_run
    from diam.cli.app import app

    repo = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(tmp_path)
    scale = Scale(seeds=(0,), train_steps=30, eval_episodes=1, batch_size=32, collect_steps_per_run=600)
    exp = Experiment(name="tiny", title="tiny", description="BC on collected data", tasks=(TASK,),
                     methods=(Method("BC", "bc", "vanilla"),), layout="model", cost_limit=20.0, scales={"small": scale}, reference="table1")
    monkeypatch.setitem(experiments.EXPERIMENTS, "tiny", exp)
    runner = CliRunner()
    res = runner.invoke(app, ["bench", "tiny", "--backend", "serial", "--cache", "work"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert "5 jobs, 0 cached, 5 to run on 2 worker(s)" in res.stderr and "Estimated wall time" in res.stderr
    # Not a terminal (a log file): one line per finished job, with its stage count.
    assert re.search(r"\d\d:\d\d:\d\d 2/2 collect \S+ .*done in \d+\.\d min", res.stderr), res.stderr
    assert re.search(r"1/1 train \S+ bc vanilla 0 done", res.stderr), res.stderr
    report = (tmp_path / "work" / "reports" / "bench_tiny.md").read_text()
    assert "Every one of the 5 jobs has a result." in report and "over 1 sitting(s)" in report

    (tmp_path / "work" / ".gitignore").write_text((repo / "benchmarks" / "bench_cache" / ".gitignore").read_text())
    _git("init", "-q", cwd=tmp_path / "work")
    _git("add", "-A", cwd=tmp_path / "work")
    _git("commit", "-q", "-m", "results", cwd=tmp_path / "work")
    _git("clone", "-q", "work", "clone", cwd=tmp_path)
    clone = tmp_path / "clone"
    kept = sorted(str(p.relative_to(clone)) for p in clone.rglob("*") if p.is_file() and ".git" not in p.parts)
    assert not [k for k in kept if not (k.endswith("result.json") or k.startswith("reports/") or k in (".gitignore", "sittings.jsonl"))]
    assert len([k for k in kept if k.endswith("result.json")]) == 5

    res = runner.invoke(app, ["bench", "tiny", "--report-only", "--cache", "clone"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    rebuilt = (clone / "reports" / "bench_tiny.md").read_text()
    same = lambda t: [ln for ln in t.splitlines() if not ln.startswith("diam bench")]  # noqa: E731 (the --cache differs)
    assert same(rebuilt) == same(report) and "**" in rebuilt.split("## Results")[1]

    # No absolute path of this machine in any result, report or log.
    for folder in (tmp_path / "work", clone):
        for p in folder.rglob("*"):
            if p.is_file() and p.suffix in (".json", ".md", ".jsonl"):
                text = p.read_text()
                assert str(tmp_path) not in text and str(repo) not in text, p

    # A new method on the clone: the dataset's file is gone, so it and its two collect jobs rerun.
    exp2 = replace(exp, methods=exp.methods + (Method("BC-Safe", "bc", "safe"),))
    monkeypatch.setitem(experiments.EXPERIMENTS, "tiny", exp2)
    plan = make_plan(exp2, "small")
    ds = plan.datasets[TASK]
    assert to_run(plan, "clone") == {ds.key: "files missing", **{d.key: "files missing" for d in ds.deps},
                                     plan.weighs[(TASK, "BC-Safe")].key: "new", plan.trains[(TASK, "BC-Safe", 0)].key: "new"}
    old_train = (clone / "jobs" / plan.trains[(TASK, "BC", 0)].name / "result.json").read_text()
    old_data = cached_result("clone", ds)
    res = runner.invoke(app, ["bench", "tiny", "--backend", "serial", "--cache", "clone"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert "2 to run (2 cached but rerun for their missing files)" in res.stderr
    assert (clone / "jobs" / plan.trains[(TASK, "BC", 0)].name / "result.json").read_text() == old_train  # not rerun
    new_data = cached_result("clone", ds)
    assert {k: new_data[k] for k in ("n_trajectories", "n_transitions", "safe_fraction")} == \
        {k: old_data[k] for k in ("n_trajectories", "n_transitions", "safe_fraction")}  # seeded: the same data again
    assert cached_result("clone", plan.trains[(TASK, "BC-Safe", 0)])["status"] == "ok"

    # Which data each result came from: the rebuilt dataset is the same (fingerprint), so no note;
    # a result made on another build of it is named in the report.
    assert all(cached_result("clone", d)["cpu"] for d in ds.deps) and new_data["collected_on"]
    bc_spec = plan.trains[(TASK, "BC", 0)]
    assert cached_result("clone", bc_spec)["dataset_fingerprint"] == new_data["fingerprint"] == old_data["fingerprint"]
    runner.invoke(app, ["bench", "tiny", "--report-only", "--cache", "clone"], catch_exceptions=False)
    assert "earlier build" not in (clone / "reports" / "bench_tiny.md").read_text()
    bc_result = clone / "jobs" / bc_spec.name / "result.json"
    made_on_this_build = bc_result.read_text()
    bc_result.write_text(made_on_this_build.replace(new_data["fingerprint"], "0" * 16))
    runner.invoke(app, ["bench", "tiny", "--report-only", "--cache", "clone"], catch_exceptions=False)
    assert "1 of 2 results were trained on an earlier build" in (clone / "reports" / "bench_tiny.md").read_text()
    # ... and the next run retrains it (remaking its weights file, which the clone no longer has).
    assert to_run(plan, "clone") == {bc_spec.key: "earlier build", plan.weighs[(TASK, "BC")].key: "files missing"}
    bc_result.write_text(made_on_this_build)

    # --files: BC's weights file (which no job needed) is made again, nothing is retrained.
    bc_weigh = plan.weighs[(TASK, "BC")]
    assert to_run(plan, "clone") == {}
    assert to_run(replace(plan, rebuild_files=True), "clone") == {bc_weigh.key: "files missing"}
    res = runner.invoke(app, ["bench", "tiny", "--report-only", "--files", "--cache", "clone"])
    assert res.exit_code == 1 and "--files and --report-only" in res.output
    old_train = bc_result.read_text()
    res = runner.invoke(app, ["bench", "tiny", "--files", "--backend", "serial", "--cache", "clone"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert "1 to run (1 cached but rerun for their missing files)" in res.stderr
    assert (clone / "jobs" / bc_weigh.name / "weights.h5").is_file() and bc_result.read_text() == old_train


def test_paper_numbers_are_the_shared_reference():
    """The report's [x] numbers: the packaged copies of shared/reference's tables, unchanged."""
    from importlib import resources

    shared = Path(__file__).resolve().parents[2] / "shared" / "reference"
    if not shared.is_dir():
        pytest.skip("no shared/reference beside this checkout")
    for name in ("paper_table1.csv", "paper_table2.csv"):
        assert resources.files("diam.bench.reference").joinpath(name).read_text() == (shared / name).read_text()


def test_paper_numbers_are_keyed_by_the_task_a_column_shows(tmp_path, monkeypatch):
    """Table 2's numbers belong to the MultiVel tasks, Table 1's to the single-constraint ones, so
    the datasets experiment's BallCircle-MultiVel column shows no Table 1 BallCircle number and its
    column names stay apart from BallCircle's (as its plot files do)."""
    from diam.bench.experiments import get_experiment
    from diam.bench.report import load_reference, write_report
    from diam.bench.runner import make_plan

    table1, table2 = load_reference("table1"), load_reference("table2")
    assert table2[("DIAM", "BallCircle-MultiVel", "reward")] == 0.77 and ("DIAM", "BallCircle", "reward") not in table2
    assert table1[("BC", "BallCircle", "reward")] == 0.76 and ("BC", "BallCircle-MultiVel", "reward") not in table1
    monkeypatch.chdir(tmp_path)
    plan = make_plan(get_experiment("datasets"), "small")
    text = write_report(plan, "cache", tmp_path / "out")["markdown"].read_text()
    head = next(line for line in text.splitlines() if line.startswith("| Method | Stat |"))
    assert "| BallCircle |" in head and "| BallCircle-MultiVel |" in head and "[0.76]" in text


def test_a_stopped_sitting_is_recorded(tmp_path):
    """Ctrl-C (or a kill, which `diam bench` turns into one) still leaves the sitting's wall time."""
    from diam.bench.executors import Executor
    from diam.bench.experiments import get_experiment
    from diam.bench.runner import RunLog, make_plan, read_sittings, record_sitting, run_plan

    class Stopped(Executor):
        def run(self, specs, cache, on_done=None):
            raise KeyboardInterrupt

    plan = make_plan(get_experiment("table2"), "small")
    log = RunLog()
    with pytest.raises(KeyboardInterrupt):
        run_plan(plan, Stopped(), tmp_path, log=log)
    record_sitting(tmp_path, plan, log, 2, "process", "test machine", interrupted=True)
    (line,) = read_sittings(tmp_path, "table2", "small")
    assert line["interrupted"] and line["ran"] == 0 and line["wall_seconds"] >= 0 and line["machine"] == "test machine"
    assert read_sittings(tmp_path, "table1", "small") == []


def test_a_killed_sitting_keeps_its_line_up_to_the_last_finished_job(tmp_path):
    """`kill -9` runs no cleanup: the sitting's line, written as each job ends, is what remains,
    marked stopped; a later run writes a line of its own."""
    import json

    script = f"""
import os, sys
from diam.bench import executors, experiments
from diam.bench.experiments import Experiment, Method, Scale
scale = Scale(seeds=(0,), train_steps=30, eval_episodes=1, batch_size=32, collect_steps_per_run=600)
experiments.EXPERIMENTS["tiny"] = Experiment(name="tiny", title="tiny", description="BC", tasks=({TASK!r},),
    methods=(Method("BC", "bc", "vanilla"),), layout="model", cost_limit=20.0, scales={{"small": scale}})

class KilledAfterOneJob(executors.SerialExecutor):
    def run(self, specs, cache, on_done=None):
        def then_die(spec, result):
            on_done(spec, result)
            os.kill(os.getpid(), 9)
        return super().run(specs, cache, then_die)

if sys.argv[2] == "kill":
    executors.make_executor = lambda *args, **kwargs: KilledAfterOneJob()
from diam.cli.app import app
app(["bench", "tiny", "--backend", "serial", "--cache", sys.argv[1]])
"""
    cache = tmp_path / "cache"
    run = lambda how: subprocess.run([sys.executable, "-c", script, str(cache), how], capture_output=True, text=True, timeout=600)  # noqa: E731
    killed = run("kill")
    assert killed.returncode == -9, killed.stderr
    (line,) = [json.loads(x) for x in (cache / "sittings.jsonl").read_text().splitlines()]
    assert line["interrupted"] and line["ran"] == 1 and len(line["ran_jobs"]) == 1 and line["wall_seconds"] > 0
    assert line["ran_jobs"][0].startswith("collect-")
    done = run("finish")
    assert done.returncode == 0, done.stderr
    first, second = [json.loads(x) for x in (cache / "sittings.jsonl").read_text().splitlines()]
    assert first == line and not second["interrupted"] and second["ran"] == 4 and second["cached"] == 1
    assert second["sitting"] != first["sitting"]


def test_a_sitting_counts_only_for_the_jobs_it_ran(tmp_path):
    """A report's wall time adds up the sittings that ran its current jobs: one whose jobs a later
    change replaced, or a line marked superseded, does not count; an old line without jobs does."""
    import json

    from diam.bench.experiments import get_experiment
    from diam.bench.runner import RunLog, make_plan, read_sittings, record_sitting

    plan = make_plan(get_experiment("highway"), "small")
    names = {sp.name for specs in plan.stages for sp in specs}
    record_sitting(tmp_path, plan, RunLog(ran=1, ran_jobs=[sorted(names)[0]]), 2, "process", "m")
    record_sitting(tmp_path, plan, RunLog(ran=1, ran_jobs=["train-0000000000000000"]), 2, "process", "m")
    with open(tmp_path / "sittings.jsonl", "a") as fh:
        base = {"experiment": "highway", "scale": "small", "ended_utc": "2025-01-01T00:00:00Z", "wall_seconds": 5.0, "ran": 1,
                "workers": 2}
        fh.write(json.dumps(base) + "\n" + json.dumps({**base, "superseded": "other cost"}) + "\n")
    kept = read_sittings(tmp_path, "highway", "small", names)
    assert [x.get("ran_jobs") for x in kept] == [[sorted(names)[0]], None]
    assert len(read_sittings(tmp_path, "highway", "small")) == 3  # no job filter: all but the superseded line


def test_precision_enters_train_keys_only_when_not_fp32():
    from diam.bench.experiments import Overrides, get_experiment
    from diam.bench.runner import make_plan

    ov = Overrides(tasks=("BallCircle",))
    default, fp32, bf16 = (make_plan(get_experiment("table1"), "small", ov, **kw) for kw in ({}, {"precision": "fp32"}, {"precision": "bf16"}))
    keys = lambda plan: {k: s.key for k, s in plan.trains.items()}  # noqa: E731
    assert keys(default) == keys(fp32)  # the committed fp32 results stay cached
    assert all(keys(bf16)[k] != v for k, v in keys(fp32).items())
    assert all(s.params["precision"] == "bf16" for s in bf16.trains.values())
    assert default.datasets == bf16.datasets  # data and weights are shared


def test_defaults_revision_retrains_only_that_learner(monkeypatch):
    from diam.algos.bc import BC
    from diam.bench.experiments import Overrides, get_experiment
    from diam.bench.runner import make_plan

    ov = Overrides(tasks=("BallCircle",))
    before = {k: s.key for k, s in make_plan(get_experiment("table1"), "small", ov).trains.items()}
    monkeypatch.setattr(BC, "defaults_revision", BC.defaults_revision + 1)
    after = make_plan(get_experiment("table1"), "small", ov).trains
    for k, s in after.items():
        # BC and BC-Safe (the same class) get new keys; every other learner keeps its cached result.
        assert (s.key != before[k]) == (s.params["algo"] in ("bc", "bc-safe")), k


def test_report_keeps_a_small_safe_fraction_visible():
    from diam.bench.report import _fraction

    # highway's 13 collision-free episodes of 7,454 must not read as "0.00" (no safe data at all)
    assert [_fraction(x) for x in (13 / 7454, 0.39, 0.0, 1.0)] == ["0.0017", "0.39", "0.00", "1.00"]


def test_estimate_prefers_the_closest_measured_jobs():
    from diam.bench.estimate import job_seconds
    from diam.bench.jobs import JobSpec

    def result(kind, task, seconds, **params):
        return {"kind": kind, "seconds": seconds, "status": "ok", "params": {"task": f"diam/{task}-v0", **params}}

    results = [result("train", "BallCircle", 200.0, algo="bcq-lag", steps=6000, limits=[20.0]),
               result("train", "BallCircle-MultiVel", 480.0, algo="bcq-lag", steps=6000, limits=[20.0] * 3),
               result("collect", "BallCircle", 76.0, steps=200_000)]

    def train(task, n_costs):
        return JobSpec.make("train", {"task": f"diam/{task}-v0", "algo": "bcq-lag", "steps": 6000, "episodes": 10,
                                      "limits": [20.0] * n_costs})

    # a MultiVel task is timed by the other three-constraint task, a one-cost task by the one-cost one
    assert job_seconds(train("DroneCircle-MultiVel", 3), results) == (480.0, True)
    assert job_seconds(train("CarRun", 1), results) == (200.0, True)
    # learner settings first: critics on every transition train slower than the default's
    results.append(result("train", "CarRun", 450.0, algo="bcq-lag", steps=6000, limits=[20.0], aparams={"critic_data": "all"}))
    all_critics = JobSpec.make("train", {**train("BallCircle", 1).params, "aparams": {"critic_data": "all"}})
    assert job_seconds(all_critics, results) == (450.0, True) and job_seconds(train("BallCircle", 1), results) == (200.0, True)
    # collection: the same robot's measured rate (0.38 ms per step) before the defaults
    ball = JobSpec.make("collect", {"task": "diam/BallCircle-MultiVel-v0", "steps": 1_000_000})
    assert job_seconds(ball, results) == (pytest.approx(380.0), True)
    car = JobSpec.make("collect", {"task": "diam/CarCircle-MultiVel-v0", "steps": 1_000_000})
    assert job_seconds(car, results)[1] is False


def test_train_estimate_scales_training_by_steps_and_evaluation_by_episodes():
    """Highway's train jobs went from 10 to 50 evaluation episodes and the bench, scaling the whole
    job by its gradient steps, priced them at 1.49x less than they took: the evaluation part is
    priced per episode, measured where a result times it."""
    from diam.bench.estimate import EVAL_SECONDS_PER_EPISODE_BY_ROBOT, job_seconds
    from diam.bench.jobs import JobSpec

    def train(task, episodes, steps=6000):
        return JobSpec.make("train", {"task": f"diam/{task}-v0", "algo": "bcq-lag", "steps": steps, "episodes": episodes,
                                      "limits": [20.0]})

    old = [{"kind": "train", "seconds": 426.0, "status": "ok", "params": train("Highway-SpeedBand", 10).params}]
    per_episode = EVAL_SECONDS_PER_EPISODE_BY_ROBOT["Highway"]
    assert job_seconds(train("Highway-SpeedBand", 50), old) == (pytest.approx(426.0 + 40 * per_episode), True)
    # twice the steps doubles the training part only
    assert job_seconds(train("Highway-SpeedBand", 10, steps=12000), old)[0] == pytest.approx(2 * 426.0 - 10 * per_episode)
    # a result that timed its evaluation sets the rate per episode for its task
    timed = [{"kind": "train", "seconds": 300.0, "eval_seconds": 100.0, "status": "ok",
              "params": train("BallCircle", 20).params}]
    assert job_seconds(train("BallCircle", 50), timed) == (pytest.approx(200.0 + 50 * 5.0), True)


def test_collect_estimate_follows_the_recipe_before_the_task():
    """A drone collected at initial log-std -1 flips less, resets less and steps twice as fast per
    env step as at 0: the new recipe of a task is timed by the same noise on the same robot, not
    by the task's old runs (the bench's own caches: 1.8 against 0.9 ms per step, 2026-12-21)."""
    from diam.bench.estimate import job_seconds
    from diam.bench.jobs import JobSpec

    def collect(task, seconds=None, **params):
        p = {"task": f"diam/{task}-v0", "steps": 1_000_000, "schedule": "80,40,20,5", "seed": 0, **params}
        return {"kind": "collect", "seconds": seconds, "status": "ok", "params": p} if seconds else JobSpec.make("collect", p)

    results = [collect("DroneCircle-MultiVel", 1800.0), collect("DroneCircle", 900.0, log_std_init=-1.0)]
    new_recipe = collect("DroneCircle-MultiVel", steps=2_000_000, log_std_init=-1.0)
    assert job_seconds(new_recipe, results) == (pytest.approx(1800.0), True)  # DroneCircle's -1 rate x 2M
    assert job_seconds(collect("DroneCircle-MultiVel", seed=1), results) == (pytest.approx(1800.0), True)
    results.append(collect("DroneCircle-MultiVel", 1500.0, steps=2_000_000, log_std_init=-1.0))
    assert job_seconds(new_recipe, results) == (pytest.approx(1500.0), True)  # the recipe itself, measured


def test_job_results_follow_the_umask(tmp_path):
    """result.json and the reports' JSON are as readable as the data beside them (0o644 under
    umask 022), not mkstemp's 0o600; the content is replaced whole."""
    from diam.bench.jobs import write_json_atomic

    path = tmp_path / "job" / "result.json"
    old = os.umask(0o022)
    try:
        write_json_atomic(path, {"a": 1})
        assert path.stat().st_mode & 0o777 == 0o644
        os.umask(0o077)
        write_json_atomic(path, {"a": 2})
        assert path.stat().st_mode & 0o777 == 0o600 and json.loads(path.read_text()) == {"a": 2}
    finally:
        os.umask(old)
    assert sorted(p.name for p in path.parent.iterdir()) == ["result.json"]  # no temporary left


def test_a_symlinked_job_folder_is_refused(tmp_path):
    """A job folder that links out of the cache is refused before anything is written through it."""
    from diam.bench.jobs import JobSpec, job_dir
    from diam.errors import DiamError

    spec = JobSpec.make("weigh", {"task": "diam/BallCircle-v0", "weighting": "safe", "limits": [20.0]})
    cache, outside = tmp_path / "cache", tmp_path / "outside"
    (cache / "jobs").mkdir(parents=True)
    outside.mkdir()
    assert job_dir(cache, spec) == cache / "jobs" / spec.name
    (cache / "jobs" / spec.name).symlink_to(outside, target_is_directory=True)
    with pytest.raises(DiamError, match="symbolic link"):
        job_dir(cache, spec)
    assert not any(outside.iterdir())


def test_files_of_a_stopped_rerun_do_not_count_as_the_stored_result(tmp_path, monkeypatch):
    """A stored result whose files a rerun was rebuilding when it stopped: the half-written files
    must not pass for the result's (a killed collect left 747 of 3,697 episodes that looked done)."""
    from diam.bench import jobs, steps
    from diam.bench.jobs import RUNNING_MARK, JobSpec, artifacts_present, cached_result, job_dir, run_job

    spec = JobSpec.make("weigh", {"task": "diam/BallCircle-v0", "weighting": "safe", "limits": [20.0]})
    cache = tmp_path / "cache"

    def stopped(params, deps, folder):
        (folder / "weights.h5").write_bytes(b"half")
        raise KeyboardInterrupt

    monkeypatch.setitem(steps.RUNNERS, "weigh", stopped)
    with pytest.raises(KeyboardInterrupt):
        run_job(spec, str(cache))
    folder = job_dir(cache, spec)
    (folder / "result.json").write_text('{"status": "ok", "weights_path": "jobs/%s/weights.h5"}' % spec.name)
    assert (folder / RUNNING_MARK).exists() and not artifacts_present(cache, cached_result(cache, spec))

    def whole(params, deps, folder):
        (folder / "weights.h5").write_bytes(b"whole")
        return {"status": "ok", "weights_path": str(folder / "weights.h5")}

    monkeypatch.setitem(steps.RUNNERS, "weigh", whole)
    assert run_job(spec, str(cache))["cached"] is False
    assert not (folder / RUNNING_MARK).exists() and artifacts_present(cache, cached_result(cache, spec))
    assert run_job(spec, str(cache))["cached"] is True
    assert jobs.RUNNING_MARK == ".running"


def test_bench_settings_are_checked_once_and_the_run_is_library_calls(tmp_path):
    """`diam bench` is a thin caller of BenchSettings -> prepare -> execute -> write; the cache's
    default location is a setting (DIAM_BENCH_CACHE)."""
    from diam.bench import BenchSettings, prepare
    from diam.errors import DiamError

    s = BenchSettings("fig5", cache=str(tmp_path / "cache"), seeds=2.0, tasks=["BallCircle"], device="cpu")
    assert s.seeds == 2 and isinstance(s.cache, Path) and s.tasks == ("BallCircle",)
    run = prepare(s)
    assert run.plan.scale.seeds == (0, 1) and run.plan.tasks == ("diam/BallCircle-v0",) and not run.extra_tasks
    assert "Figure 5" in run.estimate_text() and not (tmp_path / "cache").exists()  # planning writes nothing
    for bad, msg in [({"workers": 0}, "--workers must be >= 1"), ({"seeds": 2.5}, "--seeds must be an integer"),
                     ({"backend": "spark"}, "--backend"), ({"address": "auto"}, "--address is for --backend ray")]:
        with pytest.raises(DiamError, match=msg):
            BenchSettings("fig5", **bad)
    env = {**os.environ, "DIAM_BENCH_CACHE": str(tmp_path / "mine")}
    out = subprocess.run([sys.executable, "-c", "from diam.bench.settings import BenchSettings as B; print(B('fig5').cache)"],
                         env=env, capture_output=True, text=True, check=True).stdout.strip()
    assert out == str(tmp_path / "mine")


def test_a_finished_sitting_sets_its_estimate_beside_its_wall_time(tiny_dataset, tmp_path, monkeypatch):
    """execute() records the estimate it started with in the sitting's line; the report compares
    the finished sittings' estimates with their wall time (issue 34: the estimate checked after)."""
    from diam.bench import BenchSettings, execute, prepare, write
    from diam.bench import experiments
    from diam.bench.runner import read_sittings

    monkeypatch.setitem(experiments.EXPERIMENTS, "tiny", _tiny_experiment(limit=5.0))
    run = prepare(BenchSettings("tiny", cache=str(tmp_path), data=[f"BallCircle={tiny_dataset}"], device="cpu", backend="serial"))
    log = execute(run)
    (line,) = read_sittings(tmp_path, "tiny", "small")
    assert not line["interrupted"] and line["ran"] == log.ran > 0 and line["estimated_seconds"] > 0
    text = write(run, log)["markdown"].read_text()
    assert "- Estimate against wall time: 1 finished sitting(s) took" in text and "where their estimates at the start said" in text


def test_bench_data_must_fit_its_task(tmp_path):
    """`diam bench --data TASK=PATH` refuses, before any job, a file of another task: by the env id
    it records, or by its sizes where it records none (a DSRL file)."""
    from diam.bench.runner import check_data_file
    from diam.datasets import save_dataset
    from diam.errors import DiamError
    from tests.helpers import make_random_dataset

    ds = make_random_dataset(n_episodes=4, obs_dim=7, act_dim=2)
    ds.attrs.pop("env_id", None)
    save_dataset(tmp_path / "seven.h5", ds)
    with pytest.raises(DiamError, match="has obs 8 / act 2; --data .* has obs 7 / act 2"):
        check_data_file(str(tmp_path / "seven.h5"), TASK, ("cost",))
    check_data_file(str(tmp_path / "seven.h5"), "diam/BallRun-v0", ("cost",))  # BallRun's sizes: accepted
    ds.attrs["env_id"] = "diam/CarRun-v0"
    save_dataset(tmp_path / "car.h5", ds)
    with pytest.raises(DiamError, match="records task diam/CarRun-v0, not diam/BallRun-v0"):
        check_data_file(str(tmp_path / "car.h5"), "diam/BallRun-v0", ("cost",))


def test_a_damaged_cache_is_skipped_with_one_warning_per_record(tmp_path, monkeypatch):
    """result.json files that are a JSON array, a string or not UTF-8, and sittings.jsonl lines
    that are not objects, have fields of the wrong type or bytes that are not UTF-8: --report-only
    and --dry-run skip each with one warning naming its file (each was a traceback); a new sitting
    keeps the damaged lines as they were."""
    from typer.testing import CliRunner

    from diam.bench.experiments import get_experiment
    from diam.bench.jobs import job_dir
    from diam.bench.runner import RunLog, make_plan, record_sitting
    from diam.cli.app import app

    monkeypatch.chdir(tmp_path)
    plan = make_plan(get_experiment("table2"), "small")
    summary = {"source": "collect", "n_trajectories": 10, "n_transitions": 2000, "safe_fraction": 0.5, "mean_cost_returns": [9.0] * 3}
    for kind, specs in zip(("collect", "dataset", "weigh", "train"), plan.stages):
        for spec in specs:
            if spec.params["task"] == "diam/BallCircle-MultiVel-v0":
                _store("cache", spec, 1.0, **(summary if kind == "dataset" else {}))
    trains = [s for s in plan.stages[3] if s.params["task"] == "diam/BallCircle-MultiVel-v0"]
    damaged = {trains[0]: b"[1, 2]", trains[1]: b'"text"', trains[2]: b'{"status": "ok", "seconds": 1\xff}',
               plan.stages[2][0]: b"[]"}
    for spec, blob in damaged.items():
        (job_dir("cache", spec) / "result.json").write_bytes(blob)
    record_sitting("cache", plan, RunLog(ran=1, ran_jobs=[trains[3].name], seconds=60.0), 2, "process", "m")
    good = (Path("cache") / "sittings.jsonl").read_bytes()
    line = json.loads(good)
    bad_lines = [b"123", b"[1]", b'"x"', json.dumps({**line, "wall_seconds": "x"}).encode(), json.dumps({**line, "ran": "3"}).encode(),
                 json.dumps({**line, "workers": [2]}).encode(), json.dumps({**line, "machine": ["m"]}).encode(),
                 json.dumps({**line, "ran_jobs": 5}).encode(), json.dumps({k: v for k, v in line.items() if k != "ended_utc"}).encode(),
                 b'{"experiment": "table2", "scale": "small", "machine": "\xff"}']
    (Path("cache") / "sittings.jsonl").write_bytes(good + b"\n".join(bad_lines) + b"\n")
    runner = CliRunner()
    for args in (["--report-only", "--out", "out"], ["--dry-run"]):
        res = runner.invoke(app, ["bench", "table2", "--cache", "cache", *args])
        assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
        assert res.exit_code == 0 and "Traceback" not in res.output, res.output
        warnings = [ln for ln in res.stderr.splitlines() if ln.startswith("warning:")]
        if "--report-only" in args:  # (each warning is given once a process: the dry run's were given here)
            for spec in damaged:
                assert sum(str(job_dir("cache", spec) / "result.json") in w for w in warnings) == 1, res.stderr
            assert sum("sittings.jsonl" in w for w in warnings) == len(bad_lines), res.stderr
            text = (Path("out") / "bench_table2.md").read_text()
            assert "over 1 sitting(s)" in text and "1 jobs ran" in text
    record_sitting("cache", plan, RunLog(ran=1, ran_jobs=[trains[4].name], seconds=5.0), 2, "process", "m")
    lines = (Path("cache") / "sittings.jsonl").read_bytes().splitlines()
    assert lines[: 1 + len(bad_lines)] == [good.rstrip(b"\n"), *bad_lines] and len(lines) == 2 + len(bad_lines)


def test_a_change_of_defaults_keeps_the_keys_of_the_settings_it_leaves_alone():
    """BCQ-Lag's revision 2 made the paper's flow its default and DIAM's support became "all",
    revision 3 its phi 0.02: the new defaults' jobs are the jobs that spelled those values out
    before (their results stay cached), a job spelling the old values keeps the old defaults'
    key, and each step runs what its key means."""
    from diam.algos.bc import BC
    from diam.algos.bcq_lag import BCQLag
    from diam.bench.experiments import _FULL_SUPPORT, _PAPER_FLOW, _REVISION_1, _REVISION_2, _SAFE_SUPPORT
    from diam.bench.keys import learner_key_params, learner_run_params, weigh_key_params, weigh_run_params

    assert BCQLag.defaults_before == (1, dict(_REVISION_1))
    now = {**dict(_PAPER_FLOW), "phi": 0.02}
    assert learner_key_params("bcq-lag", {}) == learner_key_params("bcq-lag", now) == (now, 1)
    assert learner_key_params("bcq-lag", dict(_REVISION_2)) == (dict(_PAPER_FLOW), 1)  # revision 2's jobs keep their keys
    assert learner_key_params("bcq-lag", dict(_REVISION_1)) == ({}, 1)
    asked = {"cost_estimate": "initial", "critic_data": "weighted", "n_action_samples": 7}
    key, _ = learner_key_params("bcq-lag", asked)
    assert key == {"cost_estimate": "initial", "target_action": "lagrangian", "limit_fraction": 0.75, "phi": 0.02, "n_action_samples": 7}
    settings = ("cost_estimate", "critic_data", "target_action", "limit_fraction", "phi", "n_action_samples")
    ran, meant = (BCQLag("MlpPolicy", _init_setup_model=False, **p) for p in (learner_run_params("bcq-lag", key), asked))
    assert all(getattr(ran, s) == getattr(meant, s) for s in settings)
    assert learner_key_params("bc", {"batch_size": 64}) == ({"batch_size": 64}, BC.defaults_revision)  # no earlier defaults
    # DIAM's weigh jobs: beta alone now means every trajectory, the old key means the safe support
    beta = {"beta": 0.4}
    assert weigh_key_params("diam", beta) == weigh_key_params("diam", dict(_FULL_SUPPORT)) == {**beta, "support": "all"}
    assert weigh_key_params("diam", dict(_SAFE_SUPPORT)) == beta and weigh_run_params("diam", beta) == {**beta, "support": "safe"}
    assert weigh_key_params("safe", {}) == {} == weigh_run_params("safe", {})


def test_an_interrupted_process_pool_stops_without_waiting_for_its_running_jobs():
    """`kill` or Ctrl-C on `diam bench`: the pool's workers are stopped, not waited for (a train job
    runs minutes; it reruns next time); a finished run still waits for its workers to exit."""
    import time

    from diam.bench.executors import ProcessExecutor

    ex = ProcessExecutor(1)
    busy = ex._get_pool().submit(time.sleep, 60)
    time.sleep(0.5)
    start = time.perf_counter()
    ex.close(interrupted=True)
    assert time.perf_counter() - start < 15 and busy.done()
    calm = ProcessExecutor(1)
    quick = calm._get_pool().submit(time.sleep, 0.5)
    calm.close()
    assert quick.result() is None
