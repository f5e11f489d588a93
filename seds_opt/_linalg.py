"""Small dense linear algebra in numpy, where ``scipy.linalg`` would be the usual choice.

The fit path (EM, certificate) avoids ``scipy.linalg`` because its first import costs ~0.3 s
(``scipy._lib``'s array-API layer imports much of numpy), which was most of the first fit in a
fresh process, i.e. of every ``seds-opt fit``; ``tests/test_linalg.py`` checks these against scipy.
"""

from __future__ import annotations

import numpy as np

__all__ = ["lower_triangular_inverse", "generalized_eigvalsh"]


def lower_triangular_inverse(L: np.ndarray) -> np.ndarray:
    """``inv(L_k)`` for a stack of lower-triangular ``L_k`` by forward substitution.

    Parameters
    ----------
    L : ndarray of shape (K, D, D)
        Lower triangular with a non-zero diagonal (Cholesky factors).

    Returns
    -------
    ndarray of shape (K, D, D)
        Exactly lower triangular, as LAPACK's triangular solve gives it (a general inverse would
        leave round-off above the diagonal).
    """
    K, D, _ = L.shape
    X = np.zeros_like(L)
    eye = np.eye(D)
    for i in range(D):
        X[:, i, :] = (eye[i] - np.einsum("kj,kjc->kc", L[:, i, :i], X[:, :i, :])) / L[:, i, i, None]
    return X


def generalized_eigvalsh(M: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Eigenvalues of ``M_k v = lambda P v`` for symmetric ``M_k`` and positive-definite ``P``.

    Reduced to a standard symmetric problem with ``P = L L^T``: ``eig(L^-1 M_k L^-T)``.

    Parameters
    ----------
    M : ndarray of shape (K, d, d)
    P : ndarray of shape (d, d)

    Returns
    -------
    ndarray of shape (K, d)
        Ascending per ``k``.
    """
    Li = lower_triangular_inverse(np.linalg.cholesky(P)[None])[0]
    S = Li @ M @ Li.T
    return np.linalg.eigvalsh(0.5 * (S + np.swapaxes(S, -1, -2)))
