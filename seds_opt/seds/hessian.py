"""Exact Hessian of the SEDS-MSE objective, assembled from its structure.

The automatic (MX forward-over-reverse) Hessian of the MSE objective costs ~20 000 vector
instructions over the samples per evaluation (26 ms at 2048 samples on LASA; ~80 % of a fit, see
``analysis/nlp_structure.md``). The objective has a structure AD does not see:

* per sample n and component k the gating logit ``l_k = log pi_k + log N(x_n; mu_k, L_k L_k^T)``
  depends only on component k's gating parameters ``theta_k``;
* the local prediction ``y_k = A_k x_n`` is linear in ``A_k``;
* the per-sample loss ``phi(l, y) = w_n (||sum_k softmax(l)_k y_k - xdot_n||^2 - gamma lse(l))``
  has only ``K (1 + d)`` inner variables.

So ``H = sum_n J_n^T (d^2 phi_n) J_n + sum_{n,k} (d phi_n / d l_k) d^2 l_k`` with a block-diagonal
inner Jacobian ``J_n``, and every sum over samples is a small matrix product. With
``z = L^-1 (x - mu)`` and ``u = L^-T z``, the logit derivatives are closed form: every column of
``dz/dtheta`` is a fixed column of ``L^-1`` times a per-sample scalar, which turns the sums of
``d^2 l_k`` into products of per-sample coefficient matrices (derivation in the comments of
:meth:`MSEHessianKernel.blocks`). The result is the *exact* Hessian (tests compare it with CasADi's
AD Hessian), evaluated in numpy in ~1-3 ms instead of 26 ms.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["mse_objective_hessian", "MSEHessianKernel", "StructuredHessian"]


def _gating_index(d: int):
    """Per gating parameter (means a, log-diagonal i, strict lower (i, j) row-wise) of ``l_k``.

    ``iq``: the column of L^-1 that the parameter's ``dz/dtheta`` column is a multiple of;
    ``jp``: for log-diagonal and off-diagonal parameters, the column of ``dL`` they touch.
    """
    iq, jp, kind = [], [], []
    for a in range(d):
        iq.append(a), jp.append(0), kind.append("m")
    for i in range(d):
        iq.append(i), jp.append(i), kind.append("s")
    for i in range(d):
        for j in range(i):
            iq.append(i), jp.append(j), kind.append("o")
    return np.array(iq), np.array(jp), np.array(kind)


class MSEHessianKernel:
    """Evaluates the dense objective Hessian blocks for one layout (index bookkeeping done once).

    Parameters
    ----------
    layout : seds_opt.seds.problem._Layout
    """

    def __init__(self, layout):
        self.layout = lay = layout
        d, K = lay.d, lay.K
        self.iq, self.jp, self.kind = _gating_index(d)
        self.n_g = self.iq.size
        self.P, self.Q = 1 + self.n_g, d * d  # per component: prior + gating, gains

        def idx(name):
            return np.array([np.arange(lay.offsets[(k, name)].start, lay.offsets[(k, name)].stop)
                             for k in range(K)])

        self.i_prior, self.i_mean, self.i_logdiag = idx("prior")[:, 0], idx("mean"), idx("chol_logdiag")
        self.i_off, self.i_gain = idx("chol_off"), idx("gain")
        self.tril = np.tril_indices(d, -1)  # row-wise, as the layout stores the strict lower part
        self.diag_s = np.flatnonzero(self.kind == "s")
        self.is_s = (self.kind == "s")[None, :, None].astype(float)
        # the objective depends on the first P + Q entries of every component block
        self.index = np.concatenate([k * lay.per_component + np.arange(self.P + self.Q) for k in range(K)])

    def blocks(self, w, X, V, weight, gating_weight) -> np.ndarray:
        """Hessian restricted to :attr:`index` (rows and columns), shape (K (P+Q), K (P+Q))."""
        d, K = self.layout.d, self.layout.K
        iq, jp, kind, n_g, P, Q = self.iq, self.jp, self.kind, self.n_g, self.P, self.Q
        keep = weight != 0  # padding columns of the bucket contribute nothing
        # Samples on the last axis throughout: numpy's elementwise loops are only fast when the
        # innermost dimension is long (samples-first arrays with inner size K or d ran ~10x slower).
        X, V, om = X[keep].T, V[keep].T, weight[keep]      # (d, N), (d, N), (N,)
        N = X.shape[1]
        gam = float(gating_weight)
        pri = w[self.i_prior]
        mus = w[self.i_mean]
        s = w[self.i_logdiag]
        es = np.exp(s)                                      # (K, d)
        Ls = np.zeros((K, d, d))
        Ls[:, np.arange(d), np.arange(d)] = es
        Ls[:, self.tril[0], self.tril[1]] = w[self.i_off]
        As = w[self.i_gain].reshape(K, d, d)                # row-major storage
        Linv = np.linalg.inv(Ls)                            # (K, d, d), lower triangular
        LinvT = np.swapaxes(Linv, 1, 2)
        Sinv = LinvT @ Linv                                 # L^-T L^-1 = Sigma^-1

        Z = Linv @ (X[None] - mus[:, :, None])              # (K, d, N): z = L^-1 (x - mu)
        U = LinvT @ Z                                       # u = L^-T z
        logits = (np.log(pri) - np.sum(s, 1))[:, None] - 0.5 * np.sum(Z * Z, 1)
        logits -= logits.max(0)
        h = np.exp(logits)
        h /= h.sum(0)                                       # (K, N) responsibilities
        # Responsibilities far from a component underflow towards subnormal numbers, and products
        # of them (h_i h_j, ...) run on the CPU's slow subnormal path (3x slower kernel on LASA).
        # Below 1e-100 a term is invisible next to the O(1) ones in double precision: exact zero.
        h[h < 1e-100] = 0.0

        # dz/dtheta column q = -L^-1[:, iq_q] * c_q with c = 1 (mean), e^{s_i} z_i (log-diagonal),
        # z_j (off-diagonal (i, j)); dl/dtheta = u[iq] * c - [log-diagonal]; the bilinear term
        # 2 u^T dL dz has coefficients cc = e^{s_i} u_i (log-diagonal) and u_i (off-diagonal).
        c = np.empty((K, n_g, N))
        cc = np.zeros((K, n_g, N))
        for q in range(n_g):
            i = iq[q]
            if kind[q] == "m":
                c[:, q] = 1.0
            elif kind[q] == "s":
                c[:, q] = es[:, i, None] * Z[:, i]
                cc[:, q] = es[:, i, None] * U[:, i]
            else:
                c[:, q] = Z[:, jp[q]]
                cc[:, q] = U[:, i]
        G = np.empty((K, P, N))                             # dl_k / dtheta_k
        G[:, 0] = (1.0 / pri)[:, None]
        G[:, 1:] = U[:, iq] * c - self.is_s

        # Inner derivatives of phi_n = w_n (||sum_k h_k y_k - v||^2 - gamma lse(l)) with respect to
        # the logits l and the local predictions y_k = A_k x.
        Y = As @ X[None]                                    # (K, d, N)
        ybar = np.sum(h[:, None] * Y, 0)
        r = ybar - V
        D = Y - ybar[None]                                  # delta_k = y_k - ybar
        dr = np.sum(D * r[None], 1)                         # (K, N)
        hh = h[:, None] * h[None]
        # d^2 phi / dl_i dl_j = w (h_i h_j (2 delta_i.delta_j - 2 dr_i - 2 dr_j + gamma)
        #                         + [i = j] h_i (2 dr_i - gamma))
        inner = gam - 2 * (dr[:, None] + dr[None])
        for a in range(d):
            inner += 2 * D[:, None, a] * D[None, :, a]
        M_ll = hh * inner
        M_ll[np.arange(K), np.arange(K)] += h * (2 * dr - gam)
        M_ll *= om
        g_l = om * h * (2 * dr - gam)                       # d phi / dl_k

        B = np.zeros((K, P + Q, K, P + Q))
        # gains x gains: 2 w h_i h_j (I_d kron x x^T)
        XX = (X[:, None] * X[None]).reshape(Q, N)
        S_aa = ((2 * om * hh).reshape(K * K, N) @ XX.T).reshape(K, K, d, d)
        for rr in range(d):
            B[:, P + rr * d: P + (rr + 1) * d, :, P + rr * d: P + (rr + 1) * d] = np.swapaxes(S_aa, 1, 2)
        # gating x gating: G_i^T M_ll[i, j] G_j, one component row at a time (cache-sized temporaries)
        for i in range(K):
            B[i, :P, :, :P] = (G[i] @ (M_ll[i][:, None] * G).reshape(K * P, N).T).reshape(P, K, P)
        # gating x gains, from d^2 phi / dl_i dy_j = 2 w (h_i [i = j] r + h_i h_j (delta_i - r)):
        Gh = (2 * om * h)[:, None] * G                      # (K, P, N)
        RX = (r[:, None] * X[None]).reshape(Q, N)           # r_r x_c
        diag_la = Gh @ RX.T                                 # (K, P, Q)
        Lf = (Gh[:, :, None] * (D - r[None])[:, None]).reshape(K * P * d, N)
        Rf = (h[:, None] * X[None]).reshape(K * d, N)
        off_la = (Lf @ Rf.T).reshape(K, P, d, K, d)         # (i, p, r, j, c)
        B[:, :P, :, P:] = np.transpose(off_la, (0, 1, 3, 2, 4)).reshape(K, P, K, Q)
        B[np.arange(K), :P, np.arange(K), P:] += diag_la
        B[:, P:, :, :P] = np.transpose(B[:, :P, :, P:], (2, 3, 0, 1))

        # Curvature of the logits, sum_n g_l d^2 l_k, with
        # d^2 l = -dz^T dz + u^T d^2L z + 2 u^T dL dz  (from L dz = -dmu - dL z, differentiated again).
        cT = np.swapaxes(c, 1, 2)
        Hl = -((g_l[:, None] * c) @ cT) * Sinv[:, iq][:, :, iq]
        T2 = -((g_l[:, None] * cc) @ cT) * Linv[:, jp][:, :, iq]
        Hl += T2 + np.swapaxes(T2, 1, 2)
        ds = iq[self.diag_s]
        Hl[:, self.diag_s, self.diag_s] += np.sum(g_l[:, None] * es[:, ds, None] * U[:, ds] * Z[:, ds], 2)
        ar = np.arange(K)
        B[ar, 1:P, ar, 1:P] += Hl
        B[ar, 0, ar, 0] -= np.sum(g_l, 1) / pri ** 2
        return B.reshape(K * (P + Q), K * (P + Q))


def mse_objective_hessian(layout, w, X, V, weight, gating_weight) -> np.ndarray:
    """Dense Hessian of the SEDS-MSE objective (velocity MSE plus ``gating_weight * -log p(x)``).

    Parameters
    ----------
    layout : seds_opt.seds.problem._Layout
    w : ndarray of shape (n_var,)
    X, V : ndarray of shape (N, d)
        Scaled positions and velocities.
    weight : ndarray of shape (N,)
    gating_weight : float

    Returns
    -------
    H : ndarray of shape (n_var, n_var)
        Symmetric; zero outside the gating and gain blocks.
    """
    kernel = MSEHessianKernel(layout)
    H = np.zeros((layout.n_var, layout.n_var))
    H[np.ix_(kernel.index, kernel.index)] = kernel.blocks(np.asarray(w, float), X, V, weight, gating_weight)
    return H


class StructuredHessian(ca.Callback):
    """``hess_lag`` for IPOPT: ``lam_f`` times the objective Hessian plus the constraints' part.

    Parameters
    ----------
    layout : seds_opt.seds.problem._Layout
    n_points : int
        Data columns of the NLP (the bucket size).
    n_params : int
        Length of the NLP parameter vector ``[vec(X), vec(V), weight, eps, gating_weight]``.
    constraint_hessian : casadi.Function
        ``(w, lam_g) -> Hessian of lam_g^T g`` (data independent; small, evaluated by CasADi).
    """

    def __init__(self, layout, n_points: int, n_params: int, constraint_hessian: ca.Function):
        ca.Callback.__init__(self)
        self.layout, self.N, self.n_params = layout, n_points, n_params
        self.kernel = kernel = MSEHessianKernel(layout)
        self.n_g = constraint_hessian.size1_in(1)
        self.hess_g = constraint_hessian
        n = layout.n_var
        pattern = np.zeros((n, n), dtype=bool)
        pattern[np.ix_(kernel.index, kernel.index)] = True
        sp_g = constraint_hessian.sparsity_out(0)
        g_rows, g_cols = np.array(sp_g.row(), dtype=int), np.array(sp_g.get_col(), dtype=int)
        pattern[g_rows, g_cols] = True
        pattern = np.triu(pattern | pattern.T)
        cols, rows = np.nonzero(pattern.T)  # column-major (CCS) order of the nonzeros
        self.sparsity = ca.Sparsity.triplet(n, n, rows.tolist(), cols.tolist())
        position = -np.ones((n, n), dtype=int)
        position[rows, cols] = np.arange(rows.size)
        # where each output nonzero comes from: the objective block matrix (flat index) ...
        local = -np.ones(n, dtype=int)
        local[kernel.index] = np.arange(kernel.index.size)
        on_block = (local[rows] >= 0) & (local[cols] >= 0)
        self.out_obj = np.flatnonzero(on_block)
        self.src_obj = local[rows[on_block]] * kernel.index.size + local[cols[on_block]]
        # ... and the upper-triangle nonzeros of the constraint Hessian
        upper = g_rows <= g_cols
        self.g_select = np.flatnonzero(upper)
        self.out_g = position[g_rows[upper], g_cols[upper]]
        self.construct("hess_lag", {})

    def get_n_in(self):
        return 4

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ("x", "p", "lam_f", "lam_g")[i]

    def get_name_out(self, i):
        return "triu_hess_gamma_x_x"

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense((self.layout.n_var, self.n_params, 1, self.n_g)[i], 1)

    def get_sparsity_out(self, i):
        return self.sparsity

    def has_eval_buffer(self):
        # raw buffers instead of DM arguments: converting the parameter vector to numpy and the
        # result back to a DM cost ~0.3 ms per call through SWIG, half the 256-sample kernel
        return True

    def eval_buffer(self, arg, res):
        d, N = self.layout.d, self.N
        w = np.frombuffer(arg[0], dtype=float)
        p = np.frombuffer(arg[1], dtype=float)
        # CasADi may pass a null buffer for an all-zero input
        lam_f = 0.0 if arg[2] is None else float(np.frombuffer(arg[2], dtype=float)[0])
        lam_g = np.zeros(self.n_g) if arg[3] is None else np.frombuffer(arg[3], dtype=float)
        X = p[: d * N].reshape(N, d)  # column-major vec of the (d, N) data block
        V = p[d * N: 2 * d * N].reshape(N, d)
        weight = p[2 * d * N: 2 * d * N + N]
        out = np.frombuffer(res[0], dtype=float)
        out[:] = 0.0
        out[self.out_obj] = lam_f * self.kernel.blocks(w, X, V, weight, p[-1]).ravel()[self.src_obj]
        hg = np.asarray(self.hess_g(w, lam_g).nonzeros())
        out[self.out_g] += hg[self.g_select]
        return 0
