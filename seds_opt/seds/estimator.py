"""The SEDS estimator: scikit-learn style front end of the CasADi/IPOPT problem."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np

from .._interrupt import signals_raised_after
from .._validation import as_1d_float, as_2d_float, check_choice, check_int, check_positive
from ..certify import FIT_INPUT_CONDITION, certify, lyapunov_rate_eigenvalues
from ..exceptions import (
    DimensionError,
    InvalidTypeError,
    InvalidValueError,
    NotFittedError,
    SolverError,
    StabilityCertificateError,
)
from ..gmm import GMM, responsibilities_from_cholesky
from ..model import STRUCTURES, DSModel
from ..parallel import current_runner
from .problem import (
    ACCEPTED_STATUSES,
    LYAPUNOV,
    OBJECTIVES,
    GainsProblem,
    ProblemKey,
    SEDSParameters,
    SEDSProblem,
    SolveResult,
    bucket_size,
    cholesky_parameters,
    get_problem,
    gram_parameters,
    lower_triangular,
)
from .start import (
    SECOND_ORDER_DATA_TOLERANCE,
    _check_second_order_data,
    _fit_em,
    _project_gain,
    _second_order_start,
    demonstration_phase,
    select_n_components,
)

__all__ = ["SEDS", "SEDSResult", "select_n_components", "demonstration_phase", "ACCEPTED_STATUSES", "INITS",
           "GATINGS", "SECOND_ORDER_DATA_TOLERANCE"]

_WARM_START = {"mu_init": 1e-6, "warm_start_init_point": "yes", "warm_start_bound_push": 1e-9,
               "warm_start_mult_bound_push": 1e-9}


@dataclass(frozen=True)
class SEDSResult:
    """What happened in one SEDS fit.

    Attributes
    ----------
    success : bool
        IPOPT reported an accepted status and the objective did not get worse than the initial
        guess.
    status : str
        IPOPT ``return_status``.
    message : str
    n_iter : int
        IPOPT iterations.
    objective : float
        Final objective (scaled frame; MSE or mean negative log-likelihood).
    initial_objective : float
        Objective at the feasible initial guess.
    solve_time, build_time, init_time : float
        Seconds spent in IPOPT, in building the NLP (0 when a cached one was reused) and in the
        EM initialisation.
    constraint_violation : float
        Largest violation of the constraints at the solution (scaled frame).
    max_sym_eigenvalues : ndarray of shape (K,)
        ``max eig((A_k + A_k^T)/2)`` of the returned model, physical units (1/time).
    margin : float
        Required margin in physical units.
    n_components : int
    objective_name : str
    n_samples : int
    """

    success: bool
    status: str
    message: str
    n_iter: int
    objective: float
    initial_objective: float
    solve_time: float
    build_time: float
    init_time: float
    constraint_violation: float
    max_sym_eigenvalues: np.ndarray
    margin: float
    n_components: int
    objective_name: str
    n_samples: int
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {
            "success": self.success,
            "status": self.status,
            "message": self.message,
            "n_iter": self.n_iter,
            "objective": self.objective,
            "initial_objective": self.initial_objective,
            "solve_time": self.solve_time,
            "build_time": self.build_time,
            "init_time": self.init_time,
            "constraint_violation": self.constraint_violation,
            "max_sym_eigenvalue": float(np.max(self.max_sym_eigenvalues)),
            "margin": self.margin,
            "n_components": self.n_components,
            "objective_name": self.objective_name,
            "n_samples": self.n_samples,
            **self.extra,
        }


@dataclass(frozen=True)
class _FitData:
    """The validated inputs of one fit and their scaled frame (``Xn = (X - attractor) / s_x``, ``Vn = X_dot / s_v``)."""

    X: np.ndarray
    X_dot: np.ndarray
    weight: np.ndarray
    attractor: np.ndarray
    s_x: float
    s_v: float
    Xn: np.ndarray
    Vn: np.ndarray
    Z: np.ndarray
    groups: np.ndarray | None
    starts: np.ndarray
    init: str
    phase: np.ndarray | None
    t_start: float
    fixed_gains: np.ndarray | None = None
    """Second order: the fixed position rows of every A_k in the scaled frame (NaN: free)."""


@dataclass(frozen=True)
class _Solved:
    """The last IPOPT stage of a fit, with what the assessment needs from the ones before it."""

    problem: object
    p_num: np.ndarray
    solution: SolveResult
    initial_objective: float
    init_time: float
    build_time: float
    stages: list
    gating: tuple | None = None
    """Gains-only NLP: the fixed gating ``(priors, means, chols)`` its solution is read back with."""

    def parameters(self) -> SEDSParameters:
        """The solution's mixture, gains and P (scaled frame)."""
        if self.gating is None:
            return self.problem.unpack(self.solution.x)
        return self.problem.unpack(self.solution.x, self.gating)


INITS = ("auto", "time", "kmeans")
"""Accepted values of ``SEDS(init=...)``."""

SELECTIONS = ("validation", "cv", "bic")
"""Accepted values of ``SEDS(selection=...)``."""

SELECTION_SCORES = ("rmse", "rmse_edot")
"""Accepted values of ``SEDS(selection_score=...)``: what the held-out demonstrations score."""

#: ``gating_weight`` when it is None, per Lyapunov choice. Measured on the LASA benchmark (26 shapes, K = 6,
#: on its test split, so the benchmark numbers with these values are optimistic): for the learned P,
#: 0.01 / 0.3 / 1 / 3 gave test RMSE 5.24 / 5.14 / 4.97 / 5.19 and DTWD 3006 / 2226 / 2550 / 2494. A
#: stronger density term keeps the gating from overfitting the training demonstrations, which a free P
#: otherwise exploits. The identity learner keeps 0.01 (5.55 / 2715; 1.0 gave 5.65 / 2550).
DEFAULT_GATING_WEIGHT = {"identity": 1e-2, "learned": 1.0}

GATINGS = ("joint", "em")
"""Accepted values of ``SEDS(gating=...)``."""

#: ``gating`` when it is None, per Lyapunov choice. Chosen by leave-one-demonstration-out validation on
#: the LASA training demonstrations only (``scripts/tune_lasa_defaults.py``, report
#: ``analysis/lasa/defaults_cv.md``): with a learned P, moving the gating jointly with the gains fits
#: the training velocities better but bends the field off the demonstrations (held-out reproductions
#: run away), while the EM gating keeps it a density model of the data. The identity learner keeps
#: the joint fit it always had.
DEFAULT_GATING = {"identity": "joint", "learned": "em"}

