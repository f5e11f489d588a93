"""The learned dynamical system and its file formats.

A :class:`DSModel` is GMR on a joint GMM over ``[xi, xi_dot]`` with a point attractor
``xi*``. For SEDS models every local model is ``A_k (xi - xi*)``; a model imported from
elsewhere (or the unconstrained GMR peer) may carry non-zero ``b_k + A_k xi*`` residuals,
which the stability certificate reports.

A model carries the matrix ``P`` of its Lyapunov function ``V = (xi - xi*)^T P (xi - xi*)``: the
identity for classic SEDS, a learned symmetric positive-definite matrix for ``SEDS(lyapunov="learned")``.

A model has a ``structure``: ``"first_order"`` (any gains) or ``"second_order"``: the state is
``xi = [x, x_dot]`` (d = 2 m) and every gain is ``A_k = [[0, I], [K_k, D_k]]``, so the model's
first m outputs are ``x_dot`` itself (kinematic consistency, ``SEDS(structure="second_order")``).

JSON model format (``format_version`` 2; version-1 files have no ``lyapunov`` and mean ``P = I``;
version 3 adds ``structure`` and is written only for second-order models, so every first-order file
stays readable by earlier versions)::

    {
      "format": "seds_opt.model",
      "format_version": 2,                 # 3 with "structure"
      "n_dims": d,                         # state dimension (GMM dimension is 2 d)
      "n_components": K,
      "attractor": [d floats],
      "priors": [K floats],                # on the simplex
      "means": [[2 d floats] x K],         # [mu_x (absolute), mu_xdot]
      "covariances": [[[2 d floats] x 2 d] x K],   # symmetric positive definite
      "lyapunov": [[d floats] x d],        # P of V, symmetric positive definite
      "structure": "second_order",         # version 3 only ("first_order" when absent)
      "metadata": {...}                    # free-form, JSON values only
    }

Loading validates the format tag, version, every shape, symmetry and positive
definiteness, and raises :class:`~seds_opt.exceptions.ModelFileError` naming the problem.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ._io import MAX_MODEL_BYTES, atomic_write, check_input_file, read_input_bytes, write_text
from ._validation import as_1d_float, as_2d_float
from .exceptions import DimensionError, InvalidTypeError, InvalidValueError, ModelFileError
from .gmm import GMM, gmr_predict, gmr_terms

__all__ = ["DSModel", "load_model", "check_lyapunov_matrix", "FORMAT_NAME", "FORMAT_VERSION", "READ_VERSIONS",
           "STRUCTURES", "STRUCTURE_TOLERANCE"]

FORMAT_NAME = "seds_opt.model"
#: Version written for first-order models (second-order ones need version 3, which adds ``structure``).
FORMAT_VERSION = 2
#: Versions this seds_opt reads (1: no ``lyapunov`` field, P = I; 3: ``structure``).
READ_VERSIONS = (1, 2, 3)
#: Accepted values of ``DSModel(structure=...)`` and ``SEDS(structure=...)``.
STRUCTURES = ("first_order", "second_order")
#: Largest deviation of a second-order model's position rows of ``A_k`` from ``[0, I]`` (and of its
#: attractor's velocity half from 0), relative to the largest gain entry: the stored covariances
#: reproduce the gains to round-off amplified by their condition number, far below this.
STRUCTURE_TOLERANCE = 1e-6
#: Largest state dimension and number of components a model file may declare (checked before reading arrays).
MAX_DIMS = 64
MAX_COMPONENTS = 256


class DSModel:
    """A GMR dynamical system ``xi_dot = f(xi)`` with a point attractor.

    Parameters
    ----------
    gmm : GMM
        Joint mixture over ``[xi, xi_dot]`` of dimension ``2 d``.
    attractor : array-like of shape (d,)
        The target ``xi*``.
    metadata : dict, optional
        JSON-serialisable information (how it was fitted, units, ...).
    lyapunov : array-like of shape (d, d), optional
        ``P`` of the Lyapunov function ``V = (xi - xi*)^T P (xi - xi*)`` the model is certified with;
        symmetric positive definite. Default: the identity (classic SEDS).
    structure : {"first_order", "second_order"}
        ``"second_order"``: ``xi = [x, x_dot]`` and every ``A_k = [[0, I], [K_k, D_k]]``. The gains read
        from the covariances must match that within :data:`STRUCTURE_TOLERANCE` (and the attractor's
        velocity half must be 0); the position rows are then set to exactly ``[0, I]``, so
        :meth:`predict` returns ``x_dot`` as its first m outputs to round-off.

    Raises
    ------
    ValueError
        A structure the gains do not have.
    """

    def __init__(self, gmm: GMM, attractor, metadata: dict | None = None, lyapunov=None, *,
                 structure: str = "first_order"):
        if not isinstance(gmm, GMM):
            raise InvalidTypeError(f"gmm must be a seds_opt.GMM, got {type(gmm).__name__}")
        if gmm.n_features % 2:
            raise DimensionError(f"the GMM must be over [xi, xi_dot] (even dimension), got {gmm.n_features}")
        d = gmm.n_features // 2
        self.gmm = gmm
        self.attractor = as_1d_float(attractor, "attractor", length=d)
        self.attractor.setflags(write=False)
        self.metadata = dict(metadata or {})
        self.lyapunov = np.eye(d) if lyapunov is None else check_lyapunov_matrix(lyapunov, d, "lyapunov")
        self.lyapunov.setflags(write=False)
        if structure not in STRUCTURES:
            raise InvalidValueError(f"structure must be one of {list(STRUCTURES)}, got {structure!r}")
        self.structure = structure
        terms = gmr_terms(gmm, d)
        # the position rows as stored, before a second-order model sets them exactly
        self._position_gain_deviation = _position_gain_deviation(terms.gain) if d % 2 == 0 else float("nan")
        if structure == "second_order":
            terms = _second_order_terms(terms, self.attractor, self._position_gain_deviation)
        for array in terms:
            array.setflags(write=False)
        self._terms = terms

    @property
    def terms(self):
        """The GMR constants every kernel evaluates (:class:`~seds_opt.gmm.GMRTerms`, read-only)."""
        return self._terms

    @property
    def position_gain_deviation(self) -> float:
        """Largest ``|A_k[:m] - [0, I]|`` of the gains stored in the covariances (second-order check), or NaN.

        For a second-order model, the deviation of the position rows read back from the mixture
        before they were set exactly; NaN for a first-order model with an odd dimension.
        """
        return self._position_gain_deviation

    @property
    def n_dims(self) -> int:
        """State dimension d."""
        return self.attractor.shape[0]

    @property
    def lyapunov_is_identity(self) -> bool:
        """Whether the model's Lyapunov function is classic SEDS' ``||xi - xi*||^2`` (``P = I``)."""
        return bool(np.array_equal(self.lyapunov, np.eye(self.n_dims)))

    @property
    def n_components(self) -> int:
        """Number of Gaussian components K."""
        return self.gmm.n_components

    @property
    def A(self) -> np.ndarray:
        """Local gains ``A_k = Sigma_xdot_x Sigma_x^-1``, shape (K, d, d)."""
        return self._terms.gain

    @property
    def b(self) -> np.ndarray:
        """Local offsets ``b_k = mu_xdot - A_k mu_x``, shape (K, d); SEDS needs ``b_k = -A_k xi*``."""
        return self._terms.offset

    def predict(self, X) -> np.ndarray:
        """Velocity ``xi_dot`` at each state.

        Parameters
        ----------
        X : array-like of shape (n_samples, d)

        Returns
        -------
        X_dot : ndarray of shape (n_samples, d)

        Raises
        ------
        InvalidValueError
            If a velocity is beyond the float64 range (states near 1e307 and beyond), naming the
            first such row, instead of returning ``inf``.
        """
        Y = gmr_predict(self._terms, X)
        finite = np.isfinite(Y).all(axis=1)
        if not finite.all():
            row = int(np.flatnonzero(~finite)[0])
            x = np.asarray(X, dtype=float)[row]
            raise InvalidValueError(f"X row {row} (max |x| = {np.max(np.abs(x)):.3g}) is so far from the model's "
                                    "data that its velocity is beyond the float64 range")
        return Y

    __call__ = predict

    def responsibilities(self, X) -> np.ndarray:
        """GMR responsibilities h_k(xi), shape (n_samples, K)."""
        from .gmm import log_responsibilities

        X = as_2d_float(X, "X", n_cols=self.n_dims)
        return np.exp(log_responsibilities(self._terms, X))

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict:
        """The model as a JSON-ready dict (see the module docstring for the format)."""
        second_order = self.structure == "second_order"
        out = {
            "format": FORMAT_NAME,
            # the lowest version that holds the model: first-order files stay readable by older readers
            "format_version": 3 if second_order else FORMAT_VERSION,
            "n_dims": self.n_dims,
            "n_components": self.n_components,
            "attractor": self.attractor.tolist(),
            "priors": self.gmm.priors.tolist(),
            "means": self.gmm.means.tolist(),
            "covariances": self.gmm.covariances.tolist(),
            "lyapunov": self.lyapunov.tolist(),
        }
        if second_order:
            out["structure"] = self.structure
        out["metadata"] = self.metadata
        return out

    def save(self, path) -> Path:
        """Write the model to a JSON file atomically and return its path.

        The file is written to a temporary name in the same folder and renamed over ``path``: a
        reader sees the old model or the new one, never a part, and a failed save leaves the old
        file as it was.
        """
        text = json.dumps(self.to_dict(), indent=1, allow_nan=False)
        return write_text(path, text + "\n", what="model file")

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "model") -> DSModel:
        """Build a model from a dict in the JSON format, validating everything."""
        if not isinstance(data, dict):
            raise ModelFileError(f"{source}: top level must be a JSON object, got {type(data).__name__}")
        if data.get("format") != FORMAT_NAME:
            raise ModelFileError(f"{source}: 'format' must be {FORMAT_NAME!r}, got {data.get('format')!r}")
        _check_json_types(data, source)
        version = data.get("format_version")
        if version not in READ_VERSIONS:
            raise ModelFileError(
                f"{source}: unsupported format_version {version!r}; this seds_opt reads versions "
                f"{', '.join(map(str, READ_VERSIONS))}"
            )
        missing = [k for k in ("n_dims", "n_components", "attractor", "priors", "means", "covariances")
                   if k not in data]
        if missing:
            raise ModelFileError(f"{source}: missing field(s) {missing}")
        d, K = data["n_dims"], data["n_components"]
        if not (type(d) is int and d >= 1 and type(K) is int and K >= 1):  # bool is an int subclass
            raise ModelFileError(f"{source}: n_dims and n_components must be positive integers, got {d!r}, {K!r}")
        _check_model_size(d, K, source, "n_dims", "n_components")
        expected = {"attractor": (d,), "priors": (K,), "means": (K, 2 * d), "covariances": (K, 2 * d, 2 * d)}
        arrays = {}
        for key, shape in expected.items():
            try:
                arr = np.array(data[key], dtype=float)
            except (TypeError, ValueError):
                raise ModelFileError(f"{source}: '{key}' must be a (nested) list of numbers of shape {shape}") from None
            if arr.shape != shape:
                raise ModelFileError(f"{source}: '{key}' must have shape {shape}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ModelFileError(f"{source}: '{key}' holds non-finite values")
            arrays[key] = arr
        metadata = data.get("metadata", {})
        if not isinstance(metadata, dict):
            raise ModelFileError(f"{source}: 'metadata' must be an object, got {type(metadata).__name__}")
        lyapunov = None
        if version >= 2:
            if "lyapunov" not in data:
                raise ModelFileError(f"{source}: missing field(s) ['lyapunov'] (format_version 2)")
            _check_json_numbers(data["lyapunov"], source, "lyapunov", "lyapunov")
            try:
                lyapunov = check_lyapunov_matrix(np.array(data["lyapunov"], dtype=float), d, "'lyapunov'")
            except ValueError as exc:
                raise ModelFileError(f"{source}: {exc}") from None
        elif "lyapunov" in data:
            raise ModelFileError(f"{source}: 'lyapunov' needs format_version 2, the file says 1")
        structure = "first_order"
        if version >= 3:
            structure = data.get("structure")
            if structure not in STRUCTURES:
                raise ModelFileError(f"{source}: 'structure' must be one of {list(STRUCTURES)} (format_version 3), "
                                     f"got {structure!r}")
        elif "structure" in data:
            raise ModelFileError(f"{source}: 'structure' needs format_version 3, the file says {version}")
        try:
            gmm = GMM(arrays["priors"], arrays["means"], arrays["covariances"])
        except ValueError as exc:
            raise ModelFileError(f"{source}: invalid GMM parameters: {exc}") from None
        try:
            return cls(gmm, arrays["attractor"], metadata, lyapunov=lyapunov, structure=structure)
        except ValueError as exc:  # a recorded structure the gains do not have
            raise ModelFileError(f"{source}: {exc}") from None

    def export_mat(self, path) -> Path:
        """Export in the original SEDS toolbox layout (``Priors``, ``Mu``, ``Sigma``) as a ``.mat`` file.

        The toolbox works with data shifted so that the target is the origin, so ``Mu`` holds
        ``[mu_x - xi*; mu_xdot]`` column-wise (2d x K), ``Sigma`` is 2d x 2d x K, ``Priors`` is 1 x K,
        ``xT`` holds the attractor (d x 1) and ``P`` the Lyapunov matrix (d x d).
        """
        from scipy.io import savemat

        mu = self.gmm.means.copy()
        mu[:, : self.n_dims] -= self.attractor
        path = Path(path)
        with atomic_write(path, what=".mat file") as fh:
            savemat(
                fh,
                {
                    "Priors": self.gmm.priors.reshape(1, -1),
                    "Mu": mu.T,
                    "Sigma": np.transpose(self.gmm.covariances, (1, 2, 0)),
                    "xT": self.attractor.reshape(-1, 1),
                    "P": np.asarray(self.lyapunov),
                },
            )
        return path

    @classmethod
    def from_mat(cls, path, attractor=None, *, max_bytes: int | None = MAX_MODEL_BYTES) -> DSModel:
        """Import a model in the original toolbox's layout (``Priors``, ``Mu``, ``Sigma``).

        Parameters
        ----------
        path : path-like
            ``.mat`` file with ``Priors`` (1 x K), ``Mu`` (2d x K), ``Sigma`` (2d x 2d x K) and
            optionally ``xT`` (the target; the toolbox's default is the origin) and ``P`` (the
            Lyapunov matrix, d x d; the toolbox's files have none, which means the identity).
        attractor : array-like of shape (d,), optional
            Overrides ``xT``.
        max_bytes : int or None
            Largest file accepted (default :data:`seds_opt._io.MAX_MODEL_BYTES`, 16 MiB); None for no limit.

        Raises
        ------
        InputFileError
            If ``path`` is missing or not a regular file.
        FileTooLargeError
            If it is larger than ``max_bytes``.
        ModelFileError
            If it is not a valid model: missing or non-numeric variables, wrong shapes, priors not on the
            simplex (the same rule as for JSON models: non-negative, summing to 1 within 1e-8).
        """
        from scipy.io import loadmat

        path = check_input_file(path, what="model file", max_bytes=max_bytes)
        try:
            raw = loadmat(path)
        except Exception as exc:  # scipy raises several types for unreadable files
            raise ModelFileError(f"{path}: not a readable .mat file ({exc})") from None
        for key in ("Priors", "Mu", "Sigma"):
            if key not in raw:
                raise ModelFileError(f"{path}: missing variable {key!r} (need Priors, Mu, Sigma)")
        priors = _mat_numeric(raw, "Priors", path).reshape(-1)
        mu = _mat_numeric(raw, "Mu", path)
        sigma = _mat_numeric(raw, "Sigma", path)
        K = priors.shape[0]
        if sigma.ndim == 2:
            sigma = sigma[:, :, None]
        if mu.ndim != 2 or mu.shape[1] != K or mu.shape[0] % 2 or sigma.shape != (mu.shape[0], mu.shape[0], K):
            raise ModelFileError(
                f"{path}: expected Mu of shape (2d, K) and Sigma of shape (2d, 2d, K) with K={K}, "
                f"got {mu.shape} and {sigma.shape}"
            )
        d = mu.shape[0] // 2
        _check_model_size(d, K, str(path), "Mu rows / 2", "Priors")
        if attractor is None and "xT" in raw:
            xT = _mat_numeric(raw, "xT", path)
            if xT.size != d:
                raise ModelFileError(f"{path}: xT must hold the {d} coordinates of the target (Mu has 2d = {2 * d} "
                                     f"rows), got shape {xT.shape}")
            attractor = xT.reshape(-1)
        elif attractor is None:
            attractor = np.zeros(d)
        attractor = as_1d_float(attractor, "attractor", length=d)
        means = mu.T.copy()
        means[:, :d] += attractor
        lyapunov = None
        if "P" in raw:
            try:
                lyapunov = check_lyapunov_matrix(_mat_numeric(raw, "P", path), d, "variable 'P'")
            except ValueError as exc:
                raise ModelFileError(f"{path}: {exc}") from None
        # no renormalisation: priors that do not sum to 1 are an error here as in a JSON model
        try:
            gmm = GMM(priors, means, np.transpose(sigma, (2, 0, 1)))
        except ValueError as exc:
            raise ModelFileError(f"{path}: invalid GMM parameters: {exc}") from None
        return cls(gmm, attractor, {"source": str(path)}, lyapunov=lyapunov)

    def __repr__(self) -> str:
        return f"DSModel(n_dims={self.n_dims}, n_components={self.n_components}, attractor={self.attractor})"


def _position_gain_deviation(gain: np.ndarray) -> float:
    """``max |A_k[:m] - [0, I]|`` over the components, relative to ``max(1, max |A_k|)``."""
    d = gain.shape[-1]
    m = d // 2
    target = np.hstack([np.zeros((m, m)), np.eye(m)])
    return float(np.max(np.abs(gain[:, :m, :] - target)) / max(1.0, float(np.max(np.abs(gain)))))


def _second_order_terms(terms, attractor: np.ndarray, deviation: float):
    """GMR terms with the position rows set exactly to ``x_dot``, after checking the gains have that structure."""
    d = attractor.shape[0]
    if d % 2:
        raise InvalidValueError(f"structure='second_order' needs a state [x, x_dot] of even dimension, got {d}")
    m = d // 2
    scale = max(1.0, float(np.max(np.abs(terms.gain))))
    if np.max(np.abs(attractor[m:])) > STRUCTURE_TOLERANCE * scale:
        raise InvalidValueError(f"structure='second_order' needs an attractor at rest (its velocity half 0), got "
                                f"{attractor[m:].tolist()}")
    if deviation > STRUCTURE_TOLERANCE:
        raise InvalidValueError(f"structure='second_order' does not match the gains: their position rows differ "
                                f"from [0, I] by {deviation:.3g} (relative; tolerance {STRUCTURE_TOLERANCE:g})")
    gain, offset = terms.gain.copy(), terms.offset.copy()
    gain[:, :m, :] = np.hstack([np.zeros((m, m)), np.eye(m)])
    offset[:, :m] = -attractor[m:]  # b_k = -A_k xi*: the position rows give -x_dot* (= 0, checked above)
    return terms._replace(gain=gain, offset=offset)


def check_lyapunov_matrix(P, d: int, name: str = "lyapunov") -> np.ndarray:
    """``P`` as a float (d, d) array after checking it is symmetric positive definite.

    Symmetry is required to 1e-10 relative to the largest entry (the stored matrix is then made
    exactly symmetric); positive definiteness by a Cholesky factorisation.

    Raises
    ------
    DimensionError
        If ``P`` is not (d, d).
    InvalidValueError
        If it holds non-finite values, is not symmetric or not positive definite (message names ``name``).
    """
    if isinstance(P, np.ndarray) and P.dtype.kind in "bc":
        raise InvalidValueError(f"{name} must hold real numbers, got dtype {P.dtype}")
    P = np.array(P, dtype=float)
    if P.shape != (d, d):
        raise DimensionError(f"{name} must have shape ({d}, {d}), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise InvalidValueError(f"{name} holds non-finite values")
    scale = float(np.max(np.abs(P))) if P.size else 0.0
    asym = float(np.max(np.abs(P - P.T))) if P.size else 0.0
    if asym > 1e-10 * max(scale, 1e-300):
        raise InvalidValueError(f"{name} must be symmetric, got |P - P^T| up to {asym:.3g}")
    P = 0.5 * (P + P.T)
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        raise InvalidValueError(f"{name} must be positive definite, its smallest eigenvalue is "
                                f"{float(np.linalg.eigvalsh(P)[0]):.3g}") from None
    return P


def load_model(path, *, max_bytes: int | None = MAX_MODEL_BYTES) -> DSModel:
    """Load a model saved with :meth:`DSModel.save` (JSON), validating it.

    Parameters
    ----------
    path : path-like
        A regular file (a folder, device or FIFO is refused before it is opened).
    max_bytes : int or None
        Largest file accepted (default :data:`seds_opt._io.MAX_MODEL_BYTES`, 16 MiB); None for no limit.
        The state dimension is limited to :data:`MAX_DIMS` and the number of components to
        :data:`MAX_COMPONENTS`.

    Raises
    ------
    InputFileNotFoundError
        If the file does not exist (also a ``FileNotFoundError``).
    InputFileError
        If the path is not a regular file (also an ``OSError``).
    FileTooLargeError
        If the file is larger than ``max_bytes``.
    ModelFileError
        If the file is not valid JSON or not a valid model.
    """
    data_bytes = read_input_bytes(path, what="model file", max_bytes=max_bytes)
    path = Path(path)
    try:
        text = data_bytes.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelFileError(f"{path}: not a UTF-8 text file, so not JSON ({exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"{path}: not valid JSON ({exc})") from None
    except RecursionError:
        raise ModelFileError(f"{path}: JSON nested too deeply to be a model") from None
    return DSModel.from_dict(data, source=str(path))


def _check_model_size(d: int, K: int, source: str, d_name: str, k_name: str) -> None:
    """Refuse absurd sizes before any array is built (a 50 MB file of numbers would take minutes)."""
    if d > MAX_DIMS:
        raise ModelFileError(f"{source}: {d_name} = {d} is above the limit of {MAX_DIMS} state dimensions")
    if K > MAX_COMPONENTS:
        raise ModelFileError(f"{source}: {k_name} = {K} is above the limit of {MAX_COMPONENTS} components")


def _check_json_types(data, source: str) -> None:
    """JSON-level type checks that ``float()`` conversion would hide: an integer version, numbers (not booleans
    or strings) in the arrays. Only for files that claim the format; :meth:`DSModel.from_dict` reports the rest.
    """
    if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
        return
    version = data.get("format_version")
    if "format_version" in data and type(version) is not int:  # true == 1 and 1.0 == 1, but neither is a version
        raise ModelFileError(f"{source}: unsupported format_version {version!r}; this seds_opt reads versions "
                             f"{', '.join(map(str, READ_VERSIONS))}, integers (got JSON {json.dumps(version)})")
    for key in ("attractor", "priors", "means", "covariances", "lyapunov"):
        if key in data:
            _check_json_numbers(data[key], source, key, key)


def _check_json_numbers(value, source: str, key: str, where: str, max_depth: int = 4) -> None:
    """Raise ModelFileError if a leaf of the nested lists ``value`` is not an int or float (bool excluded).

    Iterative, with the nesting limited to ``max_depth``: deeply nested input is refused with the field
    named instead of a RecursionError.
    """
    stack = [(value, where, 0)]
    while stack:
        item, at, depth = stack.pop()
        if isinstance(item, list):
            if depth >= max_depth:
                raise ModelFileError(f"{source}: '{key}' is nested deeper than {max_depth} levels at {at}")
            stack.extend((x, f"{at}[{i}]", depth + 1) for i, x in reversed(list(enumerate(item))))
        elif isinstance(item, bool) or not isinstance(item, int | float):
            shown = json.dumps(item)
            shown = shown if len(shown) <= 60 else shown[:57] + "..."
            raise ModelFileError(f"{source}: '{key}' must be a (nested) list of numbers, got {shown} at {at}")


def _mat_numeric(raw: dict, key: str, path) -> np.ndarray:
    """Variable ``key`` of a loaded ``.mat`` file as a finite float64 array, naming the file and variable if not."""
    arr = np.asarray(raw[key])
    if arr.dtype.kind not in "iuf":
        if arr.dtype.kind in "US":
            what = f"text {arr.reshape(-1).tolist()!r}"
        elif arr.dtype.kind == "O":
            what = "a cell array"
        elif arr.dtype.kind == "V":
            what = "a struct"
        else:
            what = f"dtype {arr.dtype}"
        raise ModelFileError(f"{path}: variable {key!r} must be a numeric (double) array, got {what}")
    arr = arr.astype(float)
    if not np.all(np.isfinite(arr)):
        raise ModelFileError(f"{path}: variable {key!r} holds non-finite values")
    return arr
