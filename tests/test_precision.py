"""precision="bf16": the gradient steps' matmuls in bfloat16, everything a user sees in float32."""

import numpy as np
import pytest
import torch as th

from diam.algos.bc import BC
from diam.algos.bcq_lag import BCQLag
from diam.algos.common.precision import bf16_supported, check_precision
from diam.errors import DiamError
from tests.helpers import make_bandit_dataset

SMALL = {"net_arch": (32, 32), "critic_arch": (32, 32), "vae_arch": (32, 32)}
needs_bf16 = pytest.mark.skipif(not bf16_supported(th.device("cpu")), reason="this CPU has no native bfloat16 matmul")


def _bandit():
    """Random actions; reward = a1, cost = 1 when a1 > 0."""
    return make_bandit_dataset(n=40, obs_dim=4, reward_dim=1, cost_above=0.0, n_costs=1, seed=0)


def _bcq(ds, precision, **kw):
    return BCQLag("MlpPolicy", dataset=ds, cost_limit=1e6, seed=0, batch_size=128, gamma=0.9, phi=0.3,
                  critic_warmup_steps=0, policy_kwargs=SMALL, precision=precision, **kw)


def test_unknown_precision_is_one_clear_error():
    with pytest.raises(DiamError, match="unknown precision 'fp16'; choose one of: fp32, bf16"):
        _bcq(_bandit(), "fp16")


def test_bf16_refused_where_it_is_not_native(monkeypatch):
    import diam.algos.common.precision as precision

    monkeypatch.setattr(th.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False)
    assert not precision.bf16_supported(th.device("cpu"))
    with pytest.raises(DiamError, match="precision bf16 needs native bfloat16"):
        check_precision("bf16", "cpu")
    assert check_precision("fp32", "cpu") == "fp32"


@needs_bf16
def test_bf16_networks_give_float32_outputs_and_keep_float32_weights():
    model = _bcq(_bandit(), "bf16")
    pol = model.policy
    obs = th.zeros(7, 4)
    with th.autocast("cpu", dtype=th.bfloat16):
        assert pol.critic(obs, th.zeros(7, 2)).dtype == th.float32
        assert pol.vae.decode(obs).dtype == th.float32
        raw = pol.critic.hidden[0](th.zeros(pol.critic.n, 7, 6))  # inside a network: bfloat16
        assert raw.dtype == th.bfloat16
    model.learn(30)
    assert all(p.dtype == th.float32 for p in pol.parameters())
    assert all(np.isfinite(v) for v in model._last_logs.values())
    assert model.predict(np.zeros((3, 4), dtype=np.float32))[0].dtype == np.float32


@needs_bf16
def test_bf16_learns_what_fp32_learns():
    """Same seed and data: the bandit's reward action a1 rises as much under bf16 as under fp32."""
    ds = _bandit()
    obs = ds.observations[:200]
    a1 = {}
    for precision in ("fp32", "bf16"):
        model = _bcq(ds, precision)
        before = model.predict(obs)[0][:, 1].mean()
        model.learn(250)
        a1[precision] = model.predict(obs)[0][:, 1].mean()
        assert a1[precision] > before + 0.2
    assert abs(a1["bf16"] - a1["fp32"]) < 0.1


@needs_bf16
def test_bf16_bc_fits_as_fp32_does_and_the_setting_survives_save_load(tmp_path):
    ds = _bandit()
    ds.actions = np.tanh(ds.observations[:, :2]).astype(np.float32)  # a function BC can fit
    losses = {}
    for precision in ("fp32", "bf16"):
        model = BC("MlpPolicy", dataset=ds, seed=0, batch_size=128, precision=precision)
        model.learn(10)
        first = model._last_logs["loss"]
        model.learn(300)
        losses[precision] = model._last_logs["loss"]
        assert losses[precision] < 0.2 * first
    assert losses["bf16"] < 2 * losses["fp32"] + 1e-3
    model.save(tmp_path / "bc.zip")
    loaded = BC.load(tmp_path / "bc.zip")
    assert loaded.precision == "bf16"
    np.testing.assert_array_equal(loaded.predict(ds.observations[:5])[0], model.predict(ds.observations[:5])[0])
    loaded.set_dataset(ds)
    loaded.learn(5)  # hooks rebuilt on load: still trains
