"""seds_opt: Stable Estimator of Dynamical Systems in CasADi/IPOPT, for learning to catch.

The core import is light: numpy, scipy and casadi only. Plotting (matplotlib) and
simulation (pybullet) load only where they are used.
"""

from .certify import StabilityCertificate, certify
from .exceptions import (
    DemonstrationError,
    DimensionError,
    ModelFileError,
    NotFittedError,
    SEDSError,
    SolverError,
    StabilityCertificateError,
)
from .gmm import GMM, gmr_function, gmr_predict, gmr_terms
from .model import DSModel, load_model
from .rollout import RolloutResult, rollout
from .seds import SEDS, SEDSResult

__version__ = "0.1.0"

__all__ = [
    "SEDS",
    "SEDSResult",
    "certify",
    "StabilityCertificate",
    "GMM",
    "DSModel",
    "load_model",
    "gmr_terms",
    "gmr_predict",
    "gmr_function",
    "rollout",
    "RolloutResult",
    "SEDSError",
    "DimensionError",
    "DemonstrationError",
    "ModelFileError",
    "NotFittedError",
    "SolverError",
    "StabilityCertificateError",
    "__version__",
]