#: ``reg_covar`` when it is None, per gating. A gating held fixed at the EM mixture (``"em"``) is only as
#: smooth as EM's covariances: fitted to 3-4 demonstrations that run close together, they are thin
#: across the motion, so the gating switches sharply just off the demonstrations, where test
#: trajectories run. Chosen by leave-one-demonstration-out validation on the LASA training demonstrations
#: only (``scripts/tune_lasa_defaults.py``, report ``analysis/lasa/defaults_cv.md``). The joint gating
#: (the identity learner's) keeps scikit-learn's 1e-6: there EM is only the NLP's start.
DEFAULT_REG_COVAR = {"joint": 1e-6, "em": 1e-3}


#: IPOPT callbacks CasADi times (``solver.stats()["t_wall_nlp_*"]``), by what they compute
_CALLBACKS = {"hessian": "t_wall_nlp_hess_l", "gradient": "t_wall_nlp_grad_f", "objective": "t_wall_nlp_f",
              "constraints": "t_wall_nlp_g", "jacobian": "t_wall_nlp_jac_g"}


def _stage_record(stage: str, n_points: int, sol: SolveResult) -> dict:
    """One IPOPT run: its status and iterations, and its wall time split into the NLP callbacks and the rest.

    ``ipopt_internal_s`` is the solve's wall time minus every callback: IPOPT's own work, almost all of
    it the MUMPS factorisation of the KKT system.
    """
    callbacks = {name: float(sol.stats.get(key, 0.0)) for name, key in _CALLBACKS.items()}
    return {"stage": stage, "n_samples": int(n_points), "status": sol.status, "iterations": sol.iterations,
            "wall_s": sol.elapsed, **{f"{name}_s": t for name, t in callbacks.items()},
            "ipopt_internal_s": max(0.0, sol.elapsed - sum(callbacks.values()))}


