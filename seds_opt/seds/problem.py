"""The SEDS optimisation problem, written symbolically in CasADi and solved by IPOPT.

Everything here works in the *scaled* frame of the estimator: the attractor is the origin,
positions are divided by one scalar ``s_x`` and velocities by one scalar ``s_v``. Scalar
(not per-axis) scaling matters: ``A -> (s_v / s_x) A`` keeps the sign of the symmetric part,
so the stability constraint means the same thing in both frames.

Decision variables, per component k (d = state dimension):

==============  ===================  ==============================================
block           size                 meaning
==============  ===================  ==============================================
``prior``       1                    pi_k, bounded to [prior_min, 1]
``mean``        d                    mu_x^k
``chol_logdiag`` d                   log of the diagonal of L_k, Sigma_x^k = L_k L_k^T
``chol_off``    d(d-1)/2             strict lower triangle of L_k (row-wise)
``gain``        d^2                  A_k itself (row-major)
``slack``       d(d+1)/2             lower-triangular R_k of the stability constraint
``vchol_*``     d + d(d-1)/2         likelihood only: Cholesky factor M_k of the
                                     conditional velocity covariance
==============  ===================  ==============================================

With ``lyapunov="learned"`` one global block follows the components: the Cholesky factor
``L_P`` of the Lyapunov matrix ``P = L_P L_P^T`` (log-diagonal and strict lower part), the log of
a scalar ``t`` and two Cholesky slacks ``T``, ``S`` of the condition-number bound.

Constraints:

* ``sum_k pi_k = 1`` (priors on the simplex; also removes the softmax gauge freedom);
* for every k, **explicitly**, ``(A_k + A_k^T)/2 + eps I + R_k R_k^T = 0`` (lower triangle),
  i.e. ``(A_k + A_k^T)/2 = -(eps I + R_k R_k^T) <= -eps I``. ``A_k`` is a free decision
  variable; the negative-definiteness with margin ``eps`` is a constraint IPOPT must satisfy,
  valid in any dimension and free of eigenvalues or determinants.
* with ``lyapunov="learned"`` instead, for every k, **explicitly**,
  ``(A_k^T P + P A_k)/2 + eps P + R_k R_k^T = 0`` (lower triangle), i.e. ``V = x^T P x`` decays at
  rate at least ``eps`` under every local model; the scale gauge ``log det P = sum log diag L_P = 0``
  (linear); and ``cond(P) <= kappa`` exactly as ``t I <= P <= kappa t I``:
  ``P - t I - T T^T = 0`` and ``kappa t I - P - S S^T = 0``. P is a decision variable optimised
  jointly with the mixture and the gains. With ``P = I`` the constraint is the identity one.
* the attractor condition ``b_k = -A_k xi*`` holds by construction: the local models are
  ``A_k (xi - xi*)`` (``mu_xdot^k := A_k mu_x^k`` in the joint GMM).

The joint covariance implied by the variables is
``[[S_x, S_x A^T], [A S_x, A S_x A^T + M M^T]]``, positive definite for any A, so both
objectives work on a genuine GMM:

* ``"mse"``: ``sum_n w_n ||sum_k h_k(x_n) A_k x_n - xdot_n||^2`` (M_k is not a variable);
* ``"likelihood"``: ``-sum_n w_n log sum_k pi_k N(x_n; mu_k, S_k) N(xdot_n; A_k x_n, M_k M_k^T)``.

Structure (chosen by measurement, see ``scripts/bench_nlp_structure.py`` and the README):
an MX graph of vectorised row operations over the data, data passed as NLP *parameters*
(padded to a bucket size with zero weights) so one solver serves every data set of a
bucket, exact Hessian, MUMPS, no ``expand``. For the MSE objective the exact Hessian is not CasADi's
AD graph (``hessian="exact-ad"``, ~20 000 vector instructions, ~80 % of a fit) but the same matrix
assembled from the objective's structure (:mod:`seds_opt.seds.hessian`) and passed as ``hess_lag``.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .._interrupt import signals_raised_after
from ..exceptions import InvalidValueError
from ..gmm import casadi_log_gaussian, casadi_logsumexp_rows
from .hessian import StructuredHessian

__all__ = ["ProblemKey", "SEDSProblem", "GainsProblem", "get_problem", "bucket_size", "gram_parameters",
           "OBJECTIVES", "LYAPUNOV"]

OBJECTIVES = ("mse", "likelihood")
LYAPUNOV = ("identity", "learned")
GAIN_BOUND = 50.0  # bound on every entry of A_k in the scaled frame
_BUCKET = 256


def bucket_size(n_points: int) -> int:
    """Number of data columns of the NLP that serves ``n_points`` samples."""
    return int(np.ceil(n_points / _BUCKET) * _BUCKET)


@dataclass(frozen=True)
class ProblemKey:
    """What a built NLP depends on; equal keys share one solver."""

    n_dims: int
    n_components: int
    objective: str
    n_points: int
    hessian: str = "exact"
    constraint: str = "cholesky"
    ipopt_options: tuple = ()
    """Sorted ``(name, value)`` pairs passed to IPOPT (without the ``ipopt.`` prefix)."""
    lyapunov: str = "identity"
    max_condition: float = 0.0
    """``lyapunov="learned"``: the bound kappa on cond(P)."""


#: IPOPT statuses a fit accepts
ACCEPTED_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass(frozen=True)
class SolveResult:
    """One IPOPT run: the primal-dual point it ended at and how it got there.

    Attributes
    ----------
    x : ndarray of shape (n_var,)
        Decision vector.
    objective : float
    status : str
        IPOPT ``return_status``.
    iterations : int
    elapsed : float
        Wall time of the solve in seconds.
    lam_x, lam_g : ndarray
        Bound and constraint multipliers (to warm-start the next solve).
    stats : dict
        CasADi's ``solver.stats()`` (callback timings ``t_wall_nlp_*``, counts, ...).
    """

    x: np.ndarray
    objective: float
    status: str
    iterations: int
    elapsed: float
    lam_x: np.ndarray
    lam_g: np.ndarray
    stats: dict

    @property
    def accepted(self) -> bool:
        """IPOPT ended with a status a fit accepts (:data:`ACCEPTED_STATUSES`) and a finite objective."""
        return self.status in ACCEPTED_STATUSES and bool(np.isfinite(self.objective))


@dataclass(frozen=True)
class SEDSParameters:
    """The decision vector read back in the scaled frame (:meth:`SEDSProblem.unpack`).

    Attributes
    ----------
    priors : list of float
    means : list of ndarray of shape (d,)
        Input (position) means.
    chol : list of ndarray of shape (d, d)
        Lower Cholesky factors of the input covariances.
    gains : list of ndarray of shape (d, d)
    vchol : list of ndarray of shape (d, d)
        Likelihood objective: Cholesky factors of the conditional velocity covariances (else empty).
    lyapunov : ndarray of shape (d, d) or None
        Learned P with ``det P = 1`` (None for the identity learner).
    """

    priors: list
    means: list
    chol: list
    gains: list
    vchol: list
    lyapunov: np.ndarray | None


def lower_triangular(logdiag, off, d: int) -> np.ndarray:
    """The lower-triangular factor with ``exp(logdiag)`` on the diagonal and ``off`` below it, row by row."""
    L = np.zeros((d, d))
    pos = 0
    for i in range(d):
        for j in range(i):
            L[i, j] = off[pos]
            pos += 1
        L[i, i] = np.exp(logdiag[i])
    return L


def cholesky_parameters(C: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Log-diagonal (clipped strictly inside ``(lo, hi)``) and strict lower part of the Cholesky factor of ``C``."""
    L = np.linalg.cholesky(0.5 * (C + C.T))
    d = C.shape[0]
    logdiag = np.clip(np.log(np.diag(L)), lo + 1e-3, hi - 1e-3)
    off = np.array([L[i, j] for i in range(d) for j in range(i)])
    return logdiag, off


