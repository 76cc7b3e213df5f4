"""Entropy-regularized linear program on the simplex, solved through its K-dimensional dual.

    maximize_w  r . w + beta * H(w)   s.t.  w >= 0, sum w = 1,  G w <= 0   (G is K x N)

The maximizer has the Gibbs form w_k(mu) = softmax(r / beta - mu^T G)_k, and with
mu = lambda / beta >= 0 the dual is the convex log-sum-exp

    f(mu) = log sum_k exp(r_k / beta - sum_i mu_i G_ik),
    grad f = -G w(mu),   hess f = Cov_{w(mu)}[G]   (K x K).

grad_i = -(G w)_i is the slack of constraint i, so the KKT point (grad >= 0, mu >= 0,
mu_i grad_i = 0) is primal feasible. We minimize f with projected Newton (Bertsekas, 1982):
Newton on the coordinates that are not held at 0, Armijo backtracking along the projected arc.
Every pass over the trajectories is a vectorized numpy call in float64; K is small.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class DualSolution:
    w: np.ndarray
    mu: np.ndarray
    converged: bool
    iterations: int
    max_violation: float  # max_i (G w)_i, > 0 when w breaks a constraint
    entropy: float = float("nan")  # H(w), from the dual value without another pass over log w


class _Dual:
    """Evaluates the dual at mu into preallocated buffers (no N-sized allocation per call)."""

    def __init__(self, u: np.ndarray, G: np.ndarray) -> None:
        self.u = u
        self.G = G
        self._z = (np.empty_like(u), np.empty_like(u))

    def value(self, mu: np.ndarray, keep: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        """Dual value and weights at mu, written into the buffer that does not hold ``keep``."""
        z = self._z[1] if keep is self._z[0] else self._z[0]
        if mu.any():
            np.dot(mu, self.G, out=z)
            np.subtract(self.u, z, out=z)
        else:
            z[...] = self.u
        zmax = z.max()
        np.subtract(z, zmax, out=z)
        np.exp(z, out=z)
        s = z.sum()
        z /= s
        return float(zmax + np.log(s)), z


def solve_gibbs_dual(
    r: np.ndarray,
    G: np.ndarray,
    beta: float,
    mu0: np.ndarray | None = None,
    tol: np.ndarray | float = 1e-13,
    max_iter: int = 200,
) -> DualSolution:
    """Solve the entropy LP above; ``tol`` bounds the KKT residual per constraint (same units as G).

    When the linear constraints leave no interior point the dual runs off to infinity; the loop
    then stops with ``converged`` False (overflow is expected there, so numpy warnings are off).
    """
    with np.errstate(all="ignore"):
        return _solve(r, G, beta, mu0, tol, max_iter)


def _solve(r, G, beta, mu0, tol, max_iter) -> DualSolution:
    K = G.shape[0]
    n = G.shape[1]
    if K and n:
        # A constraint that no trajectory meets strictly leaves no interior point: the dual would
        # run off to infinity for max_iter iterations (seen: 1.4 s of a 3 s weigh at 100k).
        lowest = G.min(axis=1)
        if (lowest >= 0).any():
            return DualSolution(w=np.full(n, np.nan), mu=np.zeros(K), converged=False, iterations=0,
                                max_violation=float(lowest.max()))
    dual = _Dual(np.asarray(r, dtype=np.float64) / beta, G)
    mu = np.zeros(K) if mu0 is None else np.maximum(np.asarray(mu0, dtype=np.float64), 0.0)
    tol = np.broadcast_to(np.asarray(tol, dtype=np.float64), (K,))
    f, w = dual.value(mu)
    if not np.isfinite(f) and mu.any():
        # A warm start from a diverged solve overflows the dual: start from the unconstrained point.
        mu = np.zeros(K)
        f, w = dual.value(mu)
    converged = False
    it = 0
    below_rounding = None  # the residual before the last step taken below f's rounding, if it was
    GW = np.empty_like(G)
    for it in range(1, max_iter + 1):
        # One pass gives both the slacks (row sums) and, below, the Hessian.
        np.multiply(G, w, out=GW)
        Gw = GW.sum(axis=1)
        g = -Gw
        resid = np.where(mu > 0, np.abs(g), np.maximum(-g, 0.0))
        if (resid <= tol).all():
            converged = True
            break
        if below_rounding is not None and resid.max() > 0.5 * below_rounding:
            break  # a step below f's rounding that did not halve the residual: as good as it gets
        if K == 0:
            converged = True
            break
        # Coordinates at the bound whose gradient pushes them further out stay fixed at 0.
        held = (mu <= 0) & (g > 0)
        free = ~held
        d = np.zeros(K)
        if free.any():
            H = GW @ G.T - np.outer(Gw, Gw)
            H = H[np.ix_(free, free)]
            H[np.diag_indices_from(H)] += 1e-14 * max(np.trace(H), 1e-300) + 1e-300
            try:
                d[free] = -np.linalg.solve(H, g[free])
            except np.linalg.LinAlgError:
                d[free] = -g[free] / np.maximum(np.diag(H), 1e-300)
            if not np.isfinite(d).all() or g[free] @ d[free] >= 0:
                d[free] = -g[free] / np.maximum(np.diag(H), 1e-300)
        alpha = 1.0
        accepted = False
        # Near the optimum Newton's predicted decrease drops below what float64 resolves in f;
        # Armijo then passes or fails on rounding alone and backtracks at random (seen: 44
        # iterations and 247 evaluations where 6 iterations do). There a step that raises f by
        # no more than its rounding is taken: the gradient, not f, then says when to stop.
        resolution = 16 * np.finfo(np.float64).eps * max(abs(f), 1.0)
        while alpha > 1e-30:
            mu_new = np.maximum(mu + alpha * d, 0.0)
            step = mu_new - mu
            if not step.any():
                break
            f_new, w_new = dual.value(mu_new, keep=w)
            if not np.isfinite(f_new):
                alpha *= 0.5
                continue
            decrease = -(g @ step)
            if f_new <= f - 1e-4 * decrease or (f_new <= f and alpha < 1e-8):
                accepted, below_rounding = True, None
                break
            if decrease <= resolution and f_new <= f + resolution:
                accepted, below_rounding = True, float(resid.max())
                break
            alpha *= 0.5
        if not accepted:
            # No decrease is representable in float64: mu is as good as it gets.
            break
        mu, f, w = mu_new, f_new, w_new
    if not converged:
        Gw = G @ w
    # log w_k = u_k - mu.G_k - f, so H(w) = f - w.u + mu.(G w).
    ent = float(f - w @ dual.u + mu @ Gw)
    viol = float(Gw.max()) if K else 0.0
    return DualSolution(w=w, mu=mu, converged=converged, iterations=it, max_violation=viol, entropy=ent)
