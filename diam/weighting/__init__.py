"""DIAM trajectory weights and the data-centric baselines."""

from diam.weighting.solver import DiamResult, solve_diam

__all__ = ["DiamResult", "solve_diam"]