def _identity_lyapunov_start(w0, lay, kappa: float) -> None:
    """Set the learned-P block of ``w0`` to P = I with strictly feasible condition slacks.

    ``t = 1 / sqrt(kappa)`` puts P = I in the middle (in log scale) of ``t I <= P <= kappa t I``, so
    ``T = sqrt(1 - t) I`` and ``S = sqrt(kappa t - 1) I``. With P = I the gains' stability slack is
    the identity learner's, so the start is feasible for both.
    """
    t = 1.0 / np.sqrt(kappa)
    w0[lay.offsets[("P", "lyap_logdiag")]] = 0.0
    w0[lay.offsets[("P", "lyap_off")]] = 0.0
    w0[lay.offsets[("P", "cond_logt")]] = np.log(t)
    w0[lay.offsets[("P", "cond_lo_logdiag")]] = 0.5 * np.log(1.0 - t)
    w0[lay.offsets[("P", "cond_lo_off")]] = 0.0
    w0[lay.offsets[("P", "cond_hi_logdiag")]] = 0.5 * np.log(kappa * t - 1.0)
    w0[lay.offsets[("P", "cond_hi_off")]] = 0.0


def _lyapunov_start(w0, lay, kappa: float, P: np.ndarray) -> None:
    """Set the learned-P block of ``w0`` to a given ``P`` (det 1, cond < kappa) with strictly feasible slacks.

    ``t = sqrt(lambda_min lambda_max / kappa)`` lies strictly between ``lambda_max / kappa`` and
    ``lambda_min`` (in log scale in the middle), so ``P - t I`` and ``kappa t I - P`` are positive definite.
    """
    d = lay.d
    lam = np.linalg.eigvalsh(P)
    if not lam[-1] < kappa * lam[0]:
        raise InvalidValueError(f"the start's P has condition number {lam[-1] / lam[0]:.4g} >= max_condition {kappa}")
    t = float(np.sqrt(lam[0] * lam[-1] / kappa))
    lo, hi = np.log(1e-6), np.log(kappa)
    w0[lay.offsets[("P", "lyap_logdiag")]], w0[lay.offsets[("P", "lyap_off")]] = cholesky_parameters(
        P, -np.log(kappa), np.log(kappa))
    w0[lay.offsets[("P", "cond_logt")]] = np.log(t)
    w0[lay.offsets[("P", "cond_lo_logdiag")]], w0[lay.offsets[("P", "cond_lo_off")]] = cholesky_parameters(
        P - t * np.eye(d), lo, hi)
    w0[lay.offsets[("P", "cond_hi_logdiag")]], w0[lay.offsets[("P", "cond_hi_off")]] = cholesky_parameters(
        kappa * t * np.eye(d) - P, lo, hi)


