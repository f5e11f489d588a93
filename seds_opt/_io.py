"""Files the package reads and writes: regular files only, size limits, atomic writes, staged outputs.

Reading
    :func:`check_input_file` refuses, before a byte is read, a path that is missing, a folder, a
    device (``/dev/zero``), a FIFO (which would block without a writer) or a socket, and a file
    larger than the limit of its kind. :func:`read_input_bytes` reads such a file through one
    descriptor, opened without blocking and checked again with ``fstat`` (no swap between the
    check and the read), and never more than the limit.

Writing
    Every file is written to a temporary file in the target's folder, flushed and ``fsync``-ed,
    then renamed over the target (:func:`os.replace` is atomic on POSIX). A reader sees the old
    file or the new one, never a part; two writers leave one whole file; the old file survives any
    failure. A link is followed: the file it points to is replaced and the link kept.

Staging
    Inside :func:`staged_outputs` the renames are deferred: files are written to their temporary
    names and renamed together when the block ends without error, with SIGINT and SIGTERM held
    during the renames. An interrupted or failed command therefore writes nothing. A long run calls
    :meth:`OutputStage.commit` at points where its finished files may be kept (each LASA shape).

Protection
    :func:`protect_inputs` registers a command's input files; a write that would replace one of
    them raises :class:`~seds_opt.exceptions.FileConflictError` instead.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import signal
import stat
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

from .exceptions import (
    FileConflictError,
    FileTooLargeError,
    InputFileError,
    InputFileNotFoundError,
    InvalidValueError,
    OutputFileError,
)

__all__ = [
    "MAX_MODEL_BYTES",
    "MAX_DEMO_BYTES",
    "check_input_file",
    "read_input_bytes",
    "resolved",
    "same_file",
    "check_output_file",
    "check_distinct_paths",
    "atomic_write",
    "write_text",
    "write_bytes",
    "save_figure",
    "staged_outputs",
    "OutputStage",
    "protect_inputs",
    "checkpoint",
    "current_stage",
    "bind_stage",
    "read_back",
]

#: Largest model file read by default (bytes). A K = 100 model of a 12-D state is about 3 MB of JSON;
#: a 50 MB file would take minutes to validate. Override with ``max_bytes=`` or ``--max-file-mb``.
MAX_MODEL_BYTES = 16 * 2**20
#: Largest demonstration file read by default (bytes): about 2 million samples of a 3-D demo in CSV.
MAX_DEMO_BYTES = 128 * 2**20

_KIND_NAMES = {stat.S_IFDIR: "a folder", stat.S_IFCHR: "a character device", stat.S_IFBLK: "a block device",
               stat.S_IFIFO: "a FIFO (named pipe)", stat.S_IFSOCK: "a socket"}


def _kind(mode: int) -> str:
    return _KIND_NAMES.get(stat.S_IFMT(mode), "not a regular file")


def _check_limit(max_bytes, name: str = "max_bytes") -> int:
    if isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or max_bytes < 1:
        raise InvalidValueError(f"{name} must be a positive integer number of bytes, got {max_bytes!r}")
    return max_bytes


def _size_text(n: int) -> str:
    return f"{n / 2**20:.1f} MiB" if n >= 2**20 else f"{n} bytes"


def check_input_file(path, *, what: str = "file", max_bytes: int | None = None) -> Path:
    """``path`` as a :class:`~pathlib.Path` after checking it is a readable regular file within the limit.

    Parameters
    ----------
    path : path-like
    what : str
        What the file is, for messages ("model file", "demonstration file").
    max_bytes : int, optional
        Largest size accepted; None for no limit.

    Raises
    ------
    InputFileNotFoundError
        If nothing exists at ``path`` (or a link points nowhere).
    InputFileError
        If it is a folder, a device, a FIFO or a socket.
    FileTooLargeError
        If it is larger than ``max_bytes``.
    """
    if isinstance(path, bytes):
        path = os.fsdecode(path)
    if not isinstance(path, str | os.PathLike):
        raise InputFileError(f"{what} path must be a string or path, got {type(path).__name__}")
    path = Path(path)
    try:
        st = os.stat(path)  # follows links: what matters is what would be read
    except FileNotFoundError:
        raise InputFileNotFoundError(f"{what} {str(path)!r} does not exist") from None
    except OSError as exc:
        raise InputFileError(f"{what} {str(path)!r} cannot be read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        raise InputFileError(f"{what} {str(path)!r} is {_kind(st.st_mode)}, not a regular file")
    if max_bytes is not None and st.st_size > _check_limit(max_bytes):
        raise FileTooLargeError(f"{what} {str(path)!r} is {_size_text(st.st_size)}, above the limit of "
                                f"{_size_text(max_bytes)} (raise it with max_bytes= or --max-file-mb)")
    return path


def read_input_bytes(path, *, what: str = "file", max_bytes: int | None = None) -> bytes:
    """The contents of a regular file, read through one descriptor and never beyond ``max_bytes``.

    Raises the errors of :func:`check_input_file`; the file is opened with ``O_NONBLOCK`` so that a
    FIFO swapped in after the check cannot block, and checked again on the open descriptor.
    """
    path = check_input_file(path, what=what, max_bytes=max_bytes)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise InputFileError(f"{what} {str(path)!r} cannot be read ({exc.strerror or exc})") from None
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fh.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise InputFileError(f"{what} {str(path)!r} is {_kind(st.st_mode)}, not a regular file")
        limit = None if max_bytes is None else max_bytes + 1
        data = fh.read() if limit is None else fh.read(limit)
    if max_bytes is not None and len(data) > max_bytes:  # grew after the check
        raise FileTooLargeError(f"{what} {str(path)!r} is larger than the limit of {_size_text(max_bytes)}")
    return data


def resolved(path) -> Path:
    """Absolute path with every link resolved (also for files that do not exist yet)."""
    return Path(os.path.realpath(os.fspath(path)))


def same_file(a, b) -> bool:
    """Whether two paths name one file: the same resolved path, or the same inode (hard links)."""
    ra, rb = resolved(a), resolved(b)
    if ra == rb:
        return True
    try:
        return os.path.samefile(ra, rb)
    except OSError:
        return False


def check_output_file(path, *, what: str = "output") -> Path:
    """Check, without creating anything, that ``path`` can be written as a file; return its resolved path.

    Raises
    ------
    OutputFileError
        If the path is a folder, an existing non-regular file (device, FIFO: replacing it would
        destroy it; write to ``-`` for standard output), or its folder cannot be created or written.
    """
    target = resolved(path)
    try:
        st = os.stat(target)
    except (FileNotFoundError, NotADirectoryError):  # a missing folder is created; a file in the way is below
        st = None
    except OSError as exc:
        raise OutputFileError(f"{what} {str(path)!r} cannot be written ({exc.strerror or exc})") from None
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise OutputFileError(f"{what} {str(path)!r} is {_kind(st.st_mode)}; give a regular file "
                              "(or '-' where standard output is allowed)")
    existing = target.parent
    while not os.path.lexists(existing):
        existing = existing.parent
    if not existing.is_dir():
        raise OutputFileError(f"{what} {str(path)!r} cannot be written: {str(existing)!r} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputFileError(f"{what} {str(path)!r}: no permission to write in {str(existing)!r}")
    return target


def check_distinct_paths(inputs: dict, outputs: dict) -> None:
    """Refuse an output that is one of the inputs or another output (links and hard links resolved).

    Parameters
    ----------
    inputs, outputs : dict of str to path-like or None
        Keyed by the option that names the file (``"--demos"``); None values and ``"-"`` are skipped.

    Raises
    ------
    FileConflictError
        Naming both options and the file.
    """
    ins = [(k, v) for k, v in inputs.items() if v not in (None, "-")]
    outs = [(k, v) for k, v in outputs.items() if v not in (None, "-")]
    for i, (flag, path) in enumerate(outs):
        for in_flag, in_path in ins:
            if same_file(path, in_path):
                raise FileConflictError(f"{flag} {str(path)!r} is the input {in_flag} {str(in_path)!r}: it would "
                                        "be overwritten; choose another output file")
        for other_flag, other in outs[:i]:
            if same_file(path, other):
                raise FileConflictError(f"{flag} {str(path)!r} is also {other_flag} {str(other)!r}: one output "
                                        "would overwrite the other; give them different files")


# ------------------------------------------------------------------ protection of inputs
_PROTECTED: list[Path] = []
_STATE_LOCK = threading.RLock()


@contextlib.contextmanager
def protect_inputs(paths) -> Iterator[None]:
    """Within the block, writing over any of ``paths`` raises :class:`FileConflictError`."""
    added = [resolved(p) for p in paths if p not in (None, "-")]
    with _STATE_LOCK:
        _PROTECTED.extend(added)
    try:
        yield
    finally:
        with _STATE_LOCK:
            for p in added:
                _PROTECTED.remove(p)


def _check_not_protected(target: Path) -> None:
    with _STATE_LOCK:
        protected = list(_PROTECTED)
    for p in protected:
        if same_file(target, p):
            raise FileConflictError(f"refusing to write {str(target)!r}: it is an input of this command")


# ------------------------------------------------------------------ atomic writes
def _target_mode(target: Path) -> int:
    """Permission bits for the new file: those of the file it replaces, else 0o666 less the umask."""
    try:
        return stat.S_IMODE(os.stat(target).st_mode)
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


class OutputStage:
    """Files written to temporary names, renamed over their targets together by :meth:`commit`."""

    def __init__(self):
        self._pending: dict[Path, str] = {}  # target -> temporary file
        self.committed: list[Path] = []
        self.closed = False  # its block has ended: later writes of threads bound to it are refused

    def add(self, target: Path, tmp: str) -> None:
        """Stage ``tmp`` for ``target``; a second write of one file in one stage is a conflict.

        A command writes each of its files once, so a second write means two of its outputs are
        one file (a ``--json`` inside an ``--out`` folder under a report's name, say).
        """
        if self.closed:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise OutputFileError(f"{str(target)!r} was finished after its command had ended (interrupted or "
                                  "failed); it is not written")
        if target in self._pending or target in self.committed:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise FileConflictError(f"two outputs of this command are the same file {str(target)!r}; give "
                                    "them different paths")
        self._pending[target] = tmp

    def commit(self, *under) -> list[Path]:
        """Rename staged files over their targets (signals held meanwhile); return the targets.

        ``under``: only the files that are one of these paths or inside one of these folders (default: all).
        """
        done = []
        roots = [resolved(p) for p in under]
        with _STATE_LOCK, _signals_held():  # a signal arriving meanwhile is delivered after the last rename
            for target, tmp in list(self._pending.items()):
                if roots and not any(target == root or root in target.parents for root in roots):
                    continue
                os.replace(tmp, target)
                del self._pending[target]
                self.committed.append(target)
                done.append(target)
        return done

    def discard(self) -> None:
        """Delete every staged temporary file; the targets are left as they were."""
        with _STATE_LOCK:
            for tmp in self._pending.values():
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(tmp)
            self._pending.clear()

    def read_pending(self, target) -> bytes | None:
        """The staged contents of ``target`` (None if it is not staged), for code that reads back its output."""
        tmp = self._pending.get(resolved(target))
        return None if tmp is None else Path(tmp).read_bytes()


_STAGE: list[OutputStage] = []
# The stage of a thread that works for a command (seds_opt.parallel.run_concurrently): it keeps it after the
# command's block has ended, so a write it finishes after an interrupt is refused instead of made unstaged.
_BOUND_STAGE: contextvars.ContextVar = contextvars.ContextVar("seds_opt_bound_stage", default=None)


def current_stage() -> OutputStage | None:
    """The stage this thread's writes go to: the one bound to it (:func:`bind_stage`), else the innermost."""
    bound = _BOUND_STAGE.get()
    if bound is not None:
        return bound
    with _STATE_LOCK:
        return _STAGE[-1] if _STAGE else None


def bind_stage(stage: OutputStage | None) -> None:
    """Send this context's writes to ``stage`` for good, even after its block ends (then they are refused)."""
    _BOUND_STAGE.set(stage)


@contextlib.contextmanager
def staged_outputs() -> Iterator[OutputStage]:
    """Defer the renames of every file written in the block until it ends without an exception.

    On an exception (KeyboardInterrupt included) the staged files are deleted and the targets keep
    their old contents. Files committed earlier with :meth:`OutputStage.commit` stay.
    """
    stage = OutputStage()
    with _STATE_LOCK:
        _STAGE.append(stage)
    try:
        yield stage
        stage.commit()
    finally:
        with _STATE_LOCK:
            stage.closed = True
            stage.discard()
            _STAGE.remove(stage)


@contextlib.contextmanager
def _signals_held():
    """Hold SIGINT and SIGTERM for the block (main thread, POSIX); they are delivered when it ends."""
    can = threading.current_thread() is threading.main_thread() and hasattr(signal, "pthread_sigmask")
    if not can:
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def atomic_write(path, *, what: str = "output") -> Iterator:
    """Open a temporary file beside ``path`` for binary writing; on success it replaces ``path``.

    The folder is created if needed. Inside :func:`staged_outputs` the rename waits for the stage.

    Yields
    ------
    fh : binary file object

    Raises
    ------
    OutputFileError
        If ``path`` cannot be written (see :func:`check_output_file`).
    FileConflictError
        If ``path`` is a protected input (:func:`protect_inputs`).
    """
    target = check_output_file(path, what=what)
    _check_not_protected(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as exc:
        raise OutputFileError(f"{what} {str(path)!r} cannot be written ({exc.strerror or exc})") from None
    try:
        os.chmod(tmp, _target_mode(target))
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    stage = current_stage()
    if stage is not None:
        with _STATE_LOCK:
            stage.add(target, tmp)
        return
    try:
        with _signals_held():
            os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_bytes(path, data: bytes, *, what: str = "output") -> Path:
    """Write ``data`` to ``path`` atomically; return ``Path(path)``."""
    with atomic_write(path, what=what) as fh:
        fh.write(data)
    return Path(path)


def write_text(path, text: str, *, what: str = "output") -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; return ``Path(path)``."""
    return write_bytes(path, text.encode("utf-8"), what=what)


def save_figure(fig, path, **kwargs) -> Path:
    """``fig.savefig`` to ``path`` atomically, in the format of its suffix (PNG by default)."""
    path = Path(path)
    fmt = kwargs.pop("format", None) or (path.suffix[1:].lower() or "png")
    with atomic_write(path, what="figure") as fh:
        fig.savefig(fh, format=fmt, **kwargs)
    return path


def checkpoint(*under) -> list[Path]:
    """Commit the files staged so far by this thread's :func:`staged_outputs` (none: nothing to do).

    For long runs whose finished parts are worth keeping if a later part is interrupted. ``under``:
    only the files that are one of these paths or inside one of these folders (the parts of a run
    that go on at the same time each commit their own); default all.
    """
    stage = current_stage()
    return [] if stage is None or stage.closed else stage.commit(*under)


def read_back(path) -> str:
    """Text of a file this process wrote: the staged version if it is not yet committed."""
    with _STATE_LOCK:
        stages = list(_STAGE)
    bound = _BOUND_STAGE.get()
    if bound is not None and bound not in stages:
        stages.append(bound)
    for stage in reversed(stages):
        data = stage.read_pending(path)
        if data is not None:
            return data.decode("utf-8")
    return Path(path).read_text(encoding="utf-8")
