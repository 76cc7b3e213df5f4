"""DIAM trajectory weights (paper section 4.3) by sequential convex approximation.

Problem, over trajectories k = 1..N with normalized return R_k in [0, 1] and cost returns C_ik::

    maximize_w   sum_k w_k R_k + beta * H(w)
    subject to   w on the simplex, w_k = 0 outside the support,
                 (kappa_i - E_w[C_i]) / std_w[C_i] >= s_i          for every constraint i,

where s_i is the same ratio of the conservative reference (the trajectories under every limit,
uniformly weighted). Var_w is concave in w, so the feasible set is not convex. Written as
kappa_i - E_w[C_i] - s_i std_w[C_i] >= 0 with s_i >= 0, any *upper* bound on std_w that is exact
at the current iterate w0 gives an inner approximation. We use

    std_w <= sqrt(sum_k w_k (C_ik - m0)^2) <= (sum_k w_k (C_ik - m0)^2 + t^2) / (2 t),

(m0 = E_w0[C_i]; the first step is Var_w = E_w[(C - m0)^2] - (m - m0)^2, the second is AM-GM,
exact at t = std_w0, i.e. the tangent of std at w0). That makes each subproblem an entropy LP
with K linear constraints, solved exactly through its Gibbs dual (``gibbs.py``) or by cvxpy
(``solver="cvxpy"``, the cross-check). Every iterate is feasible for the true ratio constraints,
the objective never decreases, and the loop stops when w stops moving (a KKT point of the
nonconvex problem; a convex-concave procedure in the sense of Yuille & Rangarajan 2003).

Edge cases (documented in docs/WEIGHTING.md, tested in tests/test_weighting.py):

* no trajectory under every limit: the reference is empty -> status "infeasible", no weights;
* reference std 0 with its mean below the limit: s_i = +inf, which only weightings whose carried
  trajectories all share one cost value below the limit meet; we solve on each such cost level
  (at most ``max_levels``, the reference's level first) and keep the best;
* reference std 0 with mean exactly at the limit: s_i = 0 (0/0 read as "no margin"), the
  constraint is then E_w[C_i] <= kappa_i;
* a reference above a limit (s_i < 0, only possible for a user-given reference): the tangent
  trick would need a lower bound on std, so it is refused with a DiamError;
* beta <= 0 or not finite, NaN/inf in returns or costs, wrong shapes: DiamError;
* a single trajectory: weight 1 when it is safe, else infeasible.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from diam.datasets.filters import check_cost_limits
from diam.errors import DiamError
from diam.weighting.gibbs import DualSolution, solve_gibbs_dual
from diam.weighting.stats import (
    effective_sample_size,
    entropy,
    ratio_of,
    ratio_satisfied,
    safety_ratio,
    weighted_moments,
    weighted_moments_t,
)

RATIO_TOL = 1e-8  # the promise: every returned w meets ratio_i >= s_i - RATIO_TOL
SUPPORTS = ("safe", "all")
SOLVERS = ("fast", "cvxpy")


@dataclass
class DiamResult:
    """What the solver returns; ``weights`` is None when no feasible weighting exists."""

    weights: np.ndarray | None
    status: str  # "converged", "max_iter", "stalled" (both feasible) or "infeasible" (no weights)
    message: str
    objective: float = float("nan")
    ratios: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reference_ratios: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mean_costs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    std_costs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reference_mean_costs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mean_normalized_return: float = float("nan")
    ess: float = float("nan")
    iterations: int = 0
    solve_time: float = 0.0
    support_size: int = 0
    solver: str = "fast"

    @property
    def ok(self) -> bool:
        return self.weights is not None


def normalize_returns(returns: np.ndarray) -> np.ndarray:
    """Rescale to [0, 1] (all zeros when every return is equal), as Trajectories.normalized_returns."""
    lo, hi = returns.min(), returns.max()
    if hi - lo <= 0:
        return np.zeros_like(returns)
    return (returns - lo) / (hi - lo)


def _check_inputs(returns, cost_returns, beta) -> tuple[np.ndarray, np.ndarray]:
    r = np.asarray(returns, dtype=np.float64)
    c = np.asarray(cost_returns, dtype=np.float64)
    if c.ndim == 1:
        c = c[:, None]
    if r.ndim != 1 or r.size == 0:
        raise DiamError(f"returns must be a non-empty 1-D array, got shape {r.shape}")
    if c.ndim != 2 or c.shape[0] != r.size:
        raise DiamError(f"cost returns must have shape ({r.size}, K), got {c.shape}")
    for name, arr in (("return", r), ("cost return", c)):
        bad = ~np.isfinite(arr.reshape(r.size, -1)).all(axis=1)
        if bad.any():
            raise DiamError(f"{name} of trajectory {int(np.flatnonzero(bad)[0])} is NaN or inf ({int(bad.sum())} bad)")
    if not isinstance(beta, (int, float, np.floating, np.integer)) or not np.isfinite(beta) or beta <= 0:
        raise DiamError(
            f"beta must be a finite number > 0, got {beta} (small beta concentrates on the best feasible "
            "trajectories, large beta spreads weight evenly; try 0.01 to 1)"
        )
    return r, c


def _objective(w: np.ndarray, r: np.ndarray, beta: float) -> float:
    return float(w @ r) + beta * entropy(w)


def _cvxpy_subproblem(r: np.ndarray, G: np.ndarray, beta: float, mu0: np.ndarray) -> DualSolution:
    """The same entropy LP, handed to cvxpy's exponential cone with Clarabel."""
    import cvxpy as cp

    n = r.size
    w = cp.Variable(n, nonneg=True)
    cons = [cp.sum(w) == 1]
    if G.shape[0]:
        cons.append(G @ w <= 0)
    prob = cp.Problem(cp.Maximize(r @ w + beta * cp.sum(cp.entr(w))), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.SolverError as exc:
        return DualSolution(w=np.full(n, np.nan), mu=mu0, converged=False, iterations=0, max_violation=np.inf)
    if w.value is None:
        return DualSolution(w=np.full(n, np.nan), mu=mu0, converged=False, iterations=0, max_violation=np.inf)
    wv = np.clip(np.asarray(w.value, dtype=np.float64), 0.0, None)
    wv /= wv.sum()
    mu = np.asarray(cons[1].dual_value, dtype=np.float64).reshape(-1) / beta if G.shape[0] else mu0
    viol = float((G @ wv).max()) if G.shape[0] else 0.0
    return DualSolution(w=wv, mu=mu, converged=prob.status == cp.OPTIMAL, iterations=1, max_violation=viol)


@dataclass
class _Core:
    w: np.ndarray
    objective: float
    iterations: int
    converged: bool
    note: str


def _build_tangent(G, ct, kappa, s, m, t, margin) -> None:
    """Row i of G: the linearized constraint sum_k w_k G_ik <= 0 at mean m_i and tangent point t_i > 0."""
    for i in range(G.shape[0]):
        if s[i] == 0:
            # Linear and exact: no margin, so a reference sitting on the limit keeps a feasible subproblem.
            np.subtract(ct[i], kappa[i], out=G[i])
            continue
        else:
            np.subtract(ct[i], m[i], out=G[i])
            np.square(G[i], out=G[i])
            G[i] *= s[i] / (2.0 * t[i])
            G[i] += ct[i]
            G[i] -= kappa[i] - s[i] * t[i] / 2.0
        G[i] += margin[i]


def _sca(
    r: np.ndarray,
    ct: np.ndarray,
    kappa: np.ndarray,
    s: np.ndarray,
    w0: np.ndarray,
    beta: float,
    sub: Callable[..., DualSolution],
    margin_rel: float,
    max_iter: int,
    tol: float,
    anderson: int = 4,
) -> _Core:
    """Sequential convex approximation from the feasible start ``w0`` on a fixed index set.

    The linearization point x = (m, t) (mean and tangent std per constraint) follows the
    fixed-point map x -> moments of the subproblem's solution. The bound behind each subproblem
    holds for *any* m and t > 0, so every subproblem solution is feasible for the true ratio
    constraints whatever x is; that frees us to accelerate the 2K-dimensional map with Anderson
    mixing (Walker & Ni 2011), which cuts the iterations several-fold where plain SCA crawls
    (small beta). Each solution is still checked against the true ratios, and the best
    verified iterate is returned.

    ``ct`` (K, n) holds only constraints whose cost is not constant on the index set, so every
    Gibbs iterate (full support) has std > 0 there; only ``w0`` may have std 0.
    """
    K, n = ct.shape
    if K == 0:
        # No ratio constraint left: the entropy LP is a plain softmax.
        z = r / beta
        w = np.exp(z - z.max())
        w /= w.sum()
        return _Core(w, _objective(w, r, beta), 1, True, "")
    scale = np.maximum(np.maximum(np.abs(kappa), np.abs(ct).max(axis=1)), 1.0)
    margin = margin_rel * scale
    dual_tol = 1e-3 * margin
    best_w, best_f = w0, _objective(w0, r, beta)
    w_prev = w0
    m, sd = weighted_moments_t(w0, ct)
    # Squares about a fixed centre: Var_w = E_w[(C - c0)^2] - (m - c0)^2 in two dot products.
    c0 = m.copy()
    sq = ct - c0[:, None]
    np.square(sq, out=sq)
    # At std 0 any t > 0 bounds std; t = (kappa - m) / s keeps w0 strictly inside.
    t = np.where(sd > 0, sd, np.where(s > 0, (kappa - m) / np.where(s > 0, s, 1.0), 1.0))
    plain = np.concatenate((m, t))
    x = plain.copy()
    sc = np.concatenate((scale, scale))
    xs: list[np.ndarray] = []
    fs: list[np.ndarray] = []
    mu = np.zeros(K)
    G = np.empty((K, n))
    note = ""
    it = 0
    converged = False
    # cvxpy's interior point stops near 1e-8: asking w to settle below that would never end.
    w_tol = tol if sub is solve_gibbs_dual else max(tol, 1e-6)
    for it in range(1, max_iter + 1):
        _build_tangent(G, ct, kappa, s, x[:K], x[K:], margin)
        if sub is solve_gibbs_dual:
            sol = sub(r, G, beta, mu, tol=dual_tol)
        else:
            sol = sub(r, G, beta, mu)
        w = sol.w
        ok = bool(np.isfinite(w).all())
        if ok:
            # Moments of the new iterate: the feasibility check now, the linearization point next.
            m_new = ct @ w
            sd_new = np.sqrt(np.maximum(sq @ w - np.square(m_new - c0), 0.0))
            ok = bool(ratio_satisfied(safety_ratio(m_new, sd_new, kappa), s, RATIO_TOL).all())
        if not ok:
            if xs:
                # An extrapolated point whose subproblem went wrong: restart from the last plain step.
                xs.clear()
                fs.clear()
                x = plain.copy()
                continue
            note = "a subproblem could not be solved to a feasible point; kept the best feasible iterate"
            break
        mu = sol.mu
        ent = sol.entropy if np.isfinite(sol.entropy) else entropy(w)
        f = float(w @ r) + beta * ent
        if f >= best_f:
            best_w, best_f = w, f
        moved = float(np.abs(w - w_prev).max()) / max(float(w.max()), 1e-300)
        w_prev = w
        plain = np.concatenate((m_new, np.maximum(sd_new, 1e-300)))
        res = (plain - x) / sc
        small = float(np.abs(res).max())
        if moved <= w_tol and small <= 1e3 * w_tol:
            converged = True
            break
        xs.append(x.copy())
        fs.append(res)
        if len(xs) > anderson + 1:
            xs.pop(0)
            fs.pop(0)
        x = plain
        if len(xs) >= 2:
            dF = np.diff(np.array(fs), axis=0).T
            dX = np.diff(np.array(xs), axis=0).T
            gamma = np.linalg.lstsq(dF, res, rcond=None)[0]
            x_acc = xs[-1] + res * sc - (dX + dF * sc[:, None]) @ gamma
            if np.isfinite(x_acc).all() and (x_acc[K:] > 0).all():
                x = x_acc
    return _Core(best_w, best_f, it, converged, note)


def _level_starts(r: np.ndarray, ct: np.ndarray, kappa: np.ndarray, s: np.ndarray, beta: float, count: int) -> list[np.ndarray]:
    """Feasible starts away from the reference: softmax(R / beta) on one exact cost level.

    The ratio constraint is not convex: any weighting whose carried trajectories share one cost
    vector below the limits has std 0 and ratio +inf, so it is feasible whatever s is, and
    weightings near it stay feasible. Those regions hold local optima the reference's basin does
    not reach (for small beta the optimum sits there, paper Appendix B). The pure level
    solution's objective is beta * logsumexp(R_level / beta); the ``count`` best levels seed
    extra SCA runs. Levels are found with a random projection of the cost rows (exact ties only;
    a collision would only give a start that fails its feasibility check).
    """
    if count <= 0 or ct.shape[0] == 0:
        return []
    ok = np.logical_and.reduce((ct < kappa[:, None]) | ((ct == kappa[:, None]) & (s[:, None] <= 0)), axis=0)
    cand = np.flatnonzero(ok)
    if cand.size == 0:
        return []
    proj = np.random.default_rng(12345).uniform(1.0, 2.0, size=ct.shape[0]) @ ct[:, cand]
    keys, inverse = np.unique(proj, return_inverse=True)
    z = r[cand] / beta
    zmax = np.full(keys.size, -np.inf)
    np.maximum.at(zmax, inverse, z)
    tot = np.zeros(keys.size)
    np.add.at(tot, inverse, np.exp(z - zmax[inverse]))
    value = zmax + np.log(tot)
    starts = []
    for j in np.argsort(-value, kind="stable")[:count]:
        members = cand[inverse == j]
        w0 = np.zeros(r.size)
        e = np.exp(z[inverse == j] - zmax[j])
        w0[members] = e / e.sum()
        starts.append(w0)
    return starts


def solve_diam(
    returns: np.ndarray,
    cost_returns: np.ndarray,
    cost_limits,
    beta: float,
    support: str | np.ndarray = "safe",
    solver: str = "fast",
    reference_weights: np.ndarray | None = None,
    max_iter: int = 500,
    tol: float = 1e-9,
    max_levels: int = 64,
    n_starts: int = 1,
    normalize: bool = True,
) -> DiamResult:
    """DIAM weights for trajectories with ``returns`` (N,) and ``cost_returns`` (N, K).

    ``support``: "safe" (only trajectories under every limit carry weight), "all", or a boolean
    mask. ``solver``: "fast" (Gibbs dual, numpy only) or "cvxpy" (Clarabel on each convex
    subproblem). ``reference_weights`` replaces the uniform safe reference (Python API only).
    Returns are rescaled to [0, 1] first unless ``normalize`` is False. ``n_starts``: besides the
    reference, how many cost-level starts (see ``_level_starts``) the SCA loop is also run from.
    """
    t0 = time.perf_counter()
    r_raw, c = _check_inputs(returns, cost_returns, beta)
    beta = float(beta)
    n, K = c.shape
    kappa = check_cost_limits(cost_limits, K)
    if solver not in SOLVERS:
        raise DiamError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")
    r = normalize_returns(r_raw) if normalize else r_raw
    ct = np.ascontiguousarray(c.T)  # (K, N): reductions over trajectories run along rows
    del c
    kcol = kappa[:, None]
    safe = np.logical_and.reduce(ct <= kcol, axis=0)

    def fail(msg: str) -> DiamResult:
        return DiamResult(None, "infeasible", msg, solve_time=time.perf_counter() - t0, solver=solver)

    # The conservative reference and its ratios s_i.
    if reference_weights is None:
        if not safe.any():
            lows = ", ".join(f"{lo:g}" for lo in ct.min(axis=1))
            return fail(
                f"no trajectory is under every cost limit ({', '.join(f'{k:g}' for k in kappa)}), so the "
                f"conservative reference is empty; lowest cost return per constraint: {lows}"
            )
        w_ref = safe / safe.sum()
    else:
        w_ref = np.asarray(reference_weights, dtype=np.float64)
        if w_ref.shape != (n,) or not np.isfinite(w_ref).all() or (w_ref < 0).any() or w_ref.sum() <= 0:
            raise DiamError(f"reference weights must be {n} finite values >= 0, not all 0")
        w_ref = w_ref / w_ref.sum()
    ref_mean, ref_std = weighted_moments_t(w_ref, ct)
    s = safety_ratio(ref_mean, ref_std, kappa)
    if (s < 0).any():
        i = int(np.flatnonzero(s < 0)[0])
        raise DiamError(
            f"the reference's mean cost {ref_mean[i]:g} is above the limit {kappa[i]:g} for constraint {i}: "
            "a reference must be at or under every limit (its ratio must be >= 0)"
        )

    if isinstance(support, str):
        if support not in SUPPORTS:
            raise DiamError(f"unknown support {support!r}; choose one of {', '.join(SUPPORTS)}")
        mask = safe.copy() if support == "safe" else np.ones(n, dtype=bool)
    else:
        mask = np.asarray(support, dtype=bool)
        if mask.shape != (n,):
            raise DiamError(f"support mask has shape {mask.shape}, expected ({n},)")
    if not mask.any():
        return fail("the support is empty: no trajectory may carry weight")

    sub = solve_gibbs_dual if solver == "fast" else _cvxpy_subproblem
    margin_rel = 1e-10 if solver == "fast" else 1e-8

    # Constraints with an infinite reference ratio (reference std 0, mean below the limit) pin the
    # carried trajectories to one cost level; the others go to the SCA loop.
    inf_c = np.isposinf(s)
    fin = ~inf_c
    ref_in_support = bool((mask | (w_ref == 0)).all())
    groups: list[tuple[np.ndarray, bool]] = []  # (index mask, start from the reference?)
    level_note = ""
    if inf_c.any():
        cz = ct[inf_c].T
        cand = mask & (cz < kappa[inf_c]).all(axis=1)
        levels, inverse = np.unique(cz[cand], axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        best_r = np.full(levels.shape[0], -np.inf)
        np.maximum.at(best_r, inverse, r[cand])
        order = np.argsort(-best_r, kind="stable")
        is_ref = (levels == ref_mean[inf_c]).all(axis=1)
        order = np.concatenate((np.flatnonzero(is_ref), order[~is_ref[order]]))
        if order.size > max_levels:
            level_note = f"; searched {max_levels} of {order.size} cost levels (highest returns first)"
            order = order[:max_levels]
        cand_idx = np.flatnonzero(cand)
        for j in order:
            g = np.zeros(n, dtype=bool)
            g[cand_idx[inverse == j]] = True
            groups.append((g, bool(is_ref[j]) and bool((g | (w_ref == 0)).all())))
    else:
        groups.append((mask, ref_in_support))

    best: tuple[float, np.ndarray, _Core] | None = None
    iterations = 0
    kg, sg = kappa[fin], s[fin]
    for g, from_ref in groups:
        everything = bool(g.all())
        idx = np.arange(n) if everything else np.flatnonzero(g)
        cg = ct if everything and fin.all() else ct[fin][:, idx]
        rg = r if everything else r[idx]
        # Constraints whose cost is the same on every carried trajectory are met or not once for all.
        lo, hi = cg.min(axis=1), cg.max(axis=1)
        keep = ~((lo == hi) & ((lo < kg) | ((lo == kg) & (sg <= 0))))
        ck = cg if keep.all() else cg[keep]
        kk, sk = kg[keep], sg[keep]
        w_starts = [w_ref if everything else w_ref[idx]] if from_ref else []
        w_starts += _level_starts(rg, ck, kk, sk, beta, n_starts)
        for w0 in w_starts:
            if not ratio_satisfied(safety_ratio(*weighted_moments_t(w0, ck), kk), sk, RATIO_TOL).all():
                continue
            core = _sca(rg, ck, kk, sk, w0, beta, sub, margin_rel, max_iter, tol)
            iterations += core.iterations
            if best is None or core.objective > best[0]:
                best = (core.objective, idx, core)
    if best is None:
        return fail(
            "no feasible starting weighting inside the support (the reference lies outside it and no single "
            "trajectory in it is under every limit)"
        )
    _, idx, core = best
    if idx.size == n:
        w = core.w
    else:
        w = np.zeros(n)
        w[idx] = core.w
    mean, std = weighted_moments_t(w, ct)
    ratios = safety_ratio(mean, std, kappa)
    if not ratio_satisfied(ratios, s, RATIO_TOL).all():  # pragma: no cover - guarded per iterate
        return fail("internal error: the final weights break a ratio constraint")
    if core.converged:
        status, msg = "converged", f"converged after {iterations} iterations"
    elif core.note:
        status, msg = "stalled", f"stopped after {iterations} iterations: {core.note} (feasible, maybe not optimal)"
    else:
        status, msg = "max_iter", f"stopped at the iteration cap after {iterations} iterations (feasible, maybe not optimal)"
    msg += level_note
    return DiamResult(
        weights=w,
        status=status,
        message=msg,
        objective=core.objective,
        ratios=ratios,
        reference_ratios=s,
        mean_costs=mean,
        std_costs=std,
        reference_mean_costs=ref_mean,
        mean_normalized_return=float(w @ r),
        ess=effective_sample_size(w),
        iterations=iterations,
        solve_time=time.perf_counter() - t0,
        support_size=int(mask.sum()),
        solver=solver,
    )
