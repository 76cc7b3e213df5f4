"""`diam train --config`: rl-zoo3-style hyperparameter files, their precedence and checks, and the
config.yaml every run writes (read back, it repeats the run's hyperparameters)."""

from __future__ import annotations

import pytest
import yaml
from typer.testing import CliRunner

from diam.cli.app import app
from diam.datasets import save_dataset
from diam.errors import DiamError
from diam.pipeline import TrainSettings
from tests.helpers import make_random_dataset

runner = CliRunner()
QUIET = ["--eval-freq", "-1", "--checkpoint-freq", "-1", "--no-progress", "--steps", "2"]


@pytest.fixture
def data(tmp_path):
    ds = make_random_dataset(n_episodes=12, obs_dim=8, act_dim=2)
    ds.attrs["env_id"] = "diam/BallCircle-v0"
    return save_dataset(tmp_path / "ball.h5", ds)


def _config(tmp_path, doc, name="hp.yml"):
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc))
    return path


def test_default_then_task_then_param(tmp_path, data):
    hp = _config(tmp_path, {"default": {"bcq-lag": {"batch_size": 64, "n_action_samples": 5}},
                            "BallCircle": {"bcq-lag": {"n_action_samples": 7, "policy_kwargs": {"net_arch": [32, 32]}}},
                            "CarRun": {"bcq-lag": {"batch_size": 999}}})
    s = TrainSettings("bcq-lag", data, config=hp, params={"batch_size": 16})
    assert s.params == {"batch_size": 16, "n_action_samples": 7, "policy_kwargs": {"net_arch": [32, 32]}}
    # The task comes from the file's env_id, or --task for a file that names none.
    s = TrainSettings("bcq-lag", data, config=hp)
    assert s.params["batch_size"] == 64 and s.params["n_action_samples"] == 7
    # bc-safe takes bc's block.
    hp2 = _config(tmp_path, {"diam/BallCircle-v0": {"bc": {"batch_size": 48}}}, "bc.yml")
    assert TrainSettings("bc-safe", data, config=hp2).params == {"batch_size": 48}


def test_every_run_writes_a_config_that_repeats_it(tmp_path, data):
    out = tmp_path / "m.zip"
    res = runner.invoke(app, ["train", str(data), "--algo", "bcq-lag", "--out", str(out), *QUIET,
                              "--param", "batch_size=16", "--param", "policy_kwargs.net_arch=[16,16]"])
    assert res.exit_code == 0, res.output
    written = tmp_path / "m_logs" / "config.yaml"
    doc = yaml.safe_load(written.read_text())
    block = doc["diam/BallCircle-v0"]["bcq-lag"]
    assert block["batch_size"] == 16 and block["policy_kwargs"] == {"net_arch": [16, 16]}
    assert "n_action_samples" in block and "gamma" in block  # the defaults too: the whole configuration
    assert "# steps: 2" in written.read_text()
    res = runner.invoke(app, ["train", str(data), "--algo", "bcq-lag", "--out", str(tmp_path / "again.zip"), *QUIET,
                              "--config", str(written)])
    assert res.exit_code == 0, res.output
    assert yaml.safe_load((tmp_path / "again_logs" / "config.yaml").read_text()) == doc


@pytest.mark.parametrize("doc, word", [
    ("a: [unclosed", "not valid YAML"),
    ("- just\n- a list\n", "must be a mapping"),
    ({"NoSuchTask": {"bc": {"batch_size": 4}}}, "unknown task"),
    ({"default": {"no-such-learner": {}}}, "unknown learner"),
    ({"default": {"bc": {"no_such_knob": 1}}}, "unknown parameter"),
    ({"default": {"bc": {"batch_size": "many"}}}, "must be a number"),
    ({"default": {"bc": {"learning_rate": -1}}}, "learning_rate must be"),
    ("default: !!python/object/apply:os.system ['true']\n", "not valid YAML"),  # data only: no code runs
])
def test_bad_configs_are_one_line_before_any_work(tmp_path, data, doc, word):
    hp = _config(tmp_path, doc)
    with pytest.raises(DiamError, match=word):
        TrainSettings("bc", data, config=hp)
    res = runner.invoke(app, ["train", str(data), "--algo", "bc", "--config", str(hp), "--out", str(tmp_path / "m.zip"), *QUIET])
    assert res.exit_code == 1 and res.stderr.startswith("error: ") and len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "m.zip").exists() and not (tmp_path / "m_logs").exists()


def test_missing_config_file(tmp_path, data):
    with pytest.raises(DiamError, match="does not exist"):
        TrainSettings("bc", data, config=tmp_path / "nope.yml")


def test_each_learner_declares_its_rules_for_its_own_arguments_and_both_paths_apply_them():
    """One validator: a learner's declared rules (``param_rules``) name only its constructor's
    arguments, and `--param` (learner_params) and a Python call refuse the same value alike."""
    import inspect

    from diam.algos.common.params import RESERVED_PARAMS, check_params
    from diam.algos.registry import ALGORITHMS, algorithm_class
    from diam.errors import DiamError
    from diam.pipeline.settings import learner_params
    from tests.helpers import make_ball_dataset

    from diam.algos.common.offline import OfflineAlgorithm

    def args(cls):
        return set(inspect.signature(cls.__init__).parameters) - RESERVED_PARAMS

    base = {**OfflineAlgorithm.param_rules, **OfflineAlgorithm.warmup_rule}
    assert set(OfflineAlgorithm.param_rules) <= args(OfflineAlgorithm)
    for algo in ALGORITHMS:
        cls = algorithm_class(algo)
        own = set(cls.param_rules) - set(base)  # a misspelt name would be a rule that never applies
        assert own <= args(cls), (algo, own - args(cls))
        defaults = {k: p.default for k, p in inspect.signature(cls.__init__).parameters.items() if k in cls.param_rules}
        check_params(cls, defaults)  # every default passes its own rule
    ds = make_ball_dataset(n_episodes=3)
    for algo, key, bad, msg in [("bcq-lag", "tau", 1.5, r"must be a finite number in \[0, 1\]"),
                                ("bcq-lag", "cost_estimate", "guess", "must be one of"),
                                ("bear-lag", "n_mmd_samples", 1, "must be >= 2"),
                                ("cpq", "ood_fraction", 0.0, r"must be a finite number in \(0, 1\]"),
                                ("cdt", "relabel_fraction", 1.0, r"must be a finite number in \[0, 1\)"),
                                ("coptidice", "reward_scale", "big", "must be a number or 'auto'")]:
        with pytest.raises(DiamError, match=f"{key} {msg}"):
            learner_params(algo, {key: bad})
        with pytest.raises(DiamError, match=f"{key} {msg}"):
            algorithm_class(algo)("MlpPolicy", dataset=ds, **{key: bad})
