"""Reading recorded position demonstrations from files, for ``seds-opt fit --demos``.

Formats:

* ``.npz`` with arrays ``pos_0, pos_1, ...`` (each (T_i, d)) and ``t_0, t_1, ...`` (each (T_i,));
* ``.csv`` with a header ``demo,t,x_0,...,x_{d-1}`` and one row per sample.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..exceptions import DemonstrationError

__all__ = ["load_position_demonstrations", "read_demo_csv"]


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
    with open(path) as fh:
        header = fh.readline().strip().split(",")
    if len(header) < 3 or header[:2] != ["demo", "t"] or not header_ok(header):
        raise DemonstrationError(f"{path}: header must be {expected}, got {header}")
    try:
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise DemonstrationError(f"{path}: unreadable numbers ({exc})") from None
    if table.shape[1] != len(header):
        raise DemonstrationError(f"{path}: rows have {table.shape[1]} columns, header has {len(header)}")
    return {int(i): table[table[:, 0] == i] for i in np.unique(table[:, 0])}


def load_position_demonstrations(path) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Positions and time stamps of each demonstration in ``path``.

    Returns
    -------
    positions : list of ndarray of shape (T_i, d)
    times : list of ndarray of shape (T_i,)

    Raises
    ------
    DemonstrationError
        If the file lacks the arrays or columns described in the module docstring.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist")
    positions, times = [], []
    if path.suffix == ".npz":
        try:
            data = np.load(path, allow_pickle=False)
        except Exception as exc:  # numpy raises several types for corrupt archives
            raise DemonstrationError(f"{path}: not a readable .npz file ({exc})") from None
        i = 0
        while f"pos_{i}" in data:
            if f"t_{i}" not in data:
                raise DemonstrationError(f"{path}: demo {i} has 'pos_{i}' but no 't_{i}'")
            positions.append(np.asarray(data[f"pos_{i}"], dtype=float))
            times.append(np.asarray(data[f"t_{i}"], dtype=float))
            i += 1
        if not positions:
            raise DemonstrationError(f"{path}: no arrays 'pos_0', 't_0', ... found (got {sorted(data.files)})")
    elif path.suffix == ".csv":
        for rows in read_demo_csv(path, lambda h: True, "demo,t,x_0,...,x_(d-1)").values():
            positions.append(rows[:, 2:])
            times.append(rows[:, 1])
    else:
        raise ValueError(f"path must end in .npz or .csv, got {path.name!r}")
    return positions, times
