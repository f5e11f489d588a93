"""Typed exceptions of seds_opt.

Every exception subclasses a builtin, so callers can catch ``ValueError`` or
``RuntimeError`` without importing this module.
"""

from __future__ import annotations

__all__ = [
    "SEDSError",
    "DimensionError",
    "DemonstrationError",
    "ModelFileError",
    "NotFittedError",
    "SolverError",
    "StabilityCertificateError",
]


class SEDSError(Exception):
    """Base class of all seds_opt errors."""


class DimensionError(SEDSError, ValueError):
    """An array has the wrong shape, or arrays disagree in their dimensions."""


class DemonstrationError(SEDSError, ValueError):
    """A demonstration is unusable (non-finite values, too short, wrong end point, ...)."""


class ModelFileError(SEDSError, ValueError):
    """A model file is malformed: wrong format, version, shapes, or invalid parameters."""


class NotFittedError(SEDSError, ValueError, AttributeError):
    """An estimator was used before ``fit``."""


class SolverError(SEDSError, RuntimeError):
    """IPOPT did not return a usable solution.

    Attributes
    ----------
    result : SEDSResult or None
        The result object of the failed solve, for inspection.
    """

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result


class StabilityCertificateError(SEDSError, RuntimeError):
    """A fitted model failed its stability certificate and is not returned as stable.

    Attributes
    ----------
    certificate : StabilityCertificate
        The failed certificate, naming the failing components and starts.
    """

    def __init__(self, message: str, certificate=None):
        super().__init__(message)
        self.certificate = certificate
