"""DIAM trajectory weights (paper section 4.3) and the data-centric baselines."""

from diam.weighting.methods import METHODS, summarize, weigh
from diam.weighting.result import Weighting
from diam.weighting.solver import SUBPROBLEM_SOLVERS, solve_diam

DiamResult = Weighting  # the former name of solve_diam's result: one type for every method now

__all__ = ["METHODS", "SUBPROBLEM_SOLVERS", "DiamResult", "Weighting", "solve_diam", "summarize", "weigh"]
