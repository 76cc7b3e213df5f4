"""`diam plot`: training curves from a real training log (multiplier, estimate, measured cost)."""

import numpy as np
from stable_baselines3.common.logger import configure
from typer.testing import CliRunner

from diam.algos import BCQLag
from diam.cli.app import app
from diam.evaluation import CostEvalCallback, make_eval_env
from diam.evaluation.curves import read_progress
from tests.helpers import make_ball_dataset

SMALL = {"net_arch": (32, 32), "critic_arch": (32, 32), "vae_arch": (32, 32)}


def test_plot_draws_a_real_training_log(tmp_path):
    model = BCQLag("MlpPolicy", dataset=make_ball_dataset(n_episodes=12), cost_limit=20, seed=0, batch_size=32,
                   policy_kwargs=SMALL)
    logs = tmp_path / "m_logs"
    model.set_logger(configure(str(logs), ["csv"]))
    model.learn(6, log_interval=2, callback=CostEvalCallback(make_eval_env("diam/BallCircle-v0"), eval_freq=3,
                                                              n_eval_episodes=1, seed=0))
    columns = read_progress(logs)
    # Evaluations and training rows line up on the gradient-step axis.
    assert [s for s, _ in columns["eval/cost/cost"]] == [3, 6]
    assert [s for s, _ in columns["lagrangian/multiplier/cost"]] == [2, 4, 6]
    assert all(np.isfinite(v) and v >= 0 for _, v in columns["lagrangian/cost_estimate/cost"])
    model.save(tmp_path / "m.zip")
    out = tmp_path / "curves.png"
    res = CliRunner().invoke(app, ["plot", str(tmp_path / "m.zip"), "--cost-limit", "20", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    again = CliRunner().invoke(app, ["plot", str(tmp_path / "m.zip"), "--out", str(out)])
    assert again.exit_code == 1 and "already exists" in again.stderr
    missing = CliRunner().invoke(app, ["plot", str(tmp_path / "nothing.zip"), "--out", str(tmp_path / "x.png")])
    assert missing.exit_code == 1 and missing.stderr.count("error:") == 1


def test_train_and_collect_logs_get_their_own_axes(tmp_path):
    """Gradient steps and env steps, normalized and raw reward, never share an axis: one column
    of labelled panels per kind of log (the PNG is twice as wide with both)."""
    import struct

    from diam.evaluation.curves import plot_training_curves

    train, collect = tmp_path / "train_logs", tmp_path / "collect_logs"
    train.mkdir()
    collect.mkdir()
    (train / "progress.csv").write_text("time/gradient_steps,eval/normalized_reward,eval/cost/cost,lagrangian/multiplier/cost\n"
                                        "100,0.2,30,0.5\n200,0.4,18,1.0\n")
    (collect / "progress.csv").write_text("time/total_timesteps,rollout/ep_rew_mean,rollout/ep_cost_mean_cost,lagrangian/multiplier/cost\n"
                                          "2048,12.0,40,0.1\n4096,300.0,22,0.6\n")

    def width(path):
        return struct.unpack(">I", path.read_bytes()[16:20])[0]

    one = plot_training_curves({"t": train}, tmp_path / "one.png", cost_limits={"cost": 20.0})
    both = plot_training_curves({"t": train, "c": collect}, tmp_path / "both.png", cost_limits={"cost": 20.0})
    assert width(both) == 2 * width(one)


def test_text_from_files_is_drawn_as_written_not_as_mathtext(tmp_path):
    """A cost name, env id or label with '$' in it ('$\\frac$' broke matplotlib's mathtext parser
    with a traceback) is drawn as plain text by data plot, weigh --plot and plot."""
    from diam.datasets import save_dataset

    ds = make_ball_dataset(n_episodes=6)
    ds.cost_names = ["$\\frac$"]
    ds.attrs["env_id"] = "a $x^$ b"
    save_dataset(tmp_path / "d.h5", ds)
    cases = [["data", "plot", str(tmp_path / "d.h5"), "--out", str(tmp_path / "p.png")],
             ["weigh", str(tmp_path / "d.h5"), "-c", "20", "--out", str(tmp_path / "w.h5"), "--plot", str(tmp_path / "w.png")]]
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "progress.csv").write_text("time/total_timesteps,rollout/ep_rew_mean\n1,0.5\n2,0.7\n")
    cases.append(["plot", str(logs), "--label", "$\\frac$", "--title", "$x^$", "--out", str(tmp_path / "c.png")])
    for args in cases:
        res = CliRunner().invoke(app, args)
        assert res.exit_code == 0 and res.exception is None, f"{args[0]}: {res.output}{res.exception!r}"
    assert all((tmp_path / name).stat().st_size > 0 for name in ("p.png", "w.png", "c.png"))
