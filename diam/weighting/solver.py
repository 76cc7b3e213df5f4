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
from dataclasses import dataclass
from typing import Callable

import numpy as np

from diam.datasets.filters import check_cost_limits
from diam.datasets.trajectories import normalize_return
from diam.errors import DiamError
from diam.weighting.gibbs import DualSolution, solve_gibbs_dual
from diam.weighting.result import Weighting
from diam.weighting.stats import effective_sample_size, entropy, ratio_satisfied, safety_ratio, weighted_moments_t

RATIO_TOL = 1e-8  # the promise: every returned w meets ratio_i >= s_i - RATIO_TOL
SUPPORTS = ("safe", "all")
# The paper's Gibbs form puts weight on every trajectory (section 4.3: the reweighting keeps the
# support); "safe" zeroes the unsafe ones. docs/WEIGHTING.md has the measurement behind "all".
DEFAULT_SUPPORT = "all"


def normalize_returns(returns: np.ndarray) -> np.ndarray:
    """Rescale to [0, 1] (all zeros when every return is equal), as Trajectories.normalized_returns."""
    return normalize_return(returns, returns.min(), returns.max())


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


# ---------------------------------------------------------------------------------------------
# The convex subproblem and who solves it


def _gibbs_subproblem(r: np.ndarray, G: np.ndarray, beta: float, mu0: np.ndarray, dual_tol) -> DualSolution:
    return solve_gibbs_dual(r, G, beta, mu0, tol=dual_tol)


