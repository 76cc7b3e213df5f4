"""DIAM solver and baselines: agreement with cvxpy, brute force, limits of beta, edge cases."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from diam.datasets import Trajectories
from diam.errors import DiamError
from diam.weighting import solve_diam, weigh
from diam.weighting.solver import normalize_returns
from diam.weighting.stats import ratio_of, ratio_satisfied, safety_ratio
from tests.helpers import make_random_dataset


def _instance(n, k, seed, integer=True):
    """Returns correlated with costs, as in data from a PPO-Lagrangian run: rewarding means costly."""
    rng = np.random.default_rng(seed)
    z = rng.normal(size=n)
    r = z + 0.4 * rng.normal(size=n)
    c = np.stack([np.maximum(0.0, 20 + 8 * z + 6 * rng.normal(size=n)) for _ in range(k)], axis=1)
    return r, (np.round(c) if integer else c)


def _true_feasible(res, c, limits):
    """Recompute the ratios from scratch, with the module's own std-0 conventions written out."""
    w = res.weights
    mean = w @ c
    std = np.sqrt(np.maximum(w @ (c - mean) ** 2, 0))
    num = limits - mean
    out = []
    for i in range(c.shape[1]):
        on = w > 0
        if np.ptp(c[on, i]) == 0:
            out.append(num[i] > 0 or (num[i] == 0 and res.reference_ratios[i] <= 0))
        elif np.isposinf(res.reference_ratios[i]):
            out.append(False)
        else:
            out.append(num[i] / std[i] >= res.reference_ratios[i] - 1e-8)
    return all(out)


@pytest.mark.parametrize("n,k,seed,beta,support", [(40, 1, 0, 0.1, "all"), (50, 3, 2, 0.05, "safe")])
def test_fast_and_cvxpy_agree(n, k, seed, beta, support):
    # The same SCA loop from the same start; only the convex subproblem solver differs.
    r, c = _instance(n, k, seed, integer=False)
    fast = solve_diam(r, c, 20, beta, support=support, solver="fast", n_starts=0)
    cvx = solve_diam(r, c, 20, beta, support=support, solver="cvxpy", n_starts=0)
    assert fast.ok and cvx.ok
    assert abs(fast.objective - cvx.objective) <= 1e-6 * abs(cvx.objective)
    for res in (fast, cvx):
        assert _true_feasible(res, c, np.full(k, 20.0))
        assert ratio_satisfied(res.ratios, res.reference_ratios, 1e-8).all()


def _simplex_grid(n, m):
    rows = []
    for cut in itertools.combinations(range(m + n - 1), n - 1):
        rows.append(np.diff(np.concatenate(([-1], cut, [m + n - 1]))) - 1)
    return np.array(rows, dtype=np.float64) / m


