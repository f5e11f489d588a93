"""The SEDS learner: symbolic CasADi problem, IPOPT solve, sklearn-style estimator."""

from .estimator import ACCEPTED_STATUSES, SEDS, SEDSResult, select_n_components
from .problem import ProblemKey, SEDSProblem, get_problem

__all__ = ["SEDS", "SEDSResult", "select_n_components", "ACCEPTED_STATUSES", "ProblemKey", "SEDSProblem",
           "get_problem"]
