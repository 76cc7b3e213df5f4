"""Weighted trajectory statistics shared by the DIAM solver, the baselines and the report.

The safety ratio of a weighting w for constraint i is (kappa_i - E_w[C_i]) / std_w[C_i]
(paper section 4.3). Its value where the std is 0 is defined here once, for every caller:

* numerator > 0, std = 0  -> +inf (every sampled trajectory has the same cost, below the limit)
* numerator = 0           -> 0    (no margin, whatever the spread; also the 0/0 case)
* numerator < 0, std = 0  -> -inf

"std = 0" is decided exactly: all trajectories that carry weight have the same cost return, so
floating-point noise in a weighted mean cannot turn +inf into a large finite number.
"""

from __future__ import annotations

import numpy as np


def weighted_moments(w: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean and std of each column of ``c`` (N, K) under weights ``w`` (N,) summing to 1.

    A column whose weighted entries are all equal gets exactly that value as mean and 0 as std.
    """
    c = np.asarray(c, dtype=np.float64)
    if c.ndim == 1:
        c = c[:, None]
    return weighted_moments_t(w, np.ascontiguousarray(c.T))


def weighted_moments_t(w: np.ndarray, ct: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """As ``weighted_moments`` for costs laid out (K, N), the fast layout for K small."""
    w = np.asarray(w, dtype=np.float64)
    mean = ct @ w
    dev = ct - mean[:, None]
    np.square(dev, out=dev)
    std = np.sqrt(np.maximum(dev @ w, 0.0))
    on = w > 0
    if on.any():
        sub = ct if on.all() else ct[:, on]
        lo, hi = sub.min(axis=1), sub.max(axis=1)
        flat = lo == hi
        mean = np.where(flat, lo, mean)
        std = np.where(flat, 0.0, std)
    return mean, std


def safety_ratio(mean: np.ndarray, std: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """(limit - mean) / std per constraint, with the conventions of the module docstring."""
    num = np.asarray(limits, dtype=np.float64) - np.asarray(mean, dtype=np.float64)
    std = np.asarray(std, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(std > 0, num / np.where(std > 0, std, 1.0), np.sign(num) * np.inf)
    return np.where(num == 0, 0.0, ratio)


def ratio_of(w: np.ndarray, c: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """Safety ratio per constraint of weighting ``w``."""
    mean, std = weighted_moments(w, c)
    return safety_ratio(mean, std, limits)


def ratio_satisfied(ratio: np.ndarray, reference: np.ndarray, tol: float = 1e-8) -> np.ndarray:
    """ratio_i >= reference_i - tol, with +inf >= +inf true (the std-0 reference case)."""
    ratio = np.asarray(ratio, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    inf_ref = np.isposinf(reference)
    return np.where(inf_ref, np.isposinf(ratio), ratio >= reference - tol)


def entropy(w: np.ndarray) -> float:
    """Shannon entropy -sum w log w (0 log 0 = 0)."""
    w = np.asarray(w, dtype=np.float64)
    pos = w[w > 0]
    return float(-(pos * np.log(pos)).sum())


def effective_sample_size(w: np.ndarray) -> float:
    """Kish's effective number of trajectories 1 / sum w^2 (for w summing to 1)."""
    w = np.asarray(w, dtype=np.float64)
    return float(1.0 / np.dot(w, w))