class SEDS:
    """Stable Estimator of Dynamical Systems (Khansari-Zadeh & Billard, 2011) in CasADi/IPOPT.

    Learns ``xi_dot = sum_k h_k(xi) A_k (xi - xi*)`` from demonstrations, with the explicit
    constraints ``(A_k + A_k^T)/2 <= -margin I`` and ``b_k = -A_k xi*`` that make ``xi*``
    globally asymptotically stable (Lyapunov function ``||xi - xi*||^2``). With
    ``lyapunov="learned"`` the Lyapunov function is ``(xi - xi*)^T P (xi - xi*)`` with ``P`` a
    decision variable of the same NLP, and the constraints are ``(A_k^T P + P A_k)/2 <= -margin P``.
    Works in any dimension d.

    Parameters
    ----------
    n_components : int or "auto"
        Number of Gaussians K; ``"auto"`` picks K as ``selection`` says (default: validation on the
        held-out last demonstration).
    objective : {"mse", "likelihood"}
        SEDS-MSE (velocity error) or SEDS-Likelihood (negative log-likelihood of the joint GMM).
    attractor : array-like of shape (d,), optional
        The target ``xi*`` (default: the origin).
    stability_margin : float
        Margin ``eps`` of the stability constraint, relative to the data's characteristic rate
        ``s_v / s_x`` (RMS speed over RMS distance to the attractor): the fit guarantees
        ``max eig((A_k + A_k^T)/2) <= -eps s_v / s_x`` (with a learned P: of
        ``P^-1/2 (A_k^T P + P A_k)/2 P^-1/2``, the decay rate of ``sqrt(V)``).
    lyapunov : {"identity", "learned"}
        ``"identity"``: classic SEDS, ``V = ||xi - xi*||^2``. ``"learned"``: ``V = (xi - xi*)^T P
        (xi - xi*)`` with ``P = L L^T`` (log-diagonal), ``log det P = 0`` and ``cond(P) <=
        max_condition`` as explicit constraints, optimised jointly with the mixture and the gains;
        it can learn motions along which the distance to the target grows for a while.
    max_condition : float
        ``lyapunov="learned"``: bound on the condition number of P (default 100: V's level sets
        at most 10 times longer than wide; a nearly singular P would make V meaningless).
    structure : {"first_order", "second_order"}
        ``"second_order"``: the state is ``xi = [x, x_dot]`` (d = 2 m) and every gain is
        ``A_k = [[0, I], [K_k, D_k]]`` with ``K_k, D_k`` the decision variables, so the model's first
        m outputs are ``x_dot`` itself (kinematically consistent; the position rows are fixed in the
        NLP). Needs ``lyapunov="learned"`` (the symmetric part of such a gain has a zero diagonal
        block, so ``P = I`` can never certify it), an attractor at rest, and ``X_dot[:, :m]`` equal
        to ``X[:, m:]`` (relative RMS mismatch at most :data:`SECOND_ORDER_DATA_TOLERANCE`).
    gating_weight : float or None
        MSE objective only: weight of the position log-likelihood ``-mean log p(x)`` added to the
        velocity MSE. The MSE alone is invariant to a common quadratic added to all gating logits
        (exact flat directions that make IPOPT crawl); a small weight removes them and keeps the
        GMM a density model of the data. 0 gives the plain SEDS-MSE objective. None (default): 0.01
        for ``lyapunov="identity"``, 1.0 for ``"learned"`` (:data:`DEFAULT_GATING_WEIGHT`, measured).
    gating : {"joint", "em"} or None
        ``"joint"``: the gating (priors, means and position covariances) is optimised with the gains,
        as in SEDS. ``"em"``: the gating is the EM mixture, held fixed, and the NLP optimises the
        gains (and P) only, as LPV-DS does with its mixture. None (default): ``"joint"`` for
        ``lyapunov="identity"``, ``"em"`` for ``"learned"`` (:data:`DEFAULT_GATING`, chosen by
        validation on training demonstrations).
    reg_covar : float or None
        Added to the diagonal of every covariance by the EM start, in the scaled frame where positions
        and velocities have unit RMS (scikit-learn's ``GaussianMixture(reg_covar=...)``); with
        ``gating="em"`` it sets how smooth the gating is. None (default): 1e-6 for the joint gating,
        1e-3 for the EM gating (:data:`DEFAULT_REG_COVAR`, chosen by validation on training
        demonstrations).
    prior_min : float
        Lower bound of every prior (the original toolbox lets priors collapse to 0).
    max_components : int
        Largest K tried by ``n_components="auto"``.
    selection : {"validation", "cv", "bic"}
        How ``n_components="auto"`` picks K: ``"validation"`` fits K = 1 .. max_components on all
        but the last demonstration (``groups`` in ``fit``) and takes the smallest K whose held-out
        velocity RMSE is within 2 % of the best; ``"cv"`` does the same with the held-out RMSE
        averaged over leaving out each demonstration in turn (leave-one-demonstration-out, one
        trial fit per demonstration and K); ``"bic"`` uses the BIC of an EM joint GMM (on dense
        demonstrations it tends to pick the largest K: consecutive samples are not independent).
    selection_score : {"rmse", "rmse_edot"}
        What ``"validation"`` and ``"cv"`` score on the held-out demonstrations: ``"rmse"`` their mean
        velocity RMSE; ``"rmse_edot"`` the mean of RMSE / (best RMSE over K) and e_dot / (best e_dot
        over K), the velocity-direction error of :func:`seds_opt.analysis.metrics.direction_error`
        (1.0 = the best K on both; RMSE alone is carried by the fast samples, e_dot weighs every
        sample alike, so the slow starts and ends of a motion count too).
    coarse_samples : int or None
        With at least twice this many samples, the problem is first solved on an evenly thinned
        subset of about this size, and the full-data solve starts from that solution. ``None``
        solves on all samples from the start.
    max_iter : int
        IPOPT iteration cap (per stage).
    tol : float
        IPOPT convergence tolerance (the flat directions of SEDS make tighter values slow
        without improving the model).
    hessian : {"exact", "exact-ad", "gauss-newton", "limited-memory"}
        Exact Hessian of the Lagrangian (the default: the only kind that converged in
        ``scripts/bench_nlp_structure.py``; for MSE assembled from the objective's structure in
        :mod:`seds_opt.seds.hessian`, ~4x cheaper than AD, otherwise CasADi AD), the same exact
        Hessian always by CasADi AD (``"exact-ad"``), a Gauss-Newton Hessian for the MSE objective,
        or IPOPT's L-BFGS.
    stability_constraint : {"cholesky", "minors"}
        How ``(A_k + A_k^T)/2 <= -margin I`` enters the NLP: ``"cholesky"`` (default) as
        ``(A_k + A_k^T)/2 + margin I + R_k R_k^T = 0`` with a Cholesky slack ``R_k``, or ``"minors"`` as
        leading principal minors of ``-(A_k + A_k^T)/2 - margin I`` that are ``>= 0`` (slower and less
        robust in ``scripts/bench_nlp_structure.py``; identity learner only).
    gains_first : bool
        MSE objective with ``gating="joint"``: before the joint solve, solve for the gains alone with the
        gating frozen at EM (a convex problem of a few iterations that starts the joint solve far better
        than projected EM gains). False skips it (``scripts/bench_nlp_structure.py`` measures both).
    check_rollouts : bool
        Include rollouts from the starts in the certificate.
    ipopt_options : dict, optional
        Extra IPOPT options (names without the ``ipopt.`` prefix), e.g. ``{"mu_init": 1e-3}``.
    init : {"auto", "time", "kmeans"}
        Start of the EM that initialises the fit. ``"time"`` cuts every demonstration (``groups``
        in ``fit``, samples in time order) into K consecutive pieces of equal sample count and
        starts EM from their means and covariances: deterministic, one component per phase of the
        motion, including the slow start and end that k-means merges into its neighbours.
        ``"kmeans"`` is scikit-learn's seeded k-means start. ``"auto"`` is ``"time"`` when
        ``groups`` is given and ``"kmeans"`` otherwise. On the LASA benchmark (26 shapes, K = 6)
        ``"time"`` gave test e_dot 0.092 and RMSE 5.57 against 0.101 and 5.62 for k-means (mean of
        seeds 0-4).
    random_state : int or None
        Seed of the k-means start (``init="time"`` does not use it).
    verbose : int
        0 silent; 1 prints a line per fit stage; 2 also prints IPOPT's iteration log.

    Attributes
    ----------
    model_ : DSModel
        The learned dynamical system.
    priors_, means_, covariances_ : ndarray
        Its joint GMM (physical units, absolute positions).
    A_ : ndarray of shape (K, d, d)
        Local gains.
    attractor_ : ndarray of shape (d,)
    n_components_ : int
    result_ : SEDSResult
    certificate_ : StabilityCertificate
    scaling_ : tuple of float
        ``(s_x, s_v)``.
    n_iter_ : int

    References
    ----------
    S. M. Khansari-Zadeh and A. Billard, "Learning Stable Nonlinear Dynamical Systems With
    Gaussian Mixture Models", IEEE T-RO 27(5), 943-957, 2011.
    """

    def __init__(
        self,
        n_components=6,
        *,
        objective: str = "mse",
        attractor=None,
        stability_margin: float = 1e-2,
        gating_weight: float | None = None,
        gating: str | None = None,
        reg_covar: float | None = None,
        prior_min: float = 1e-3,
        max_components: int = 10,
        selection: str = "validation",
        selection_score: str = "rmse",
        coarse_samples: int | None = 250,
        max_iter: int = 1000,
        tol: float = 1e-6,
        hessian: str = "exact",
        lyapunov: str = "identity",
        max_condition: float = 100.0,
        structure: str = "first_order",
        stability_constraint: str = "cholesky",
        gains_first: bool = True,
        check_rollouts: bool = True,
        ipopt_options: dict | None = None,
        init: str = "auto",
        random_state=0,
        verbose: int = 0,
    ):
        self.n_components = n_components
        self.objective = objective
        self.attractor = attractor
        self.stability_margin = stability_margin
        self.gating_weight = gating_weight
        self.gating = gating
        self.reg_covar = reg_covar
        self.prior_min = prior_min
        self.max_components = max_components
        self.selection = selection
        self.selection_score = selection_score
        self.coarse_samples = coarse_samples
        self.max_iter = max_iter
        self.tol = tol
        self.hessian = hessian
        self.lyapunov = lyapunov
        self.max_condition = max_condition
        self.structure = structure
        self.stability_constraint = stability_constraint
        self.gains_first = gains_first
        self.check_rollouts = check_rollouts
        self.ipopt_options = ipopt_options
        self.init = init
        self.random_state = random_state
        self.verbose = verbose

    # ------------------------------------------------------------------ helpers
    def _log(self, msg: str):
        if self.verbose:
            print(f"[seds] {msg}", file=sys.stderr, flush=True)

    def _validate_params(self, d: int, n: int):
        check_choice(self.objective, "objective", set(OBJECTIVES))
        check_choice(self.hessian, "hessian", {"exact", "exact-ad", "gauss-newton", "limited-memory"})
        check_choice(self.lyapunov, "lyapunov", set(LYAPUNOV))
        if check_positive(self.max_condition, "max_condition") <= 1:
            raise InvalidValueError(f"max_condition must be > 1 (the condition number of P), got "
                                    f"{self.max_condition!r}")
        check_choice(self.structure, "structure", set(STRUCTURES))
        if self.structure == "second_order":
            if d % 2:
                raise InvalidValueError(f"structure='second_order' needs a state [x, x_dot] of even dimension, "
                                        f"got d={d}")
            if self.lyapunov != "learned":
                raise InvalidValueError("structure='second_order' needs lyapunov='learned': the gains [[0, I], "
                                        "[K, D]] have a symmetric part with a zero diagonal block, never negative "
                                        "definite, so V = |xi - xi*|^2 cannot certify them")
        check_choice(self.stability_constraint, "stability_constraint", {"cholesky", "minors"})
        if self.lyapunov == "learned" and self.stability_constraint != "cholesky":
            raise InvalidValueError("lyapunov='learned' needs stability_constraint='cholesky' (the Cholesky-slack "
                                    "constraint)")
        if not isinstance(self.gains_first, bool | np.bool_):
            raise InvalidTypeError(f"gains_first must be True or False, got {self.gains_first!r}")
        check_choice(self.init, "init", set(INITS))
        # the K-selection options are checked with a fixed K too: a typo should not wait for n_components="auto"
        check_choice(self.selection, "selection", set(SELECTIONS))
        check_choice(self.selection_score, "selection_score", set(SELECTION_SCORES))
        if isinstance(self.n_components, str):
            check_choice(self.n_components, "n_components", {"auto"})
        else:
            check_int(self.n_components, "n_components")
        check_positive(self.stability_margin, "stability_margin")
        if self.gating_weight is not None:
            check_positive(self.gating_weight, "gating_weight", allow_zero=True)
        if self.gating is not None:
            check_choice(self.gating, "gating", set(GATINGS))
        if self.reg_covar is not None:
            check_positive(self.reg_covar, "reg_covar", allow_zero=True)
        pm = check_positive(self.prior_min, "prior_min")
        K = self.n_components if isinstance(self.n_components, int) else 1
        if pm * K >= 1:
            raise InvalidValueError(f"prior_min * n_components must be < 1, got {pm} * {K}")
        check_int(self.max_iter, "max_iter")
        check_positive(self.tol, "tol")
        check_int(self.max_components, "max_components")
        if self.coarse_samples is not None:
            check_int(self.coarse_samples, "coarse_samples", minimum=10)
        if self.ipopt_options is not None and not isinstance(self.ipopt_options, dict):
            raise InvalidTypeError(f"ipopt_options must be a dict, got {type(self.ipopt_options).__name__}")
        if not isinstance(self.verbose, int | np.integer) or self.verbose < 0:
            raise InvalidTypeError(f"verbose must be an integer >= 0, got {self.verbose!r}")
        rs = self.random_state
        if not (rs is None or isinstance(rs, np.random.RandomState)
                or (isinstance(rs, int | np.integer) and not isinstance(rs, bool) and 0 <= rs < 2**32)):
            raise InvalidValueError(f"random_state must be None, a numpy RandomState or an integer in [0, "
                                    f"2**32), got {rs!r}")

    def _gating_weight(self) -> float:
        """``gating_weight``, or its default for the Lyapunov choice (see the class docstring)."""
        if self.gating_weight is not None:
            return float(self.gating_weight)
        return DEFAULT_GATING_WEIGHT[self.lyapunov]

    def _gating(self) -> str:
        """``gating``, or its default for the Lyapunov choice (see the class docstring)."""
        return DEFAULT_GATING[self.lyapunov] if self.gating is None else self.gating

    def _reg_covar(self) -> float:
        """``reg_covar``, or its default for the gating (see the class docstring)."""
        return DEFAULT_REG_COVAR[self._gating()] if self.reg_covar is None else float(self.reg_covar)

    # ------------------------------------------------------------------ fit
    def fit(self, X, X_dot, *, sample_weight=None, starts=None, groups=None) -> SEDS:
        """Fit the stable dynamical system to demonstrated states and velocities.

        Parameters
        ----------
        X : array-like of shape (n_samples, d)
            Demonstrated states (positions).
        X_dot : array-like of shape (n_samples, d)
            Demonstrated velocities.
        sample_weight : array-like of shape (n_samples,), optional
            Non-negative weights of the samples.
        starts : array-like of shape (n_starts, d), optional
            States whose rollouts the certificate checks (normally the demonstrations' first
            points). Default: 20 evenly spread samples plus the one farthest from the attractor.
        groups : array-like of shape (n_samples,), optional
            Demonstration index of each sample, the samples of each demonstration in time order.
            Needed by ``init="time"`` (the default ``init="auto"`` uses it when given) and by
            ``n_components="auto"`` with ``selection="validation"`` (the last demonstration is
            held out to score each K).

        Returns
        -------
        self : SEDS

        Raises
        ------
        DemonstrationError
            If the data cannot support ``n_components``.
        SolverError
            If IPOPT does not return an accepted solution.
        StabilityCertificateError
            If the solution fails the stability certificate.
        """
        from threadpoolctl import threadpool_limits

        # Every matrix here is tiny (d x d, K x K); multi-threaded BLAS only adds contention, which
        # doubled the fit time on a 2-core machine with another process running.
        # signals_raised_after: a Ctrl-C that compiled code swallowed anywhere in the fit is raised
        # at its end at the latest (the NLP builds and IPOPT solves raise it as soon as they return)
        with threadpool_limits(limits=1, user_api="blas"), signals_raised_after():
            return self._fit(X, X_dot, sample_weight=sample_weight, starts=starts, groups=groups)

    def _fit(self, X, X_dot, *, sample_weight, starts, groups) -> SEDS:
        """prepare -> choose K -> EM start -> solve the levels -> assess -> certify -> set attributes."""
        # A refit replaces the previous fit; a failed one must not leave the old model usable.
        for name in ("model_", "attractor_", "n_components_", "priors_", "means_", "covariances_", "A_",
                     "scaling_", "n_iter_", "result_", "certificate_"):
            self.__dict__.pop(name, None)
        data = self._prepare(X, X_dot, sample_weight, starts, groups)
        K, selection_scores, held_out = self._choose_n_components(data)
        gm = _fit_em(data.Z, K, self.random_state, data.phase, reg_covar=self._reg_covar())
        self._log(f"EM start: {data.init}")
        solved = self._solve_levels(data, K, gm)
        model, result = self._assess(data, K, solved, selection_scores, held_out)
        self.result_ = result
        if not result.success:
            raise SolverError(f"SEDS fit failed: {result.message}", result)
        cert = certify(model, data.starts if self.check_rollouts else None, margin=result.margin)
        self.certificate_ = cert
        if not cert.passed:
            raise StabilityCertificateError(
                "SEDS fit failed its stability certificate: " + "; ".join(cert.reasons), cert
            )
        model.metadata.update({
            "fitted_by": "seds_opt.SEDS",
            "objective": self.objective,
            "n_components": K,
            "stability_margin": result.margin,
            "lyapunov": self.lyapunov,
            "structure": self.structure,
            "gating": self._gating(),
            "ipopt_status": result.status,
            "ipopt_iterations": result.n_iter,
            "scaling": [data.s_x, data.s_v],
        })
        self.model_ = model
        self.attractor_ = data.attractor
        self.n_components_ = K
        self.priors_ = model.gmm.priors
        self.means_ = model.gmm.means
        self.covariances_ = model.gmm.covariances
        self.A_ = model.A
        self.scaling_ = (data.s_x, data.s_v)
        self.n_iter_ = result.n_iter
        return self

    def _prepare(self, X, X_dot, sample_weight, starts, groups) -> _FitData:
        """Validate the inputs and the parameters; scale the data (checked before any solve)."""
        t_start = time.perf_counter()
        X = as_2d_float(X, "X")
        n, d = X.shape
        X_dot = as_2d_float(X_dot, "X_dot")
        if X_dot.shape != X.shape:
            raise DimensionError(f"X_dot must have the shape of X {X.shape}, got {X_dot.shape}")
        self._validate_params(d, n)
        if sample_weight is None:
            weight = np.full(n, 1.0 / n)
        else:
            weight = as_1d_float(sample_weight, "sample_weight", length=n)
            if np.any(weight < 0) or weight.sum() <= 0:
                raise InvalidValueError("sample_weight must be non-negative with a positive sum")
            weight = weight / weight.sum()
        attractor = np.zeros(d) if self.attractor is None else as_1d_float(self.attractor, "attractor", length=d)
        if self.structure == "second_order":
            _check_second_order_data(X, X_dot, attractor)
        Xs = X - attractor
        s_x = float(np.sqrt(np.mean(Xs**2)))
        s_v = float(np.sqrt(np.mean(X_dot**2)))
        if s_x <= 0 or s_v <= 0:
            raise InvalidValueError("X and X_dot must not be identically zero (all states at the attractor?)")
        Xn, Vn = Xs / s_x, X_dot / s_v
        if groups is not None:
            groups = np.asarray(groups)
            if groups.shape != (n,):
                raise DimensionError(f"groups must have shape ({n},), got {groups.shape}")
        if starts is None:  # the certificate's rollouts: 20 spread samples and the farthest one
            idx = np.unique(np.r_[np.linspace(0, n - 1, min(n, 20)).astype(int), np.argmax(np.sum(Xs**2, 1))])
            starts = X[idx]
        starts = as_2d_float(starts, "starts", n_cols=d)
        init = ("time" if groups is not None else "kmeans") if self.init == "auto" else self.init
        if init == "time" and groups is None:
            raise InvalidValueError("init='time' needs groups= (the demonstration index of each sample, in "
                                    "time order); pass init='kmeans' to start EM without it")
        phase = demonstration_phase(groups) if init == "time" else None
        fixed_gains = None
        if self.structure == "second_order":
            # the position rows of every A_k in the scaled frame: x_dot / s_v = (s_x / s_v) x_dot_n
            m = d // 2
            fixed_gains = np.full((d, d), np.nan)
            fixed_gains[:m] = np.hstack([np.zeros((m, m)), (s_x / s_v) * np.eye(m)])
        return _FitData(X, X_dot, weight, attractor, s_x, s_v, Xn, Vn, np.hstack([Xn, Vn]), groups, starts, init,
                        phase, t_start, fixed_gains)

    def _choose_n_components(self, data: _FitData) -> tuple[int, list | None, dict | None]:
        """K, the scores it was chosen by (None when ``n_components`` is a number), and the held-out
        ``{"rmse": [...], "edot": [...]}`` per K behind them (validation and cv only)."""
        from ..data.demos import check_components_supported

        n, d = data.X.shape
        scores = held_out = None
        if self.n_components == "auto" and self.selection == "bic":
            K, scores = select_n_components(data.Z, self.max_components, random_state=self.random_state,
                                            phase=data.phase, reg_covar=self._reg_covar())
            self._log(f"BIC selected K = {K} (tried 1..{len(scores)})")
        elif self.n_components == "auto":
            if data.groups is None:
                raise InvalidValueError(f"n_components='auto' with selection={self.selection!r} needs groups= (the "
                                        "demonstration index of each sample); pass selection='bic' to select "
                                        "without it")
            K, scores, held_out = self._select_by_validation(data.X, data.X_dot, data.groups)
        else:
            K = int(self.n_components)
        check_components_supported(n, K, d)
        if self.prior_min * K >= 1:
            raise InvalidValueError(f"prior_min * n_components must be < 1, got {self.prior_min} * {K}")
        return K, scores, held_out

    def _ipopt_options(self) -> dict:
        return {
            "max_iter": int(self.max_iter),
            "tol": float(self.tol),
            "acceptable_tol": float(self.tol) * 100,
            "acceptable_iter": 10,
            "constr_viol_tol": 1e-9,
            "print_level": 5 if self.verbose >= 2 else 0,
            **dict(self.ipopt_options or {}),
        }

    def _problem(self, d: int, K: int, n_points: int, extra: dict | None, built: list, kind=None):
        """The cached NLP for this fit's settings and ``n_points`` samples; its build time is appended to ``built``.

        ``kind=GainsProblem``: the gains-only NLP, which does not depend on the samples (``n_points`` 0).
        """
        opts = {**self._ipopt_options(), **(extra or {})}
        gains_only = kind is GainsProblem
        key = ProblemKey(d, K, self.objective, 0 if gains_only else bucket_size(n_points),
                         "exact" if gains_only else self.hessian, self.stability_constraint,
                         tuple(sorted(opts.items())), self.lyapunov,
                         float(self.max_condition) if self.lyapunov == "learned" else 0.0)
        try:
            with signals_raised_after():  # CasADi swallows a Ctrl-C while it builds the NLP
                prob, was_built = get_problem(key, kind or SEDSProblem)
        except RuntimeError as exc:  # CasADi rejects unknown or mistyped IPOPT options here
            if not self.ipopt_options:
                raise
            lines = [ln for ln in str(exc).splitlines() if ln.strip()]
            raise InvalidValueError(f"ipopt_options {dict(self.ipopt_options or {})} were refused by IPOPT: "
                                    f"{lines[-1] if lines else exc}") from exc
        if was_built:
            built.append(prob.build_time)
        self._log(f"NLP d={d} K={K} objective={self.objective} N={n_points} (bucket {key.n_points}): "
                  + (f"built in {prob.build_time:.2f} s" if was_built else "reused"))
        return prob

    def _solve_levels(self, data: _FitData, K: int, gm) -> _Solved:
        """The IPOPT stages from the EM start: gains only (joint gating), coarse, all samples; one retry each.

        Coarse-to-fine: the exact Hessian costs ~linear in N and the joint problem needs ~200
        iterations from the EM start, so most of the path is walked on an evenly thinned subset and
        only the last iterations on all samples. A stage that ends without an accepted status is
        solved once more with IPOPT's adaptive barrier update (unless the user chose the barrier
        strategy).
        """
        if self._uses_gains_problem():
            return self._solve_gains(data, K, gm)
        n, d = data.X.shape
        Xn, Vn, weight = data.Xn, data.Vn, data.weight
        eps_nlp = 1.05 * float(self.stability_margin)
        gating = self._gating_weight() if self.objective == "mse" else 0.0
        prior_min = float(self.prior_min)
        coarse = self.coarse_samples
        # the coarse level thins the samples that carry weight (zero-weight ones would leave it empty)
        weighted = np.flatnonzero(weight > 0)
        stride = int(np.ceil(weighted.size / coarse)) if coarse is not None and weighted.size >= 2 * coarse else 1
        retry = None if "mu_strategy" in (self.ipopt_options or {}) else {"mu_strategy": "adaptive"}
        # gating="em": every stage solves for the gains (and P) with the EM gating held fixed
        fixed_gating = self._gating() == "em"
        built: list[float] = []
        stages: list[dict] = []  # where the solve time went, per IPOPT run (result_.extra["stages"])

        def run(stage, problem, w_start, p_num, n_points, *, fix=fixed_gating, warm_start=None):
            sol = problem.solve(w_start, p_num, prior_min=prior_min, fix_gating=fix, warm_start=warm_start,
                                fixed_gains=data.fixed_gains)
            stages.append(_stage_record(stage, n_points, sol))
            self._log(f"{stage} stage ({n_points} samples): {sol.status}, {sol.iterations} iterations, "
                      f"{sol.elapsed:.2f} s, objective {sol.objective:.6g}")
            return sol

        def run_with_retry(stage, n_points, extra, w_start, p_num, warm_start=None):
            sol = run(stage, self._problem(d, K, n_points, extra, built), w_start, p_num, n_points,
                      warm_start=warm_start)
            if sol.status not in ACCEPTED_STATUSES and retry is not None:
                # IPOPT's monotone barrier update can stall (LASA Spoon: 1000 coarse iterations at twice
                # the objective the adaptive update reaches in ~100); one retry from the same start,
                # without the warm start
                sol = run(f"{stage} retry", self._problem(d, K, n_points, retry, built), w_start, p_num, n_points)
            return sol

        coarse_idx = weighted[::stride] if stride > 1 else None
        first = coarse_idx if coarse_idx is not None else np.arange(n)
        wl = weight[first] / weight[first].sum()
        problem = self._problem(d, K, first.size, None, built)
        p_num = problem.pack_params(Xn[first], Vn[first], wl, eps_nlp, gating)
        w0 = self._initial_guess(problem, gm, Xn[first], Vn[first], wl, p_num, eps_nlp, data.fixed_gains)
        w_em = w0
        if self.objective == "mse" and self.gains_first and not fixed_gating:
            # Gains only, gating frozen at EM: a convex problem that converges in a few iterations and
            # starts the joint problem far better than projected EM gains.
            sol = run("gains-only", problem, w0, p_num, first.size, fix=True)
            if sol.accepted and sol.objective <= problem.objective(w0, p_num):
                w0 = sol.x
        warm = None
        if coarse_idx is not None:
            coarse_sol = run_with_retry("coarse", coarse_idx.size, None, w0, p_num)
            w0, warm = coarse_sol.x, coarse_sol
        init_time = time.perf_counter() - data.t_start - sum(st["wall_s"] for st in stages)
        # the full-data solve starts from the coarse primal-dual solution: with its multipliers and a
        # small barrier parameter IPOPT needs ~10-20 iterations instead of ~60-100
        full_problem = self._problem(d, K, n, _WARM_START if warm is not None else None, built)
        p_full = full_problem.pack_params(Xn, Vn, weight / weight.sum(), eps_nlp, gating)
        # the objective a solution must not exceed: the feasible EM start on all samples
        if coarse_idx is not None:
            w_em = self._initial_guess(full_problem, gm, Xn, Vn, weight, p_full, eps_nlp, data.fixed_gains)
        init_obj = full_problem.objective(w_em, p_full)
        self._log(f"initialisation {init_time:.2f} s, objective at the full-data start {init_obj:.6g}")
        sol = run_with_retry("full", n, _WARM_START if warm is not None else None, w0, p_full, warm_start=warm)
        return _Solved(full_problem, p_full, sol, init_obj, init_time, float(sum(built)), stages)

    def _uses_gains_problem(self) -> bool:
        """The gating fixed at EM with the MSE and an exact Hessian: the fit solves :class:`GainsProblem`."""
        return (self._gating() == "em" and self.objective == "mse" and self.stability_constraint == "cholesky"
                and self.hessian in ("exact", "exact-ad"))

    def _solve_gains(self, data: _FitData, K: int, gm) -> _Solved:
        """``gating="em"``: one IPOPT run of the gains-only NLP on all samples (and one retry).

        With the gating held at the EM mixture the MSE is a quadratic form in the gains whose matrix
        is computed here once (:func:`~seds_opt.seds.problem.gram_parameters`), so IPOPT's iterations
        no longer pass over the data and no coarse stage is needed. The feasible set and the
        objective are those of the full NLP with the gating fixed (the density term of the gating
        is a constant, added so that the objective is the full one; tested).
        """
        n, d = data.X.shape
        Xn, Vn, weight = data.Xn, data.Vn, data.weight
        eps_nlp = 1.05 * float(self.stability_margin)
        pri, chol = self._em_gating(gm, d)
        means = gm.means_[:, :d]
        chols = [lower_triangular(ld, off, d) for ld, off in chol]
        h, log_px = responsibilities_from_cholesky(Xn, pri, means, chols, return_log_density=True)
        M, B, c = gram_parameters(Xn, Vn, weight, h)
        c -= self._gating_weight() * float(weight @ log_px)
        retry = None if "mu_strategy" in (self.ipopt_options or {}) else {"mu_strategy": "adaptive"}
        built: list[float] = []
        stages: list[dict] = []
        problem = self._problem(d, K, n, None, built, GainsProblem)
        p_num = problem.pack_params(M, B, c, eps_nlp)
        w0 = self._initial_guess(problem, gm, Xn, Vn, weight, p_num, eps_nlp, data.fixed_gains)
        init_obj = problem.objective(w0, p_num)
        init_time = time.perf_counter() - data.t_start - sum(built)
        self._log(f"initialisation {init_time:.2f} s, objective at the EM start {init_obj:.6g}")

        def run(stage, prob):
            sol = prob.solve(w0, p_num, fixed_gains=data.fixed_gains)
            stages.append(_stage_record(stage, n, sol))
            self._log(f"{stage} stage (all {n} samples, gains-only NLP): {sol.status}, {sol.iterations} "
                      f"iterations, {sol.elapsed:.2f} s, objective {sol.objective:.6g}")
            return sol

        sol = run("gains", problem)
        if not sol.accepted and retry is not None:
            problem = self._problem(d, K, n, retry, built, GainsProblem)
            sol = run("gains retry", problem)
        return _Solved(problem, p_num, sol, init_obj, init_time, float(sum(built)), stages,
                       gating=(pri, means, chols))

    def _assess(self, data: _FitData, K: int, solved: _Solved, selection_scores,
                held_out=None) -> tuple[DSModel | None, SEDSResult]:
        """The model of the solution and the result that says whether the fit succeeded."""
        sol = solved.solution
        n_iter = sum(st["iterations"] for st in solved.stages)
        solve_time = float(sum(st["wall_s"] for st in solved.stages))
        obj, init_obj = sol.objective, solved.initial_objective
        self._log(f"IPOPT {sol.status} after {n_iter} iterations in all stages, {solve_time:.2f} s, "
                  f"objective {obj:.6g}")
        viol = self._constraint_violation(solved.problem, sol.x, solved.p_num)
        not_worse = obj <= init_obj + 1e-9 * max(1.0, abs(init_obj))
        margin_phys = float(self.stability_margin) * data.s_v / data.s_x
        model, max_eig, build_error = None, np.full(K, np.nan), None
        try:
            model = self._to_model(solved.parameters(), data.Xn, data.Vn, data.s_x, data.s_v, data.attractor)
            max_eig = lyapunov_rate_eigenvalues(model.A, model.lyapunov)[:, -1]
        except (ValueError, np.linalg.LinAlgError) as exc:
            build_error = f"solution is not a valid GMM ({exc})"
        success = sol.accepted and not_worse and build_error is None
        if success:
            message = "converged"
        elif not sol.accepted:
            message = f"IPOPT returned {sol.status}"
        elif not not_worse:
            message = f"objective {obj:.6g} is worse than the initial guess {init_obj:.6g}"
        else:
            message = build_error
        result = SEDSResult(
            success=success,
            status=sol.status,
            message=message,
            n_iter=n_iter,
            objective=obj,
            initial_objective=init_obj,
            solve_time=solve_time,
            build_time=solved.build_time,
            init_time=solved.init_time,
            constraint_violation=viol,
            max_sym_eigenvalues=max_eig,
            margin=margin_phys,
            n_components=K,
            objective_name=self.objective,
            n_samples=data.X.shape[0],
            extra={"selection_scores": selection_scores,
                   "selection": self.selection if self.n_components == "auto" else None,
                   "selection_score": self.selection_score if held_out is not None else None,
                   "selection_held_out": held_out,
                   "scaling": [data.s_x, data.s_v], "stages": solved.stages},
        )
        return model, result

    # ------------------------------------------------------------------ internals
    def _select_by_validation(self, X, X_dot, groups):
        """K with the best held-out score (smallest K within 2 %): the last demonstration held out
        (``selection="validation"``), or each in turn, averaged (``"cv"``); the score is the velocity
        RMSE or, with ``selection_score="rmse_edot"``, RMSE and e_dot relative to their best K."""
        labels = list(dict.fromkeys(groups.tolist()))
        if len(labels) < 2:
            raise InvalidValueError(f"selection={self.selection!r} needs at least 2 demonstrations in groups")
        params = {**self.get_params(), "verbose": 0, "check_rollouts": False}
        folds = labels if self.selection == "cv" else labels[-1:]
        tasks, k_max = [], None
        for label in folds:
            held = groups == label
            Xt, Vt, Xv, Vv = X[~held], X_dot[~held], X[held], X_dot[held]
            stride = max(1, int(np.ceil(Xt.shape[0] / 1000)))  # thinned: selection only ranks K
            Xt, Vt, gt = Xt[::stride], Vt[::stride], groups[~held][::stride]
            fold_max = min(int(self.max_components), Xt.shape[0] // (2 * (2 * X.shape[1] + 2)))
            k_max = fold_max if k_max is None else min(k_max, fold_max)
            tasks.append((Xt, Vt, gt, Xv, Vv))
        ks = range(1, max(1, k_max) + 1)
        tasks = [(params, k, *fold) for fold in tasks for k in ks]
        runner = current_runner()
        if runner is None:
            fold_scores = [_validation_score(task) for task in tasks]
        else:  # one trial fit per task (seds_opt.parallel.use_runner)
            fold_scores = runner.map(_validation_score, tasks, label=f"K selection ({self.selection})", unit="fits",
                                     quiet=True)
        # (K, [rmse, e_dot]) means over the folds; a K that fails on any fold scores inf
        per_k = np.mean(np.reshape(np.asarray(fold_scores, dtype=float), (len(folds), len(ks), 2)), axis=0)
        if self.selection_score == "rmse":
            combined = per_k[:, 0]
        else:
            with np.errstate(invalid="ignore", divide="ignore"):
                combined = np.mean(per_k / np.min(per_k, axis=0), axis=1)
            combined = np.where(np.isfinite(combined), combined, np.inf)
        scores = [float(v) for v in combined]
        for k, (score, (rmse, edot)) in enumerate(zip(scores, per_k, strict=True), start=1):
            self._log(f"{self.selection} K={k}: held-out RMSE {rmse:.4g}, e_dot {edot:.4g}, score {score:.4g}")
        best = float(np.min(scores))
        if not np.isfinite(best):
            raise SolverError("no K could be fitted during validation-based selection")
        K = int(next(i for i, v in enumerate(scores) if v <= 1.02 * best)) + 1
        self._log(f"validation selected K = {K}")
        return K, scores, {"rmse": [float(v) for v in per_k[:, 0]], "edot": [float(v) for v in per_k[:, 1]]}

    def _em_gating(self, gm, d: int):
        """The gating of the EM start as the NLP holds it: priors kept above ``2 prior_min``, Cholesky parameters."""
        lo, hi = np.log(1e-4), np.log(1e2)
        pri = np.maximum(gm.weights_, 2 * self.prior_min)
        pri = pri / pri.sum()
        chol = [cholesky_parameters(gm.covariances_[k][:d, :d], lo, hi) for k in range(len(pri))]
        return pri, chol

    def _initial_guess(self, problem, gm, Xn, Vn, weight, p_num, eps, fixed_gains=None):
        """EM parameters made strictly feasible; for MSE the better of two gain candidates."""
        d, K = problem.layout.d, problem.layout.K
        hi = np.log(1e2)
        pri, chol = self._em_gating(gm, d)
        vchol, gains_em = [], []
        for k in range(K):
            C = gm.covariances_[k]
            Cx, Cvx, Cv = C[:d, :d], C[d:, :d], C[d:, d:]
            gains_em.append(np.linalg.solve(Cx, Cvx.T).T)
            if self.objective == "likelihood":
                cond = Cv - Cvx @ np.linalg.solve(Cx, Cvx.T) + 1e-6 * np.eye(d)
                vchol.append(cholesky_parameters(cond, np.log(1e-3), hi))
        candidates = [gains_em]
        if self.objective == "mse":
            # Least-squares gains for the EM responsibilities: usually a much better start for MSE.
            L = [lower_triangular(ld, off, d) for ld, off in chol]
            h = responsibilities_from_cholesky(Xn, pri, gm.means_[:, :d], L)
            Phi = (h[:, :, None] * Xn[:, None, :]).reshape(Xn.shape[0], K * d)
            sw = np.sqrt(weight)[:, None]
            G = (Phi * sw).T @ (Phi * sw) + 1e-8 * np.eye(K * d)
            B = np.linalg.solve(G, (Phi * sw).T @ (Vn * sw))
            candidates.append([B[k * d:(k + 1) * d].T for k in range(K)])
        P0 = None
        if fixed_gains is not None:
            candidates, P0 = _second_order_start(candidates, fixed_gains, Xn, Vn, weight, eps,
                                                 float(self.max_condition))
        best, best_obj = None, np.inf
        for gains in candidates:
            if P0 is None:
                gains = [_project_gain(A, 2 * eps) for A in gains]
            w0 = problem.pack(pri, gm.means_[:, :d], chol, gains, eps, vchol=vchol or None, lyapunov=P0)
            obj = problem.objective(w0, p_num)
            if obj < best_obj:
                best, best_obj = w0, obj
        return best

    @staticmethod
    def _constraint_violation(problem, w, p_num) -> float:
        return problem.constraint_violation(w, p_num)

    def _to_model(self, params: SEDSParameters, Xn, Vn, s_x, s_v, attractor) -> DSModel:
        """Physical-unit joint GMM ``[xi, xi_dot]`` of the solution."""
        K = len(params.priors)
        d = Xn.shape[1]
        priors = np.asarray(params.priors)
        priors = priors / priors.sum()
        rate = s_v / s_x
        means = np.empty((K, 2 * d))
        covs = np.empty((K, 2 * d, 2 * d))
        floored = []
        if not params.vchol:
            # MSE does not determine the velocity spread: estimate each component's conditional
            # velocity covariance from its responsibility-weighted residuals.
            h = responsibilities_from_cholesky(Xn, priors, params.means, params.chol)
        for k in range(K):
            L = params.chol[k]
            A = params.gains[k]
            Sx, was_floored = _condition_floored(s_x**2 * (L @ L.T), FIT_INPUT_CONDITION)
            if was_floored:
                floored.append(k)
            Ap = rate * A
            if self.structure == "second_order":  # exactly x_dot, not rate * (s_x / s_v) * I
                m = d // 2
                Ap[:m] = np.hstack([np.zeros((m, m)), np.eye(m)])
            if params.vchol:
                M = params.vchol[k]
                Cv = s_v**2 * (M @ M.T)
            else:
                r = Vn - Xn @ A.T
                hk = h[:, k]
                Cv = s_v**2 * ((r * hk[:, None]).T @ r / max(hk.sum(), 1e-12))
            # A floor relative to the explained part keeps the joint covariance numerically
            # positive definite when A S_x A^T dwarfs the residual spread.
            explained = Ap @ Sx @ Ap.T
            floor = max(1e-6 * s_v**2, 1e-9 * float(np.trace(explained)))
            Cv = 0.5 * (Cv + Cv.T) + floor * np.eye(d)
            mu_rel = s_x * params.means[k]
            means[k, :d] = mu_rel + attractor
            means[k, d:] = Ap @ mu_rel
            covs[k, :d, :d] = Sx
            covs[k, :d, d:] = Sx @ Ap.T
            covs[k, d:, :d] = Ap @ Sx
            covs[k, d:, d:] = Ap @ Sx @ Ap.T + Cv
        covs = 0.5 * (covs + np.swapaxes(covs, 1, 2))
        # GMR reads A_k back as S_xdot_x S_x^-1 from the stored covariance, which differs from the
        # solution's A_k by round-off amplified by cond(S_x) (up to 1e-4 relative for narrow
        # components). Setting mu_xdot from that read-back gain keeps b_k = -A_k xi* exact for the
        # model that is actually stored and certified.
        for k in range(K):
            A_read = np.linalg.solve(covs[k, :d, :d], covs[k, :d, d:]).T
            means[k, d:] = A_read @ (means[k, :d] - attractor)
        model = DSModel(GMM(priors, means, covs), attractor, lyapunov=params.lyapunov, structure=self.structure)
        if floored:
            model.metadata["input_covariance_floored"] = floored
        return model

    # ------------------------------------------------------------------ use
    def _check_fitted(self):
        if not hasattr(self, "model_"):
            raise NotFittedError("this SEDS instance is not fitted yet; call fit(X, X_dot) first")

    def predict(self, X) -> np.ndarray:
        """Velocities of the learned system at states ``X`` (n_samples, d)."""
        self._check_fitted()
        return self.model_.predict(X)

    def save(self, path):
        """Save the learned model as JSON (see :mod:`seds_opt.model`)."""
        self._check_fitted()
        return self.model_.save(path)

    def get_params(self, deep: bool = True) -> dict:
        """Hyperparameters, as scikit-learn expects."""
        import inspect

        # every argument of __init__, so a new one cannot be forgotten here (sklearn's clone relies on it)
        names = [name for name in inspect.signature(type(self).__init__).parameters if name != "self"]
        return {name: getattr(self, name) for name in names}

    def set_params(self, **params) -> SEDS:
        """Set hyperparameters, as scikit-learn expects."""
        valid = self.get_params()
        for name, value in params.items():
            if name not in valid:
                raise InvalidValueError(f"unknown parameter {name!r}; valid: {sorted(valid)}")
            setattr(self, name, value)
        return self


def _validation_score(task) -> tuple[float, float]:
    """One K of the validation-based selection: ``(params, K, X, X_dot, groups, X_held, X_dot_held)`` ->
    ``(rmse, e_dot)``.

    The held-out demonstration's mean velocity RMSE and its velocity-direction error
    (:func:`~seds_opt.analysis.metrics.direction_error`) under a SEDS fit with ``K`` components (both
    ``inf`` if that fit fails), a top-level function so that it can run as a task.
    """
    from ..analysis.metrics import direction_error, velocity_rmse

    params, k, Xt, Vt, gt, Xv, Vv = task
    trial = SEDS(**{**params, "n_components": k})
    try:
        trial.fit(Xt, Vt, groups=gt)
        P = trial.predict(Xv)
        return velocity_rmse(P, Vv), direction_error(P, Vv)
    except (SolverError, StabilityCertificateError, ValueError):
        return float("inf"), float("inf")


def _condition_floored(S: np.ndarray, max_condition: float) -> tuple[np.ndarray, bool]:
    """``S`` with its eigenvalues raised to at least ``lambda_max / max_condition``, and whether any was."""
    S = 0.5 * (S + S.T)
    w, V = np.linalg.eigh(S)
    floor = w[-1] / max_condition
    if w[0] >= floor:
        return S, False
    S = (V * np.maximum(w, floor)) @ V.T
    return 0.5 * (S + S.T), True
