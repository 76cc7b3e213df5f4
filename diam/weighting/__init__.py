"""DIAM trajectory weights (paper section 4.3) and the data-centric baselines."""

from diam.weighting.methods import METHODS, Weighting, summarize, weigh
from diam.weighting.solver import DiamResult, solve_diam

__all__ = ["METHODS", "DiamResult", "Weighting", "solve_diam", "summarize", "weigh"]