def _brute_force(r, c, limits, beta, s, allowed):
    """Best objective over a simplex grid (step 1/30) plus Dirichlet draws, true ratio constraints."""
    n = r.size
    rng = np.random.default_rng(0)
    W = np.vstack([_simplex_grid(n, 30), rng.dirichlet(np.full(n, 0.5), 10000)])
    W = W[(W[:, ~allowed] == 0).all(axis=1)]
    mean = W @ c
    std = np.sqrt(np.maximum(W @ c**2 - mean**2, 0))
    std = np.where(std < 1e-7, 0.0, std)
    num = limits - mean
    ok = np.where(std > 0, num >= s * std - 1e-12, (num > 0) | ((num == 0) & (s <= 0))).all(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        H = -np.where(W > 0, W * np.log(np.where(W > 0, W, 1)), 0).sum(axis=1)
    F = W @ normalize_returns(r) + beta * H
    return F[ok].max()


@pytest.mark.parametrize("seed", [1, 3])
def test_no_worse_than_brute_force(seed):
    rng = np.random.default_rng(seed)
    r = rng.normal(size=5)
    c = np.round(rng.uniform(0, 30, size=(5, 2)))
    limits = np.array([20.0, 20.0])
    safe = (c <= limits).all(axis=1)
    # Fixed seeds: seed 1 draws 2 safe trajectories, seed 3 draws 3, so the reference always exists.
    assert safe.sum() >= 2
    for support, beta in (("safe", 0.05), ("all", 0.3)):
        res = solve_diam(r, c, limits, beta, support=support)
        best = _brute_force(r, c, limits, beta, res.reference_ratios, safe if support == "safe" else np.ones(5, bool))
        assert res.objective >= best - 1e-9, (support, beta, res.objective, best)


def test_beta_limits():
    r, c = _instance(300, 2, 5)
    limits = np.array([20.0, 20.0])
    safe = (c <= limits).all(axis=1)
    # beta -> inf: uniform over the support (the safe set, which is the reference itself).
    big = solve_diam(r, c, limits, 1e4, support="safe")
    np.testing.assert_allclose(big.weights, safe / safe.sum(), atol=1e-6)
    # beta -> 0: the weight concentrates on the best feasible trajectories.
    small = solve_diam(r, c, limits, 1e-4, support="safe")
    strictly = (c < limits).all(axis=1)
    best = np.flatnonzero(strictly)[np.argmax(r[strictly])]
    assert small.weights[best] > 0.99
    assert small.ess < 1.1
    # In between the return grows as beta shrinks.
    rets = [solve_diam(r, c, limits, b, support="safe").mean_normalized_return for b in (1.0, 0.3, 0.1, 0.03)]
    assert all(a <= b + 1e-12 for a, b in zip(rets, rets[1:]))


def test_every_result_is_truly_feasible_on_random_instances():
    for seed in range(8):
        rng = np.random.default_rng(100 + seed)
        k = int(rng.integers(1, 4))
        r, c = _instance(int(rng.integers(20, 400)), k, seed, integer=bool(seed % 2))
        limits = rng.uniform(10, 30, size=k)
        for support in ("safe", "all"):
            res = solve_diam(r, c, limits, float(rng.choice([0.01, 0.1, 0.5])), support=support)
            if not res.ok:
                assert not (c <= limits).all(axis=1).any()
                continue
            assert _true_feasible(res, c, limits), (seed, support)
            assert res.weights.min() >= 0 and abs(res.weights.sum() - 1) < 1e-12
            if support == "safe":
                assert res.weights[~(c <= limits).all(axis=1)].sum() == 0


def test_no_safe_trajectory_is_infeasible_with_a_reason():
    r, c = _instance(50, 2, 0)
    res = solve_diam(r, c + 100, 20, 0.1)
    assert not res.ok and res.status == "infeasible" and "no trajectory is under every cost limit" in res.message
    traj = Trajectories.from_dataset(make_random_dataset(n_episodes=10))
    with pytest.raises(DiamError, match="no feasible weights"):
        weigh(traj, "diam", 0.01, beta=0.1)


def test_reference_std_zero_searches_cost_levels():
    # Every safe trajectory has cost 0 on constraint 0: its reference ratio is +inf, which only
    # weightings whose carried trajectories share one value of that cost (below the limit) meet.
    r = np.array([0.0, 1.0, 2.0, 5.0, 9.0])
    c = np.array([[0.0, 2.0], [0.0, 4.0], [0.0, 6.0], [3.0, 25.0], [30.0, 0.0]])
    res = solve_diam(r, c, 20, 0.1, support="all")
    assert np.isposinf(res.reference_ratios[0]) and np.isfinite(res.reference_ratios[1])
    assert np.isposinf(res.ratios[0]) and res.ratios[1] >= res.reference_ratios[1] - 1e-8
    # Level 3 alone cannot meet constraint 1, so the weight stays on level 0, tilted to higher returns.
    assert res.weights[:3].sum() == pytest.approx(1.0) and res.weights[3:].sum() == 0
    assert res.weights[2] > res.weights[1] > res.weights[0]
    # The reference exactly at the limit with std 0: ratio 0/0 read as 0, i.e. E_w[C] <= limit.
    c1 = np.array([[20.0], [20.0], [20.0], [25.0], [30.0]])
    at = solve_diam(r, c1, 20, 0.1, support="all")
    assert at.ok and at.reference_ratios[0] == 0 and at.ratios[0] >= -1e-8 and at.weights[:3].sum() > 1 - 1e-6


def test_infeasible_support_mask():
    r, c = _instance(40, 1, 2)
    res = solve_diam(r, c, 20, 0.1, support=(c[:, 0] > 25))
    assert res.status == "infeasible" and "no feasible starting weighting" in res.message


def test_bad_beta_nan_and_negative_reference_are_refused():
    r, c = _instance(30, 1, 0)
    for beta in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(DiamError, match="beta must be a finite number > 0"):
            solve_diam(r, c, 20, beta)
    bad = c.copy()
    bad[7, 0] = np.nan
    with pytest.raises(DiamError, match="cost return of trajectory 7 is NaN"):
        solve_diam(r, bad, 20, 0.1)
    r2 = r.copy()
    r2[3] = np.inf
    with pytest.raises(DiamError, match="return of trajectory 3"):
        solve_diam(r2, c, 20, 0.1)
    with pytest.raises(DiamError, match="reference must be at or under every limit"):
        solve_diam(r, c, 20, 0.1, reference_weights=np.ones(30))


def test_single_trajectory():
    res = solve_diam(np.array([3.0]), np.array([[5.0, 1.0]]), [20, 20], 0.4)
    assert res.ok and res.weights.tolist() == [1.0] and res.ess == 1.0
    assert not solve_diam(np.array([3.0]), np.array([[25.0]]), 20, 0.4).ok


def test_stats_conventions():
    assert safety_ratio(np.array([5.0]), np.array([0.0]), np.array([20.0]))[0] == np.inf
    assert safety_ratio(np.array([20.0]), np.array([0.0]), np.array([20.0]))[0] == 0
    assert safety_ratio(np.array([25.0]), np.array([0.0]), np.array([20.0]))[0] == -np.inf
    # Equal costs on the carried trajectories give exactly std 0, not rounding noise.
    assert ratio_of(np.array([1 / 3, 1 / 3, 1 / 3, 0]), np.array([[0.1], [0.1], [0.1], [9]]), np.array([1.0]))[0] == np.inf


def test_baselines():
    ds = make_random_dataset(n_episodes=60, n_costs=2, seed=3)
    traj = Trajectories.from_dataset(ds)
    limits = np.array([6.0, 6.0])
    safe = (traj.cost_returns <= limits).all(axis=1)
    v = weigh(traj, "vanilla")
    np.testing.assert_allclose(v.weights, 1 / 60)
    s = weigh(traj, "safe", limits)
    assert (s.weights[~safe] == 0).all() and np.allclose(s.weights[safe], 1 / safe.sum())
    t = weigh(traj, "top10")
    assert (t.weights > 0).sum() == 6 and t.weights[np.argmax(traj.returns)] > 0
    st = weigh(traj, "safe-top10", limits)
    assert (st.weights[~safe] == 0).all() and (st.weights > 0).sum() == int(np.ceil(0.1 * safe.sum()))
    sm = weigh(traj, "softmax", temperature=0.1)
    order = np.argsort(traj.returns)
    assert (np.diff(sm.weights[order]) >= 0).all()
    np.testing.assert_allclose(weigh(traj, "softmax", temperature=1e6).weights, 1 / 60, rtol=1e-5)
    d = weigh(traj, "diam", limits, beta=0.2)
    assert ratio_satisfied(d.ratios, d.reference_ratios).all()
    # DIAM is as safe as the safe set and at least as rewarding as uniform Safe.
    assert d.mean_normalized_return >= s.mean_normalized_return - 1e-12
    with pytest.raises(DiamError, match="needs --cost-limit"):
        weigh(traj, "safe")
    with pytest.raises(DiamError, match="temperature"):
        weigh(traj, "softmax", temperature=0)
    meta = d.meta()
    assert meta["method"] == "diam" and meta["params"]["beta"] == 0.2 and len(meta["report"]["ratios"]) == 2


def test_diverged_subproblem_is_never_taken_for_the_optimum():
    """An SCA extrapolation whose tangent constraint no trajectory meets made the Gibbs dual run
    off to infinity; the overflowed point (objective ~1e284, std 0) was kept as the best iterate on
    this instance. Now such a subproblem is refused at once and the optimum is a real one."""
    rng = np.random.default_rng(2)
    n = 1000
    skill = rng.uniform(size=n)
    traj = Trajectories(starts=np.arange(n) * 2, lengths=np.full(n, 2),
                        returns=2 * skill + 0.1 * rng.normal(size=n) * np.sqrt(2),
                        cost_returns=rng.poisson(40 * skill).astype(float)[:, None], cost_names=("cost",))
    beta = 0.4
    result = weigh(traj, "diam", [10.0], beta=beta)
    # r is normalized to [0, 1], so r.w + beta H(w) <= 1 + beta log n.
    assert np.isfinite(result.objective) and result.objective <= 1 + beta * np.log(n)
    w = result.weights
    mean = w @ traj.cost_returns[:, 0]
    std = np.sqrt(w @ (traj.cost_returns[:, 0] - mean) ** 2)
    assert std > 0 and mean < 10.0
    assert (10.0 - mean) / std >= result.reference_ratios[0] - 1e-6


def test_gibbs_dual_converges_from_next_to_its_optimum():
    """A warm start a hair from the optimum (as the SCA loop gives) puts Newton's predicted
    decrease below what float64 resolves in the dual value: the line search must not then
    backtrack on rounding (before the fix: 27 iterations from mu* + 3e-10, here at most 3)."""
    from diam.weighting.gibbs import solve_gibbs_dual

    for seed in (0, 1):
        rng = np.random.default_rng(seed)
        skill = rng.uniform(size=20_000)
        r = 2 * skill + 0.1 * rng.normal(size=skill.size)
        G = (rng.poisson(40 * skill) - 20.0)[None, :]
        best = solve_gibbs_dual(r, G, 0.4, tol=1e-12)
        assert best.converged and best.mu[0] > 0
        for offset in (-1e-9, -5e-10, -1e-10, 1e-10, 3e-10, 1e-9, 3e-9):
            warm = solve_gibbs_dual(r, G, 0.4, mu0=best.mu + offset, tol=1e-12)
            assert warm.converged and warm.iterations <= 3, (seed, offset, warm.iterations)
            assert abs(G @ warm.w)[0] <= 1e-12
            np.testing.assert_allclose(warm.mu, best.mu, rtol=1e-8)
        # A tolerance float64 cannot meet ends the loop at the optimum, not at max_iter.
        unattainable = solve_gibbs_dual(r, G, 0.4, tol=1e-300)
        assert not unattainable.converged and unattainable.iterations <= 10
        np.testing.assert_allclose(unattainable.mu, best.mu, rtol=1e-8)


def test_anderson_restart_takes_fewer_iterations_to_the_same_optimum(monkeypatch):
    """Restarting the SCA loop's Anderson mixing where a step grew the residual (its history had
    extrapolated backwards) reaches the same weights in fewer iterations, on seeded instances."""
    from diam.weighting.solver import _AndersonMixing

    instances = []
    for seed in range(3):
        rng = np.random.default_rng(seed)
        skill = rng.uniform(size=20_000)
        rew = 2 * skill + 0.1 * rng.normal(size=skill.size)
        costs = np.stack([rng.poisson(20 * skill) + rng.poisson(20 * skill) for _ in range(1 + seed)], 1).astype(float)
        instances += [(rew, costs, limit, beta) for limit in (10.0, 20.0) for beta in (0.1, 0.4)]

    def solve_all():
        return [solve_diam(*inst) for inst in instances]

    restarted = solve_all()
    monkeypatch.setattr(_AndersonMixing, "restart_on_growth", False)
    plain = solve_all()
    assert all(a.status == b.status == "converged" for a, b in zip(restarted, plain))
    for a, b in zip(restarted, plain):
        np.testing.assert_allclose(a.weights, b.weights, rtol=1e-6, atol=1e-12)
        assert a.objective == pytest.approx(b.objective, rel=1e-9)
    fewer = sum(b.iterations for b in plain) - sum(a.iterations for a in restarted)
    assert fewer >= 0.1 * sum(b.iterations for b in plain), ([a.iterations for a in restarted], [b.iterations for b in plain])
