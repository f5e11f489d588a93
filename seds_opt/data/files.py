"""Reading recorded position demonstrations from files, for ``seds-opt fit --demos``.

Formats:

* ``.npz`` with arrays ``pos_0, pos_1, ...`` (each (T_i, d)) and ``t_0, t_1, ...`` (each (T_i,));
* ``.csv`` with a header ``demo,t,x_0,...,x_{d-1}`` and one row per sample.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .._io import MAX_DEMO_BYTES, check_input_file
from ..exceptions import DemonstrationError, FileTooLargeError, InvalidValueError

__all__ = ["load_position_demonstrations", "read_demo_csv", "open_npz"]


def open_npz(path: Path, max_bytes: int | None):
    """Open an ``.npz`` archive without pickle, refusing one whose arrays unpack beyond ``max_bytes``.

    The file size is checked by :func:`~seds_opt._io.check_input_file` before; a compressed archive
    can still unpack to far more, so the members' uncompressed sizes are checked too.

    Raises
    ------
    DemonstrationError
        If the archive is unreadable.
    FileTooLargeError
        If its arrays add up to more than ``max_bytes``.
    """
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:  # numpy raises several types for corrupt archives
        raise DemonstrationError(f"{path}: not a readable .npz file ({exc})") from None
    if not hasattr(data, "zip"):  # a plain .npy renamed: np.load returned an array
        raise DemonstrationError(f"{path}: not an .npz archive")
    unpacked = sum(info.file_size for info in data.zip.infolist())
    if max_bytes is not None and unpacked > max_bytes:
        data.close()
        raise FileTooLargeError(f"{path}: its arrays unpack to {unpacked / 2**20:.1f} MiB, above the limit of "
                                f"{max_bytes / 2**20:.1f} MiB (raise it with max_bytes= or --max-file-mb)")
    return data

def check_all_demo_arrays_read(path: Path, data, prefixes, read, hint: str) -> None:
    """Refuse an ``.npz`` archive holding ``<prefix>_<i>`` arrays that the reader did not read.

    Raises
    ------
    DemonstrationError
        Listing the unread arrays (in index order) and ``hint``: demos are never dropped silently.
    """
    pattern = re.compile(rf"({'|'.join(prefixes)})_(\d+)")
    unread = [(int(m.group(2)), k) for k in data.files if (m := pattern.fullmatch(k)) and k not in read]
    if unread:
        raise DemonstrationError(f"{path}: arrays {[k for _, k in sorted(unread)]} would be ignored: {hint}")


def npz_numeric_array(path: Path, data, key: str) -> np.ndarray:
    """Array ``key`` of the opened ``.npz`` archive ``data`` as float64, refusing non-numeric dtypes.

    Raises
    ------
    DemonstrationError
        Naming the file and the array, if it is an object (pickled) array or not of integer or real dtype.
    """
    try:
        arr = data[key]
    except ValueError as exc:  # object arrays: "Object arrays cannot be loaded when allow_pickle=False"
        raise DemonstrationError(f"{path}: array '{key}' cannot be read without pickle ({exc})") from None
    if arr.dtype.kind not in "iuf":
        raise DemonstrationError(f"{path}: array '{key}' must hold real numbers, got dtype {arr.dtype}")
    return np.asarray(arr, dtype=float)


def read_demo_csv(path: Path, header_ok, expected: str) -> dict[int, np.ndarray]:
    """Rows of a ``demo,t,...`` CSV file grouped by demo index, after checking header and columns.

    Parameters
    ----------
    path : Path
    header_ok : callable
        ``header_ok(columns) -> bool`` for the split header line.
    expected : str
        The expected header, for the error message.

    Returns
    -------
    demos : dict of int to ndarray of shape (T_i, n_columns)
    """
    try:
        with open(path, encoding="utf-8") as fh:
            header = fh.readline().strip().split(",")
    except UnicodeDecodeError as exc:
        raise DemonstrationError(f"{path}: not a UTF-8 text file ({exc})") from None
    if len(header) < 3 or header[:2] != ["demo", "t"] or not header_ok(header):
        raise DemonstrationError(f"{path}: header must be {expected}, got {header}")
    try:
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise DemonstrationError(f"{path}: unreadable numbers ({exc})") from None
    if table.shape[1] != len(header):
        raise DemonstrationError(f"{path}: rows have {table.shape[1]} columns, header has {len(header)}")
    ids = table[:, 0]
    # int() of 0.3 is 0 (demos would merge or overwrite each other) and int() of NaN raises
    bad = ~np.isfinite(ids) | (ids != np.round(ids))
    if np.any(bad):
        row = int(np.flatnonzero(bad)[0])
        raise DemonstrationError(f"{path}: column 'demo' must hold integer demo ids, got {float(ids[row])!r} in "
                                 f"data row {row + 1} ({int(bad.sum())} row(s) with a non-integer id)")
    return {int(i): table[ids == i] for i in np.unique(ids)}


def load_position_demonstrations(path, *, max_bytes: int | None = MAX_DEMO_BYTES
                                 ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Positions and time stamps of each demonstration in ``path``.

    Parameters
    ----------
    path : path-like
        A regular ``.npz`` or ``.csv`` file.
    max_bytes : int or None
        Largest file (and, for ``.npz``, unpacked arrays) accepted; default
        :data:`seds_opt._io.MAX_DEMO_BYTES` (128 MiB), None for no limit.

    Returns
    -------
    positions : list of ndarray of shape (T_i, d)
    times : list of ndarray of shape (T_i,)

    Raises
    ------
    DemonstrationError
        If the file lacks the arrays or columns described in the module docstring.
    InputFileError
        If ``path`` is missing (``InputFileNotFoundError``), a folder, a device or a FIFO.
    FileTooLargeError
        If it is above ``max_bytes``.
    """
    path = Path(path)
    if path.suffix not in (".npz", ".csv"):
        raise InvalidValueError(f"path must end in .npz or .csv, got {path.name!r}")
    check_input_file(path, what="demonstration file", max_bytes=max_bytes)
    positions, times = [], []
    if path.suffix == ".npz":
        data = open_npz(path, max_bytes)
        i = 0
        while f"pos_{i}" in data:
            if f"t_{i}" not in data:
                raise DemonstrationError(f"{path}: demo {i} has 'pos_{i}' but no 't_{i}'")
            positions.append(npz_numeric_array(path, data, f"pos_{i}"))
            times.append(npz_numeric_array(path, data, f"t_{i}"))
            i += 1
        if not positions:
            raise DemonstrationError(f"{path}: no arrays 'pos_0', 't_0', ... found (got {sorted(data.files)})")
        read = {f"{name}_{k}" for k in range(i) for name in ("pos", "t")}
        check_all_demo_arrays_read(path, data, ("pos", "t"), read, "demos must be numbered pos_0, t_0, pos_1, t_1, "
                                   f"... without gaps (found demos 0..{i - 1})")
    elif path.suffix == ".csv":
        for rows in read_demo_csv(path, lambda h: True, "demo,t,x_0,...,x_(d-1)").values():
            positions.append(rows[:, 2:])
            times.append(rows[:, 1])
    else:
        raise InvalidValueError(f"path must end in .npz or .csv, got {path.name!r}")
    return positions, times