def _cvxpy_subproblem(r: np.ndarray, G: np.ndarray, beta: float, mu0: np.ndarray, dual_tol=None) -> DualSolution:
    """The same entropy LP, handed to cvxpy's exponential cone with Clarabel (``dual_tol`` unused)."""
    import cvxpy as cp

    n = r.size
    w = cp.Variable(n, nonneg=True)
    cons = [cp.sum(w) == 1]
    if G.shape[0]:
        cons.append(G @ w <= 0)
    prob = cp.Problem(cp.Maximize(r @ w + beta * cp.sum(cp.entr(w))), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
        solved = w.value is not None
    except cp.SolverError:
        solved = False
    if not solved:
        return DualSolution(w=np.full(n, np.nan), mu=mu0, converged=False, iterations=0, max_violation=np.inf)
    wv = np.clip(np.asarray(w.value, dtype=np.float64), 0.0, None)
    wv /= wv.sum()
    mu = np.asarray(cons[1].dual_value, dtype=np.float64).reshape(-1) / beta if G.shape[0] else mu0
    viol = float((G @ wv).max()) if G.shape[0] else 0.0
    return DualSolution(w=wv, mu=mu, converged=prob.status == cp.OPTIMAL, iterations=1, max_violation=viol)


@dataclass(frozen=True)
class SubproblemSolver:
    """One way to solve the entropy LP of an SCA step: solve(r, G, beta, mu0, dual_tol)."""

    name: str
    solve: Callable[[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray], DualSolution]
    margin_rel: float  # every linearized row is tightened by this times the constraint's scale
    min_w_tol: float  # the loop's stopping tolerance on w is at least this


SUBPROBLEM_SOLVERS = {
    "fast": SubproblemSolver("fast", _gibbs_subproblem, margin_rel=1e-10, min_w_tol=0.0),
    # cvxpy's interior point stops near 1e-8: asking w to settle below that would never end.
    "cvxpy": SubproblemSolver("cvxpy", _cvxpy_subproblem, margin_rel=1e-8, min_w_tol=1e-6),
}
SOLVERS = tuple(SUBPROBLEM_SOLVERS)


def build_tangent(G, costs_t, limits, ratios, means, tangent_stds, margin) -> None:
    """Row i of G: the linearized constraint sum_k w_k G_ik <= 0 at mean m_i and tangent point t_i > 0."""
    for i in range(G.shape[0]):
        if ratios[i] == 0:
            # Linear and exact: no margin, so a reference sitting on the limit keeps a feasible subproblem.
            np.subtract(costs_t[i], limits[i], out=G[i])
            continue
        np.subtract(costs_t[i], means[i], out=G[i])
        np.square(G[i], out=G[i])
        G[i] *= ratios[i] / (2.0 * tangent_stds[i])
        G[i] += costs_t[i]
        G[i] -= limits[i] - ratios[i] * tangent_stds[i] / 2.0
        G[i] += margin[i]


# ---------------------------------------------------------------------------------------------
# The sequential convex loop on one set of carrying trajectories


@dataclass
class _LoopResult:
    weights: np.ndarray
    objective: float
    iterations: int
    converged: bool
    note: str  # why the loop stopped early, "" otherwise


class _AndersonMixing:
    """Anderson acceleration (Walker & Ni 2011) of a fixed-point map over its last depth + 1 points.

    Residuals are kept divided by ``scale`` so constraints of different sizes weigh alike.
    """

    restart_on_growth = True  # see next_point (a switch for the test that measures it)

    def __init__(self, depth: int, scale: np.ndarray) -> None:
        self.depth, self.scale = depth, scale
        self.points: list[np.ndarray] = []
        self.residuals: list[np.ndarray] = []

    def reset(self) -> None:
        self.points.clear()
        self.residuals.clear()

    def next_point(self, x: np.ndarray, mapped: np.ndarray, residual: np.ndarray, n_means: int) -> np.ndarray:
        """Where to linearize next, given the map's value ``mapped`` at ``x``; falls back to ``mapped``."""
        if self.restart_on_growth and self.residuals and np.linalg.norm(residual) > np.linalg.norm(self.residuals[-1]):
            # The last step left the map further from its fixed point: the history misleads
            # (it had extrapolated backwards, then crawled); restart from here. On 36 instances
            # (20k trajectories, K 1-3, three betas, two limits) 1,049 -> 844 iterations, the same optima.
            self.reset()
        self.points.append(x.copy())
        self.residuals.append(residual)
        if len(self.points) > self.depth + 1:
            self.points.pop(0)
            self.residuals.pop(0)
        if len(self.points) < 2:
            return mapped
        sc = self.scale
        dF = np.diff(np.array(self.residuals), axis=0).T
        dX = np.diff(np.array(self.points), axis=0).T
        gamma = np.linalg.lstsq(dF, residual, rcond=None)[0]
        accelerated = self.points[-1] + residual * sc - (dX + dF * sc[:, None]) @ gamma
        # The second half is the tangent stds, which must stay > 0.
        if np.isfinite(accelerated).all() and (accelerated[n_means:] > 0).all():
            return accelerated
        return mapped


class _CenteredMoments:
    """Weighted mean and std per constraint from two dot products: Var_w = E_w[(C - c0)^2] - (m - c0)^2."""

    def __init__(self, costs_t: np.ndarray, center: np.ndarray) -> None:
        self.costs_t, self.center = costs_t, center
        self.squares = costs_t - center[:, None]
        np.square(self.squares, out=self.squares)

    def __call__(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean = self.costs_t @ w
        return mean, np.sqrt(np.maximum(self.squares @ w - np.square(mean - self.center), 0.0))


def _sequential_convex_loop(
    r: np.ndarray,
    costs_t: np.ndarray,
    limits: np.ndarray,
    ratios: np.ndarray,
    w0: np.ndarray,
    beta: float,
    subsolver: SubproblemSolver,
    max_iter: int,
    tol: float,
    anderson: int = 4,
) -> _LoopResult:
    """Sequential convex approximation from the feasible start ``w0`` on a fixed index set.

    The linearization point x = (m, t) (mean and tangent std per constraint) follows the
    fixed-point map x -> moments of the subproblem's solution. The bound behind each subproblem
    holds for *any* m and t > 0, so every subproblem solution is feasible for the true ratio
    constraints whatever x is; that frees us to accelerate the 2K-dimensional map with Anderson
    mixing, which cuts the iterations several-fold where plain SCA crawls (small beta). Each
    solution is still checked against the true ratios, and the best verified iterate is returned.

    ``costs_t`` (K, n) holds only constraints whose cost is not constant on the index set, so every
    Gibbs iterate (full support) has std > 0 there; only ``w0`` may have std 0.
    """
    n_constraints, n = costs_t.shape
    if n_constraints == 0:
        # No ratio constraint left: the entropy LP is a plain softmax.
        z = r / beta
        w = np.exp(z - z.max())
        w /= w.sum()
        return _LoopResult(w, _objective(w, r, beta), 1, True, "")
    scale = np.maximum(np.maximum(np.abs(limits), np.abs(costs_t).max(axis=1)), 1.0)
    margin = subsolver.margin_rel * scale
    dual_tol = 1e-3 * margin
    w_tol = max(tol, subsolver.min_w_tol)
    best_w, best_f = w0, _objective(w0, r, beta)
    w_prev = w0
    mean0, std0 = weighted_moments_t(w0, costs_t)
    moments = _CenteredMoments(costs_t, mean0.copy())
    # At std 0 any t > 0 bounds std; t = (kappa - m) / s keeps w0 strictly inside.
    t0 = np.where(std0 > 0, std0, np.where(ratios > 0, (limits - mean0) / np.where(ratios > 0, ratios, 1.0), 1.0))
    mapped = np.concatenate((mean0, t0))
    x = mapped.copy()
    mixing = _AndersonMixing(anderson, np.concatenate((scale, scale)))
    mu = np.zeros(n_constraints)
    G = np.empty((n_constraints, n))
    note = ""
    it = 0
    converged = False
    for it in range(1, max_iter + 1):
        build_tangent(G, costs_t, limits, ratios, x[:n_constraints], x[n_constraints:], margin)
        sol = subsolver.solve(r, G, beta, mu, dual_tol)
        w = sol.w
        ok = bool(np.isfinite(w).all())
        if ok:
            # Moments of the new iterate: the feasibility check now, the linearization point next.
            mean, std = moments(w)
            ok = bool(ratio_satisfied(safety_ratio(mean, std, limits), ratios, RATIO_TOL).all())
        if not ok:
            if mixing.points:
                # An extrapolated point whose subproblem went wrong: restart from the last plain step.
                mixing.reset()
                x = mapped.copy()
                continue
            note = "a subproblem could not be solved to a feasible point; kept the best feasible iterate"
            break
        mu = sol.mu
        # The dual's entropy is exact only at its optimum; an unconverged solve gets H(w) itself.
        ent = sol.entropy if sol.converged and np.isfinite(sol.entropy) else entropy(w)
        f = float(w @ r) + beta * ent
        if f >= best_f:
            best_w, best_f = w, f
        moved = float(np.abs(w - w_prev).max()) / max(float(w.max()), 1e-300)
        w_prev = w
        mapped = np.concatenate((mean, np.maximum(std, 1e-300)))
        residual = (mapped - x) / mixing.scale
        if moved <= w_tol and float(np.abs(residual).max()) <= 1e3 * w_tol:
            converged = True
            break
        x = mixing.next_point(x, mapped, residual, n_constraints)
    return _LoopResult(best_w, best_f, it, converged, note)


# ---------------------------------------------------------------------------------------------
# The named steps of solve_diam


class _NoWeights(Exception):
    """No feasible weighting exists; the message says why (status "infeasible")."""


@dataclass
class _Reference:
    """The conservative reference weighting, its mean costs and its safety ratios s_i."""

    weights: np.ndarray
    mean_costs: np.ndarray
    ratios: np.ndarray


def _reference(costs_t: np.ndarray, limits: np.ndarray, safe: np.ndarray, reference_weights) -> _Reference:
    n = costs_t.shape[1]
    if reference_weights is None:
        if not safe.any():
            lows = ", ".join(f"{lo:g}" for lo in costs_t.min(axis=1))
            raise _NoWeights(
                f"no trajectory is under every cost limit ({', '.join(f'{k:g}' for k in limits)}), so the "
                f"conservative reference is empty; lowest cost return per constraint: {lows}"
            )
        w_ref = safe / safe.sum()
    else:
        w_ref = np.asarray(reference_weights, dtype=np.float64)
        if w_ref.shape != (n,) or not np.isfinite(w_ref).all() or (w_ref < 0).any() or w_ref.sum() <= 0:
            raise DiamError(f"reference weights must be {n} finite values >= 0, not all 0")
        w_ref = w_ref / w_ref.sum()
    mean, std = weighted_moments_t(w_ref, costs_t)
    ratios = safety_ratio(mean, std, limits)
    if (ratios < 0).any():
        i = int(np.flatnonzero(ratios < 0)[0])
        raise DiamError(
            f"the reference's mean cost {mean[i]:g} is above the limit {limits[i]:g} for constraint {i}: "
            "a reference must be at or under every limit (its ratio must be >= 0)"
        )
    return _Reference(w_ref, mean, ratios)


def _support_mask(support: str | np.ndarray, safe: np.ndarray) -> np.ndarray:
    n = safe.size
    if isinstance(support, str):
        if support not in SUPPORTS:
            raise DiamError(f"unknown support {support!r}; choose one of {', '.join(SUPPORTS)}")
        mask = safe.copy() if support == "safe" else np.ones(n, dtype=bool)
    else:
        mask = np.asarray(support, dtype=bool)
        if mask.shape != (n,):
            raise DiamError(f"support mask has shape {mask.shape}, expected ({n},)")
    if not mask.any():
        raise _NoWeights("the support is empty: no trajectory may carry weight")
    return mask


@dataclass
class _CarrierSet:
    """The trajectories one SCA run may put weight on, and whether the reference is a start there."""

    mask: np.ndarray
    reference_start: bool


def _carrier_sets(
    r: np.ndarray, costs_t: np.ndarray, limits: np.ndarray, mask: np.ndarray, ref: _Reference, max_levels: int
) -> tuple[list[_CarrierSet], str]:
    """The support itself, or, when some reference ratio is +inf, one set per allowed cost level.

    Constraints with an infinite reference ratio (reference std 0, mean below the limit) pin the
    carried trajectories to one cost level; the other constraints go to the SCA loop.
    """
    outside_ref = ref.weights == 0
    pinned = np.isposinf(ref.ratios)
    if not pinned.any():
        return [_CarrierSet(mask, bool((mask | outside_ref).all()))], ""
    pinned_costs = costs_t[pinned].T
    cand = mask & (pinned_costs < limits[pinned]).all(axis=1)
    levels, inverse = np.unique(pinned_costs[cand], axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    best_r = np.full(levels.shape[0], -np.inf)
    np.maximum.at(best_r, inverse, r[cand])
    # The reference's own level first, then by the best return on the level.
    order = np.argsort(-best_r, kind="stable")
    is_ref = (levels == ref.mean_costs[pinned]).all(axis=1)
    order = np.concatenate((np.flatnonzero(is_ref), order[~is_ref[order]]))
    note = ""
    if order.size > max_levels:
        note = f"; searched {max_levels} of {order.size} cost levels (highest returns first)"
        order = order[:max_levels]
    cand_idx = np.flatnonzero(cand)
    sets = []
    for j in order:
        level = np.zeros(r.size, dtype=bool)
        level[cand_idx[inverse == j]] = True
        sets.append(_CarrierSet(level, bool(is_ref[j]) and bool((level | outside_ref).all())))
    return sets, note


@dataclass
class _Restricted:
    """The problem on one carrier set: only its trajectories and the constraints still open there."""

    index: np.ndarray  # positions of the set's trajectories in the full problem
    returns: np.ndarray
    costs_t: np.ndarray
    limits: np.ndarray
    ratios: np.ndarray
    reference: np.ndarray | None  # the reference on the set, when it is a start


def _restrict(carriers: _CarrierSet, r: np.ndarray, costs_t: np.ndarray, limits: np.ndarray, ref: _Reference) -> _Restricted:
    finite = ~np.isposinf(ref.ratios)
    everything = bool(carriers.mask.all())
    index = np.arange(r.size) if everything else np.flatnonzero(carriers.mask)
    set_costs = costs_t if everything and finite.all() else costs_t[finite][:, index]
    set_limits, set_ratios = limits[finite], ref.ratios[finite]
    # Constraints whose cost is the same on every carried trajectory are met or not once for all.
    lo, hi = set_costs.min(axis=1), set_costs.max(axis=1)
    keep = ~((lo == hi) & ((lo < set_limits) | ((lo == set_limits) & (set_ratios <= 0))))
    return _Restricted(
        index=index,
        returns=r if everything else r[index],
        costs_t=set_costs if keep.all() else set_costs[keep],
        limits=set_limits[keep],
        ratios=set_ratios[keep],
        reference=(ref.weights if everything else ref.weights[index]) if carriers.reference_start else None,
    )


def _cost_level_starts(problem: _Restricted, beta: float, count: int) -> list[np.ndarray]:
    """Feasible starts away from the reference: softmax(R / beta) on one exact cost level.

    The ratio constraint is not convex: any weighting whose carried trajectories share one cost
    vector below the limits has std 0 and ratio +inf, so it is feasible whatever s is, and
    weightings near it stay feasible. Those regions hold local optima the reference's basin does
    not reach (for small beta the optimum sits there, paper Appendix B). The pure level
    solution's objective is beta * logsumexp(R_level / beta); the ``count`` best levels seed
    extra SCA runs. Levels are found with a random projection of the cost rows (exact ties only;
    a collision would only give a start that fails its feasibility check).
    """
    costs_t, limits, ratios, r = problem.costs_t, problem.limits, problem.ratios, problem.returns
    if count <= 0 or costs_t.shape[0] == 0:
        return []
    under = (costs_t < limits[:, None]) | ((costs_t == limits[:, None]) & (ratios[:, None] <= 0))
    cand = np.flatnonzero(np.logical_and.reduce(under, axis=0))
    if cand.size == 0:
        return []
    projection = np.random.default_rng(12345).uniform(1.0, 2.0, size=costs_t.shape[0]) @ costs_t[:, cand]
    keys, inverse = np.unique(projection, return_inverse=True)
    z = r[cand] / beta
    zmax = np.full(keys.size, -np.inf)
    np.maximum.at(zmax, inverse, z)
    total = np.zeros(keys.size)
    np.add.at(total, inverse, np.exp(z - zmax[inverse]))
    value = zmax + np.log(total)
    starts = []
    for j in np.argsort(-value, kind="stable")[:count]:
        w0 = np.zeros(r.size)
        e = np.exp(z[inverse == j] - zmax[j])
        w0[cand[inverse == j]] = e / e.sum()
        starts.append(w0)
    return starts


def _starting_points(problem: _Restricted, beta: float, n_starts: int) -> list[np.ndarray]:
    """The reference (where it is a start) and the best cost-level starts that meet the true ratios."""
    starts = [] if problem.reference is None else [problem.reference]
    starts += _cost_level_starts(problem, beta, n_starts)
    return [
        w0 for w0 in starts
        if ratio_satisfied(safety_ratio(*weighted_moments_t(w0, problem.costs_t), problem.limits), problem.ratios, RATIO_TOL).all()
    ]


def _best_over_starts(sets, r, costs_t, limits, ref, beta, subsolver, n_starts, max_iter, tol):
    """Run the SCA loop from every start on every carrier set; the best objective wins.

    Returns (the winning loop, its index set, the iterations of all runs).
    """
    best: tuple[_LoopResult, np.ndarray] | None = None
    iterations = 0
    for carriers in sets:
        problem = _restrict(carriers, r, costs_t, limits, ref)
        for w0 in _starting_points(problem, beta, n_starts):
            run = _sequential_convex_loop(
                problem.returns, problem.costs_t, problem.limits, problem.ratios, w0, beta, subsolver, max_iter, tol
            )
            iterations += run.iterations
            if best is None or run.objective > best[0].objective:
                best = (run, problem.index)
    if best is None:
        raise _NoWeights(
            "no feasible starting weighting inside the support (the reference lies outside it and no single "
            "trajectory in it is under every limit)"
        )
    return best[0], best[1], iterations


def _status(run: _LoopResult, iterations: int) -> tuple[str, str]:
    if run.converged:
        return "converged", f"converged after {iterations} iterations"
    if run.note:
        return "stalled", f"stopped after {iterations} iterations: {run.note} (feasible, maybe not optimal)"
    return "max_iter", f"stopped at the iteration cap after {iterations} iterations (feasible, maybe not optimal)"


def solve_diam(
    returns: np.ndarray,
    cost_returns: np.ndarray,
    cost_limits,
    beta: float,
    support: str | np.ndarray = DEFAULT_SUPPORT,
    solver: str = "fast",
    reference_weights: np.ndarray | None = None,
    max_iter: int = 500,
    tol: float = 1e-9,
    max_levels: int = 64,
    n_starts: int = 1,
    normalize: bool = True,
    cost_names: tuple[str, ...] | None = None,
) -> Weighting:
    """DIAM weights for trajectories with ``returns`` (N,) and ``cost_returns`` (N, K).

    ``support``: "all" (default: every trajectory may carry weight), "safe" (only those under
    every limit), or a boolean mask. ``solver``: a name in ``SUBPROBLEM_SOLVERS``: "fast" (Gibbs dual, numpy only) or
    "cvxpy" (Clarabel on each convex subproblem). ``reference_weights`` replaces the uniform safe
    reference (Python API only). Returns are rescaled to [0, 1] first unless ``normalize`` is
    False. ``n_starts``: besides the reference, how many cost-level starts (see
    ``_cost_level_starts``) the SCA loop is also run from. The result's ``weights`` is None with
    status "infeasible" when no feasible weighting exists.
    """
    t0 = time.perf_counter()
    raw_returns, costs = _check_inputs(returns, cost_returns, beta)
    beta = float(beta)
    n, n_costs = costs.shape
    limits = check_cost_limits(cost_limits, n_costs)
    if solver not in SUBPROBLEM_SOLVERS:
        raise DiamError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")
    r = normalize_returns(raw_returns) if normalize else raw_returns
    costs_t = np.ascontiguousarray(costs.T)  # (K, N): reductions over trajectories run along rows
    del costs
    safe = np.logical_and.reduce(costs_t <= limits[:, None], axis=0)
    params = {"beta": beta, "support": support if isinstance(support, str) else "mask", "solver": solver}
    names = tuple(cost_names) if cost_names is not None else tuple(f"c{i}" for i in range(n_costs))

    def result(weights, status, message, **numbers) -> Weighting:
        return Weighting(method="diam", weights=weights, params=params, cost_names=names, cost_limits=limits,
                         n_trajectories=n, status=status, message=message, solve_time=time.perf_counter() - t0, **numbers)

    try:
        ref = _reference(costs_t, limits, safe, reference_weights)
        mask = _support_mask(support, safe)
        sets, level_note = _carrier_sets(r, costs_t, limits, mask, ref, max_levels)
        run, index, iterations = _best_over_starts(
            sets, r, costs_t, limits, ref, beta, SUBPROBLEM_SOLVERS[solver], n_starts, max_iter, tol
        )
    except _NoWeights as exc:
        return result(None, "infeasible", str(exc))
    if index.size == n:
        w = run.weights
    else:
        w = np.zeros(n)
        w[index] = run.weights
    mean, std = weighted_moments_t(w, costs_t)
    ratios = safety_ratio(mean, std, limits)
    if not ratio_satisfied(ratios, ref.ratios, RATIO_TOL).all():  # pragma: no cover - guarded per iterate
        return result(None, "infeasible", "internal error: the final weights break a ratio constraint")
    status, message = _status(run, iterations)
    return result(
        w,
        status,
        message + level_note,
        objective=run.objective,
        ratios=ratios,
        reference_ratios=ref.ratios,
        mean_costs=mean,
        std_costs=std,
        reference_mean_costs=ref.mean_costs,
        mean_return=float(w @ raw_returns),
        mean_normalized_return=float(w @ r),
        ess=effective_sample_size(w),
        n_carrying=int((w > 0).sum()),
        iterations=iterations,
        support_size=int(mask.sum()),
    )