def _unpack_lyapunov(w, lay) -> np.ndarray | None:
    """P of a decision vector, normalised to det P = 1 (None without a learned P)."""
    if ("P", "lyap_logdiag") not in lay.offsets:
        return None
    d = lay.d
    L = lower_triangular(w[lay.offsets[("P", "lyap_logdiag")]], w[lay.offsets[("P", "lyap_off")]], d)
    P = L @ L.T
    # the scaled frame's P is the physical one: x_n = x / s_x scales V by 1 / s_x^2 only,
    # and the gauge det P = 1 takes that factor out
    return 0.5 * (P + P.T) / np.linalg.det(P) ** (1.0 / d)


def _n_tri(d: int) -> int:
    return d * (d + 1) // 2


class _Layout:
    """Index bookkeeping of the decision vector."""

    def __init__(self, d: int, K: int, objective: str, constraint: str, lyapunov: str = "identity", *,
                 gains_only: bool = False):
        self.d, self.K = d, K
        self.lyapunov = lyapunov
        # gains_only: the variables of GainsProblem (no gating blocks)
        sizes = [] if gains_only else [
            ("prior", 1),
            ("mean", d),
            ("chol_logdiag", d),
            ("chol_off", d * (d - 1) // 2),
        ]
        sizes.append(("gain", d * d))
        if constraint == "cholesky":
            sizes += [("slack_logdiag", d), ("slack_off", d * (d - 1) // 2)]
        if objective == "likelihood":
            sizes += [("vchol_logdiag", d), ("vchol_off", d * (d - 1) // 2)]
        self.blocks = sizes
        self.per_component = sum(n for _, n in sizes)
        self.n_var = K * self.per_component
        self.offsets = {}
        for k in range(K):
            pos = k * self.per_component
            for name, n in sizes:
                self.offsets[(k, name)] = slice(pos, pos + n)
                pos += n
        if lyapunov == "learned":  # one global block after the components ("P" in place of k)
            pos = self.n_var
            tri_off = d * (d - 1) // 2
            for name, n in (("lyap_logdiag", d), ("lyap_off", tri_off), ("cond_logt", 1),
                            ("cond_lo_logdiag", d), ("cond_lo_off", tri_off),
                            ("cond_hi_logdiag", d), ("cond_hi_off", tri_off)):
                self.offsets[("P", name)] = slice(pos, pos + n)
                pos += n
            self.n_var = pos

    def get(self, vec, k, name):
        return vec[self.offsets[(k, name)]]


def _tri_rows(logdiag, off, d):
    """Lower-triangular factor as row lists from a log-diagonal and the strict lower part."""
    rows, pos = [], 0
    for i in range(d):
        row = []
        for _ in range(i):
            row.append(off[pos])
            pos += 1
        row.append(ca.exp(logdiag[i]))
        rows.append(row)
    return rows


def _rows_to_matrix(rows, sym=ca.MX):
    d = len(rows)
    M = sym.zeros(d, d)
    for i, row in enumerate(rows):
        for j, v in enumerate(row):
            M[i, j] = v
    return M


def _leading_minors(P):
    """Leading principal minors det(P[:j, :j]), j = 1..d, division-free (cofactor expansion).

    With P = -(A + A^T)/2 - eps I, requiring all of them >= 0 keeps P positive semidefinite at
    every generic boundary point, i.e. (A + A^T)/2 <= -eps I, while keeping LICQ at an active
    constraint (a Cholesky-slack equality loses it there: the slack factor becomes singular).
    """
    d = P.shape[0]
    return [ca.det(P[:j, :j]) for j in range(1, d + 1)]


def _n_stability_equalities(d: int, K: int, key) -> int:
    """Equality rows of :func:`_gains_and_stability_constraints` (the leading minors are inequalities)."""
    n = K * _n_tri(d) if key.constraint == "cholesky" else 0
    return n + (1 + 2 * _n_tri(d) if key.lyapunov == "learned" else 0)


def _gains_and_stability_constraints(lay, w, eps, key, sym):
    """The gains ``A_k`` of decision vector ``w`` and the stability constraint rows, in ``sym`` (MX or SX).

    Rows: with ``lyapunov="learned"`` the gauge, then per component the lower triangle of
    ``(A_k^T P + P A_k)/2 + eps P + R_k R_k^T`` (identity: ``(A_k + A_k^T)/2 + eps I + R_k R_k^T``, or
    the leading minors), then the condition bound's two Cholesky-slack rows. The full NLP and the
    gains-only NLP (:class:`GainsProblem`) share them.
    """
    d, K = lay.d, lay.K
    learned = key.lyapunov == "learned"
    P = None
    if learned:
        P_chol = _rows_to_matrix(_tri_rows(w[lay.offsets[("P", "lyap_logdiag")]],
                                           w[lay.offsets[("P", "lyap_off")]], d), sym)
        P = ca.mtimes(P_chol, P_chol.T)
    gains, g = [], []
    for k in range(K):
        A = ca.reshape(lay.get(w, k, "gain"), d, d).T  # row-major storage
        gains.append(A)
        if key.constraint == "cholesky":
            R = _rows_to_matrix(_tri_rows(lay.get(w, k, "slack_logdiag"), lay.get(w, k, "slack_off"), d), sym)
            if learned:
                PA = ca.mtimes(P, A)
                residual = 0.5 * (PA + PA.T) + eps * P + ca.mtimes(R, R.T)
            else:
                residual = 0.5 * (A + A.T) + eps * sym.eye(d) + ca.mtimes(R, R.T)
            g += [residual[i, j] for i in range(d) for j in range(i + 1)]
        else:
            g += _leading_minors(-0.5 * (A + A.T) - eps * sym.eye(d))
    if learned:
        # scale gauge: V and c V certify the same; log det P = 2 sum log diag L_P = 0
        gauge = [ca.sum1(w[lay.offsets[("P", "lyap_logdiag")]])]
        t = ca.exp(w[lay.offsets[("P", "cond_logt")]])
        T = _rows_to_matrix(_tri_rows(w[lay.offsets[("P", "cond_lo_logdiag")]],
                                      w[lay.offsets[("P", "cond_lo_off")]], d), sym)
        S = _rows_to_matrix(_tri_rows(w[lay.offsets[("P", "cond_hi_logdiag")]],
                                      w[lay.offsets[("P", "cond_hi_off")]], d), sym)
        low = P - t * sym.eye(d) - ca.mtimes(T, T.T)  # t I <= P
        high = key.max_condition * t * sym.eye(d) - P - ca.mtimes(S, S.T)  # P <= kappa t I
        cond = [m[i, j] for m in (low, high) for i in range(d) for j in range(i + 1)]
        g = gauge + g + cond
    return gains, g


class SEDSProblem:
    """The symbolic SEDS NLP for one :class:`ProblemKey`, built once, solved many times.

    Parameters
    ----------
    key : ProblemKey
    """

    def __init__(self, key: ProblemKey):
        t0 = time.perf_counter()
        self.key = key
        d, K, N = key.n_dims, key.n_components, key.n_points
        if key.lyapunov not in LYAPUNOV:
            raise InvalidValueError(f"lyapunov must be one of {list(LYAPUNOV)}, got {key.lyapunov!r}")
        learned = key.lyapunov == "learned"
        if learned and key.constraint != "cholesky":
            raise InvalidValueError("lyapunov='learned' needs the Cholesky-slack stability constraint")
        if learned and not key.max_condition > 1:
            raise InvalidValueError(f"max_condition must be > 1, got {key.max_condition!r}")
        self.layout = lay = _Layout(d, K, key.objective, key.constraint, key.lyapunov)
        w = ca.MX.sym("w", lay.n_var)
        X = ca.MX.sym("X", d, N)
        V = ca.MX.sym("V", d, N)
        weight = ca.MX.sym("weight", 1, N)
        eps = ca.MX.sym("eps")
        gating_weight = ca.MX.sym("gating_weight")
        params = ca.vertcat(ca.vec(X), ca.vec(V), ca.vec(weight), eps, gating_weight)

        log_priors, means, chols = [], [], []
        prior_sum = 0
        for k in range(K):
            prior = lay.get(w, k, "prior")
            prior_sum = prior_sum + prior
            log_priors.append(ca.log(prior))
            mu = lay.get(w, k, "mean")
            means.append([mu[i] for i in range(d)])
            chols.append(_tri_rows(lay.get(w, k, "chol_logdiag"), lay.get(w, k, "chol_off"), d))
        gains, g = _gains_and_stability_constraints(lay, w, eps, key, ca.MX)
        g = [prior_sum] + g
        self.n_equalities = 1 + _n_stability_equalities(d, K, key)

        residual = None
        if key.objective == "mse":
            gate_rows = [log_priors[k] + casadi_log_gaussian(X, means[k], chols[k]) for k in range(K)]
            log_px, h = casadi_logsumexp_rows(gate_rows)
            Y = 0
            for k in range(K):
                Y = Y + ca.repmat(h[k], d, 1) * ca.mtimes(gains[k], X)
            err = Y - V
            # The MSE alone is invariant to adding one common quadratic form to every gating
            # logit (a d(d+1)/2 + d dimensional family of exact flat directions); a small
            # weight on the position likelihood -log p(x) breaks that symmetry and keeps the
            # gating a density model of the demonstrations, as SEDS' GMM reading requires.
            gating_term = -gating_weight * ca.sum2(weight * log_px)
            f = ca.sum2(weight * ca.sum1(err * err)) + gating_term
            residual = ca.vec(ca.repmat(ca.sqrt(weight), d, 1) * err)
        else:
            rows = []
            zero = [0] * d
            for k in range(K):
                vchol = _tri_rows(lay.get(w, k, "vchol_logdiag"), lay.get(w, k, "vchol_off"), d)
                resid = V - ca.mtimes(gains[k], X)
                rows.append(
                    log_priors[k]
                    + casadi_log_gaussian(X, means[k], chols[k])
                    + casadi_log_gaussian(resid, zero, vchol)
                )
            lse, _ = casadi_logsumexp_rows(rows)
            f = -ca.sum2(weight * lse)

        self.n_constraints = len(g)
        nlp = {"x": w, "p": params, "f": f, "g": ca.vertcat(*g)}
        self._objective_fn = ca.Function("objective", [w, params], [f])
        self._constraint_fn = ca.Function("constraints", [w, params], [nlp["g"]])
        opts = {"expand": False, "print_time": False, "ipopt.sb": "yes", "ipopt.print_level": 0}
        self._hessian_callback = None
        if key.hessian == "exact" and key.objective == "mse":
            # Exact Hessian assembled from the objective's structure (seds_opt.seds.hessian): the
            # same matrix as the AD Hessian ("exact-ad"), ~10x cheaper to evaluate, which was ~80 %
            # of a fit. The constraints' part is data independent and left to CasADi.
            lam_g = ca.MX.sym("lam_g", len(g))
            g_noeps = ca.substitute(nlp["g"], eps, ca.MX(0))  # eps enters linearly: no curvature
            hess_g = ca.Function("hess_g", [w, lam_g], [ca.hessian(ca.dot(lam_g, g_noeps), w)[0]])
            try:
                hess_g = hess_g.expand()  # SX: ~10 us per call instead of ~50 us
            except RuntimeError:  # the leading-minor constraints use MX det (a linear solve), no SX form
                pass
            self._hessian_callback = StructuredHessian(lay, N, params.numel(), hess_g)
            opts["hess_lag"] = self._hessian_callback
        elif key.hessian == "limited-memory":
            opts["ipopt.hessian_approximation"] = "limited-memory"
        elif key.hessian == "gauss-newton":
            if residual is None:
                raise InvalidValueError("hessian='gauss-newton' needs the least-squares objective 'mse'")
            # Lagrangian Hessian with the objective's Gauss-Newton term 2 J^T J (positive
            # semidefinite, so IPOPT needs no inertia correction for it) and the exact
            # constraint curvature.
            lam_f = ca.MX.sym("lam_f")
            lam_g = ca.MX.sym("lam_g", len(g))
            J = ca.jacobian(residual, w)
            H = (2 * lam_f * ca.mtimes(J.T, J) + lam_f * ca.hessian(gating_term, w)[0]
                 + ca.hessian(ca.dot(lam_g, nlp["g"]), w)[0])
            opts["hess_lag"] = ca.Function("hess_lag", [w, params, lam_f, lam_g], [ca.triu(H)],
                                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        opts.update({f"ipopt.{name}": value for name, value in key.ipopt_options})
        self.solver = ca.nlpsol("seds", "ipopt", nlp, opts)
        self.build_time = time.perf_counter() - t0
        self.lock = threading.Lock()

    # ------------------------------------------------------------------ numbers
    def pack_params(self, X, V, weight, eps, gating_weight=0.0) -> np.ndarray:
        """NLP parameter vector; pads the data to the bucket with zero-weight columns.

        Parameters
        ----------
        X, V : ndarray of shape (n, d)
            Scaled positions and velocities (n <= key.n_points).
        weight : ndarray of shape (n,)
            Sample weights summing to one.
        eps : float
            Stability margin in the scaled frame.
        """
        N, d = self.key.n_points, self.key.n_dims
        n = X.shape[0]
        Xp = np.zeros((d, N))
        Vp = np.zeros((d, N))
        wp = np.zeros(N)
        Xp[:, :n] = X.T
        Vp[:, :n] = V.T
        wp[:n] = weight
        return np.concatenate([Xp.ravel(order="F"), Vp.ravel(order="F"), wp, [eps, gating_weight]])

    def objective(self, w_num, p_num) -> float:
        """Objective value at a numeric decision vector."""
        return float(self._objective_fn(w_num, p_num))

    def constraint_violation(self, w_num, p_num) -> float:
        """Largest absolute violation of the equality constraints at ``w_num``."""
        g = np.asarray(self._constraint_fn(w_num, p_num)).ravel()
        g[0] -= 1.0  # the prior-sum constraint equals 1
        viol = np.abs(g[: self.n_equalities])
        viol = np.r_[viol, np.maximum(0.0, -g[self.n_equalities:])]
        return float(np.max(viol))

    def bounds(self, prior_min: float):
        """Box bounds on the decision variables and bounds on the constraints."""
        lbx, ubx = _variable_bounds(self.layout, self.key.max_condition, prior_min)
        lbg = np.zeros(self.n_constraints)
        ubg = np.zeros(self.n_constraints)
        ubg[self.n_equalities:] = np.inf  # leading principal minors >= 0
        lbg[0] = ubg[0] = 1.0
        return lbx, ubx, lbg, ubg

    def solve(self, w0, p_num, *, prior_min, fix_gating=False, warm_start: SolveResult | None = None,
              fixed_gains: np.ndarray | None = None) -> SolveResult:
        """Run IPOPT from ``w0``.

        Parameters
        ----------
        w0 : ndarray of shape (n_var,)
            Start (clipped to the bounds).
        p_num : ndarray
            From :meth:`pack_params`.
        prior_min : float
            Lower bound of every prior.
        fix_gating : bool
            Hold the gating (priors, means, input covariances) at ``w0``.
        warm_start : SolveResult, optional
            A previous solve whose multipliers start this one.
        fixed_gains : ndarray of shape (d, d), optional
            Entries of every ``A_k`` held at the given value (NaN: free), e.g. the position rows
            ``[0, r I]`` of a second-order model. IPOPT removes fixed variables from the problem.
        """
        lbx, ubx, lbg, ubg = self.bounds(prior_min)
        if fixed_gains is not None:
            _fix_gains(lbx, ubx, self.layout, fixed_gains)
        w0 = np.clip(w0, lbx, ubx)
        if fix_gating:
            # Gating (priors, means, input covariances) held at w0: the problem in the gains alone
            # is a convex quadratic program with convex stability constraints.
            lay = self.layout
            for k in range(lay.K):
                for name in ("prior", "mean", "chol_logdiag", "chol_off"):
                    sl = lay.offsets[(k, name)]
                    lbx[sl] = ubx[sl] = w0[sl]
        # Ctrl-C inside IPOPT ends the solve as NonIpopt_Exception_Thrown; _run_solver raises it instead
        return _run_solver(self, w0, p_num, lbx, ubx, lbg, ubg, warm_start)

    def pack(self, priors, means, chol, gains, eps: float, *, vchol=None, lyapunov=None) -> np.ndarray:
        """A decision vector from a mixture and gains (scaled frame), with its slacks and P set feasibly.

        Parameters
        ----------
        priors : array-like of shape (K,)
        means : array-like of shape (K, d)
            Input (position) means.
        chol : sequence of K ``(logdiag, off)`` pairs
            Cholesky parameters of the input covariances (:func:`cholesky_parameters`).
        gains : sequence of K arrays of shape (d, d)
            Gains with ``(A + A^T)/2 < -eps I`` (the Cholesky slack is set from them).
        eps : float
            The stability margin of :meth:`pack_params`.
        vchol : sequence of K ``(logdiag, off)`` pairs, optional
            Likelihood objective: the conditional velocity covariances.
        lyapunov : ndarray of shape (d, d), optional
            Learned P only: the start's P (det 1, condition number below the bound); the gains must
            then satisfy ``(A^T P + P A)/2 < -eps P``. Default: ``P = I``.

        Returns
        -------
        w : ndarray of shape (n_var,)
            With a learned P: that P (default I), strictly inside its condition bound.
        """
        lay = self.layout
        d = lay.d
        w = np.zeros(lay.n_var)
        for k in range(lay.K):
            if (k, "prior") in lay.offsets:  # (a GainsProblem has no gating variables)
                w[lay.offsets[(k, "prior")]] = priors[k]
                w[lay.offsets[(k, "mean")]] = means[k]
                w[lay.offsets[(k, "chol_logdiag")]], w[lay.offsets[(k, "chol_off")]] = chol[k]
            if (k, "vchol_logdiag") in lay.offsets:
                w[lay.offsets[(k, "vchol_logdiag")]], w[lay.offsets[(k, "vchol_off")]] = vchol[k]
            A = gains[k]
            w[lay.offsets[(k, "gain")]] = A.ravel()  # row-major
            if (k, "slack_logdiag") in lay.offsets:
                if lyapunov is None:
                    rate = -0.5 * (A + A.T) - eps * np.eye(d)
                else:
                    PA = lyapunov @ A
                    rate = -0.5 * (PA + PA.T) - eps * lyapunov
                ld, off = cholesky_parameters(rate, np.log(1e-5), np.log(1e3))
                w[lay.offsets[(k, "slack_logdiag")]] = ld
                w[lay.offsets[(k, "slack_off")]] = off
        if ("P", "lyap_logdiag") in lay.offsets:
            if lyapunov is None:
                _identity_lyapunov_start(w, lay, float(self.key.max_condition))
            else:
                _lyapunov_start(w, lay, float(self.key.max_condition), np.asarray(lyapunov, dtype=float))
        elif lyapunov is not None:
            raise InvalidValueError("lyapunov= needs a problem with lyapunov='learned'")
        return w

    def unpack(self, w) -> SEDSParameters:
        """The mixture, gains and P of a decision vector (scaled frame)."""
        lay = self.layout
        d, K = lay.d, lay.K
        priors, means, chol, gains, vchol = [], [], [], [], []
        for k in range(K):
            priors.append(float(w[lay.offsets[(k, "prior")]][0]))
            means.append(w[lay.offsets[(k, "mean")]].copy())
            chol.append(lower_triangular(w[lay.offsets[(k, "chol_logdiag")]], w[lay.offsets[(k, "chol_off")]], d))
            gains.append(w[lay.offsets[(k, "gain")]].reshape(d, d).copy())
            if (k, "vchol_logdiag") in lay.offsets:
                vchol.append(lower_triangular(w[lay.offsets[(k, "vchol_logdiag")]],
                                              w[lay.offsets[(k, "vchol_off")]], d))
        return SEDSParameters(priors, means, chol, gains, vchol, _unpack_lyapunov(w, lay))


def gram_parameters(Xn, Vn, weight, h) -> tuple[np.ndarray, np.ndarray, float]:
    """The velocity MSE with the gating fixed, as a quadratic form in the gains: ``M``, ``B`` and ``c``.

    With responsibilities ``h`` held fixed the prediction ``sum_k h_nk A_k x_n`` is linear in the
    gains: row ``i`` of every ``A_k`` stacked into ``a_i`` (entry ``k d + j`` is ``A_k[i, j]``) gives
    ``sum_n w_n ||V_n - ...||^2 = sum_i (a_i^T M a_i - 2 B[:, i]^T a_i) + c``.

    Parameters
    ----------
    Xn, Vn : ndarray of shape (n, d)
        Scaled positions (attractor at the origin) and velocities.
    weight : ndarray of shape (n,)
    h : ndarray of shape (n, K)
        Responsibilities of the fixed gating.

    Returns
    -------
    M : ndarray of shape (K d, K d)
        ``Phi^T W Phi`` with ``Phi[n, k d + j] = h_nk x_nj``.
    B : ndarray of shape (K d, d)
        ``Phi^T W V``.
    c : float
        ``sum_n w_n ||V_n||^2``.
    """
    n, d = Xn.shape
    Phi = (h[:, :, None] * Xn[:, None, :]).reshape(n, -1)
    Phi_w = Phi * weight[:, None]
    return Phi_w.T @ Phi, Phi_w.T @ Vn, float(np.sum(weight * np.sum(Vn * Vn, 1)))


class GainsProblem:
    """The SEDS NLP with the gating held fixed, in the gains (and the learned P) alone, built once per key.

    With the gating fixed (``gating="em"``) the MSE is a quadratic form in the gains whose matrix
    (:func:`gram_parameters`) is computed once from the data, so the NLP's size and cost do not
    depend on the number of samples: every IPOPT iteration costs O((K d)^2) instead of a pass over
    the data, and one solve on all samples replaces the coarse-to-fine stages. The stability
    constraints are the full NLP's rows (:func:`_gains_and_stability_constraints`), so the feasible
    set and the optimum are the same as those of :class:`SEDSProblem` solved with ``fix_gating``.
    Small and data free, it is an SX graph with CasADi's exact Hessian.

    Parameters
    ----------
    key : ProblemKey
        ``objective="mse"``, ``constraint="cholesky"``; ``n_points`` is ignored (use 0).
    """

    def __init__(self, key: ProblemKey):
        t0 = time.perf_counter()
        if key.objective != "mse" or key.constraint != "cholesky":
            raise InvalidValueError("the gains-only NLP needs objective='mse' and the Cholesky-slack constraint")
        if key.lyapunov not in LYAPUNOV:
            raise InvalidValueError(f"lyapunov must be one of {list(LYAPUNOV)}, got {key.lyapunov!r}")
        if key.lyapunov == "learned" and not key.max_condition > 1:
            raise InvalidValueError(f"max_condition must be > 1, got {key.max_condition!r}")
        self.key = key
        d, K = key.n_dims, key.n_components
        self.layout = lay = _Layout(d, K, "mse", "cholesky", key.lyapunov, gains_only=True)
        w = ca.SX.sym("w", lay.n_var)
        M = ca.SX.sym("M", K * d, K * d)
        B = ca.SX.sym("B", K * d, d)
        c = ca.SX.sym("c")
        eps = ca.SX.sym("eps")
        params = ca.vertcat(ca.vec(M), ca.vec(B), c, eps)
        gains, g = _gains_and_stability_constraints(lay, w, eps, key, ca.SX)
        f = c
        for i in range(d):
            a_i = ca.vertcat(*[gains[k][i, :].T for k in range(K)])
            f = f + ca.dot(a_i, ca.mtimes(M, a_i)) - 2 * ca.dot(B[:, i], a_i)
        self.n_equalities = _n_stability_equalities(d, K, key)
        self.n_constraints = len(g)
        nlp = {"x": w, "p": params, "f": f, "g": ca.vertcat(*g)}
        self._objective_fn = ca.Function("objective", [w, params], [f])
        self._constraint_fn = ca.Function("constraints", [w, params], [nlp["g"]])
        opts = {"print_time": False, "ipopt.sb": "yes", "ipopt.print_level": 0}
        opts.update({f"ipopt.{name}": value for name, value in key.ipopt_options})
        self.solver = ca.nlpsol("seds_gains", "ipopt", nlp, opts)
        self.build_time = time.perf_counter() - t0
        self.lock = threading.Lock()

    def pack_params(self, M, B, c, eps) -> np.ndarray:
        """NLP parameter vector from :func:`gram_parameters` and the margin (scaled frame)."""
        return np.concatenate([np.asarray(M).ravel(order="F"), np.asarray(B).ravel(order="F"), [c, eps]])

    def objective(self, w_num, p_num) -> float:
        """Objective value at a numeric decision vector."""
        return float(self._objective_fn(w_num, p_num))

    def constraint_violation(self, w_num, p_num) -> float:
        """Largest absolute violation of the stability constraints at ``w_num``."""
        g = np.asarray(self._constraint_fn(w_num, p_num)).ravel()
        return float(np.max(np.abs(g), initial=0.0))

    def bounds(self):
        """Box bounds on the variables (those of :meth:`SEDSProblem.bounds`) and on the constraints."""
        lbx, ubx = _variable_bounds(self.layout, self.key.max_condition, None)
        zeros = np.zeros(self.n_constraints)
        return lbx, ubx, zeros, zeros.copy()

    def solve(self, w0, p_num, *, fixed_gains: np.ndarray | None = None,
              warm_start: SolveResult | None = None) -> SolveResult:
        """Run IPOPT from ``w0`` (clipped to the bounds); ``fixed_gains`` as in :meth:`SEDSProblem.solve`."""
        lbx, ubx, lbg, ubg = self.bounds()
        if fixed_gains is not None:
            _fix_gains(lbx, ubx, self.layout, fixed_gains)
        w0 = np.clip(w0, lbx, ubx)
        return _run_solver(self, w0, p_num, lbx, ubx, lbg, ubg, warm_start)

    #: A decision vector from gains (the gating arguments are ignored: the gating is not a variable here)
    pack = SEDSProblem.pack

    def unpack(self, w, gating) -> SEDSParameters:
        """The fixed gating ``(priors, means, chols)`` with the gains and P of ``w`` (scaled frame)."""
        lay = self.layout
        d = lay.d
        priors, means, chols = gating
        gains = [w[lay.offsets[(k, "gain")]].reshape(d, d).copy() for k in range(lay.K)]
        return SEDSParameters([float(p) for p in priors], [np.array(m, dtype=float) for m in means],
                              [np.array(L, dtype=float) for L in chols], gains, [], _unpack_lyapunov(w, lay))


def _variable_bounds(lay, max_condition: float, prior_min: float | None):
    """Box bounds of every block ``lay`` has (a gains-only layout has no priors, means or input covariances)."""
    lbx = np.full(lay.n_var, -np.inf)
    ubx = np.full(lay.n_var, np.inf)
    for k in range(lay.K):
        if (k, "prior") in lay.offsets:
            lbx[lay.offsets[(k, "prior")]] = prior_min
            ubx[lay.offsets[(k, "prior")]] = 1.0
            lbx[lay.offsets[(k, "mean")]] = -50.0
            ubx[lay.offsets[(k, "mean")]] = 50.0
        # Boxed log-scales: IPOPT never evaluates outside its bounds, so widths cannot
        # underflow/overflow mid-iteration (NaN otherwise; see the reference notes).
        if (k, "slack_logdiag") in lay.offsets:
            # exp(r) > 0 keeps R R^T positive definite, so the constraint Jacobian keeps full
            # rank; the bound only caps how close to the margin the solution may come.
            lbx[lay.offsets[(k, "slack_logdiag")]] = np.log(1e-5)
            ubx[lay.offsets[(k, "slack_logdiag")]] = np.log(1e3)
        for name, low in (("chol_logdiag", 1e-4), ("vchol_logdiag", 1e-3)):
            # the velocity spread of the likelihood objective gets a higher floor (a relative
            # std of 1e-3, like scikit-learn's reg_covar): on noise-free data it otherwise
            # collapses onto the bound and IPOPT stalls
            if (k, name) in lay.offsets:
                lbx[lay.offsets[(k, name)]] = np.log(low)
                ubx[lay.offsets[(k, name)]] = np.log(1e2)
        # Gains are flat directions where a component's responsibility vanishes; unbounded they
        # drift to stiff values (eigenvalues of -3000 seen on LASA Leaf_1) that make the model
        # useless for fixed-step integration. 50 times the data's characteristic rate s_v / s_x
        # leaves every demonstrated motion reachable.
        lbx[lay.offsets[(k, "gain")]] = -GAIN_BOUND
        ubx[lay.offsets[(k, "gain")]] = GAIN_BOUND
    if lay.lyapunov == "learned":
        _lyapunov_bounds(lbx, ubx, lay, max_condition)
    return lbx, ubx


def _fix_gains(lbx, ubx, lay, fixed_gains) -> None:
    """Hold the finite entries of ``fixed_gains`` (row-major, one d x d pattern for every A_k) at their value."""
    fixed = np.asarray(fixed_gains, dtype=float).ravel()
    which = np.flatnonzero(np.isfinite(fixed))
    for k in range(lay.K):
        idx = np.arange(lay.n_var)[lay.offsets[(k, "gain")]][which]
        lbx[idx] = ubx[idx] = fixed[which]


def _lyapunov_bounds(lbx, ubx, lay, kappa: float) -> None:
    """Bounds of the learned-P block: det P = 1 puts the eigenvalues of P in [1/kappa, kappa]."""
    lbx[lay.offsets[("P", "lyap_logdiag")]] = -np.log(kappa)
    ubx[lay.offsets[("P", "lyap_logdiag")]] = np.log(kappa)
    lbx[lay.offsets[("P", "lyap_off")]] = -kappa
    ubx[lay.offsets[("P", "lyap_off")]] = kappa
    lbx[lay.offsets[("P", "cond_logt")]] = -np.log(kappa)  # t <= lambda_min(P) <= 1 <= kappa t
    ubx[lay.offsets[("P", "cond_logt")]] = 0.0
    for name in ("cond_lo_logdiag", "cond_hi_logdiag"):
        lbx[lay.offsets[("P", name)]] = np.log(1e-6)
        ubx[lay.offsets[("P", name)]] = np.log(kappa)


def _run_solver(problem, w0, p_num, lbx, ubx, lbg, ubg, warm_start) -> SolveResult:
    """One IPOPT run of ``problem.solver`` under its lock; Ctrl-C inside IPOPT is raised from here."""
    with problem.lock:  # a casadi solver object is not re-entrant
        t0 = time.perf_counter()
        extra = {} if warm_start is None else {"lam_x0": warm_start.lam_x, "lam_g0": warm_start.lam_g}
        with signals_raised_after():
            sol = problem.solver(x0=w0, p=p_num, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, **extra)
        elapsed = time.perf_counter() - t0
        stats = dict(problem.solver.stats())
    return SolveResult(np.asarray(sol["x"]).ravel(), float(sol["f"]), str(stats.get("return_status", "unknown")),
                       int(stats.get("iter_count", 0)), elapsed, np.asarray(sol["lam_x"]).ravel(),
                       np.asarray(sol["lam_g"]).ravel(), stats)


_CACHE: OrderedDict[tuple, SEDSProblem | GainsProblem] = OrderedDict()
_CACHE_LOCK = threading.Lock()
_CACHE_SIZE = 16


def get_problem(key: ProblemKey, kind: type = SEDSProblem) -> tuple[SEDSProblem | GainsProblem, bool]:
    """The NLP of class ``kind`` (:class:`SEDSProblem` or :class:`GainsProblem`) for ``key``, built on first use.

    Returns
    -------
    problem : SEDSProblem or GainsProblem
    built : bool
        True if this call built it.
    """
    cache_key = (kind.__name__, key)
    with _CACHE_LOCK:
        if cache_key in _CACHE:
            _CACHE.move_to_end(cache_key)
            return _CACHE[cache_key], False
    problem = kind(key)
    with _CACHE_LOCK:
        _CACHE[cache_key] = problem
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return problem, True
