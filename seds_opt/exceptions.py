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
    "InvalidValueError",
    "InvalidTypeError",
    "InputFileError",
    "InputFileNotFoundError",
    "FileTooLargeError",
    "OutputFileError",
    "FileConflictError",
    "UsageError",
    "InvalidIndexError",
    "UnavailableError",
    "TaskError",
    "SchedulerUnreachableError",
    "UncertifiedModelWarning",
]


class SEDSError(Exception):
    """Base class of all seds_opt errors."""


class InvalidValueError(SEDSError, ValueError):
    """An argument has a value the library refuses: non-finite, out of range, not one of the choices."""


class InvalidTypeError(SEDSError, TypeError):
    """An argument has the wrong type (a string or bool where a number is needed, a complex array, ...)."""


class InputFileError(SEDSError, OSError):
    """An input path cannot be read as a file: missing, a folder, a device, a FIFO or a socket, unreadable."""


class InputFileNotFoundError(InputFileError, FileNotFoundError):
    """An input file does not exist."""


class FileTooLargeError(SEDSError, ValueError):
    """An input file is larger than the size limit for its kind (checked before it is read)."""


class OutputFileError(SEDSError, OSError):
    """An output path cannot be written: a folder, a device or FIFO, or a folder without write permission."""


class FileConflictError(SEDSError, ValueError):
    """An output path is one of the command's inputs or another of its outputs (after resolving links)."""


class InvalidIndexError(SEDSError, IndexError):
    """An index is out of range (a demonstration number, say)."""


class UnavailableError(SEDSError, RuntimeError):
    """Something this machine lacks: an interactive display, a C compiler, a pybullet connection."""


class UsageError(SEDSError, ValueError):
    """The command line itself is wrong: a missing, conflicting or malformed option (exit code 2)."""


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


class SchedulerUnreachableError(SEDSError, ConnectionError):
    """A Dask scheduler given by address did not answer (or has no workers) within the connect timeout."""


class TaskError(SEDSError, RuntimeError):
    """Tasks of a parallel map raised; raised once every other task has finished.

    Attributes
    ----------
    failures : list of TaskFailure
        One per failed task, in input order: its index, item, error type, message and traceback.
    results : list
        Every task's result in input order, with the :class:`~seds_opt.parallel.TaskFailure` in the
        place of each failed one, so that finished work is not lost.
    """

    def __init__(self, message: str, failures=(), results=()):
        super().__init__(message)
        self.failures = list(failures)
        self.results = list(results)


class UncertifiedModelWarning(UserWarning):
    """A model used for what it is (to study it) although it fails the stability condition with its P."""
