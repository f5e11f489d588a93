"""Compiled twins (numba) of the Katana loop's per-frame numpy code.

Why compiled: on the search window's few dozen pixels every numpy call costs its dispatch
(a few µs) rather than its arithmetic, and the detector makes ~150 of them a frame; one compiled
call does the same steps in tens of µs. Each kernel here is the twin of a numpy reference kept in
the module that uses it, selected by ``implementation="numpy"`` (``DetectorConfig``, ``ArmConfig``,
``CameraConfig``, ``TrackerConfig``), and the tests check the two agree: the detector's search
(``BallDetector._search``), the tracker's step (``BallTracker.update``), the arm's control period
(``KatanaArm.command``), the learned model's field (``gmm.gmr_single_state``), the camera's
compositing with its static layer, depth conversion and sensor reading (``Camera.render_buffer``,
``true_depth``, ``apply_sensor_model``), and the Katana loop's self-filter and occlusion test
(``experiments``).

Imported only by :mod:`seds_opt.sim` (numba is part of the ``sim`` extra), and compiled once per
machine: ``cache=True`` keeps the machine code next to this file.
"""

from __future__ import annotations

import math

import numpy as np

try:
    from numba import njit
except ModuleNotFoundError as exc:  # the sim extra installs it; the numpy references need nothing more
    raise ModuleNotFoundError("the Katana loop's compiled kernels (implementation='compiled', the default of "
                              "DetectorConfig, ArmConfig, CameraConfig and TrackerConfig) need numba: pip install "
                              "'seds-opt[sim]', or give implementation='numpy'", name="numba") from exc

from ..gmm import single_state_arrays
from . import robot as _robot

# the order of the float parameters of ``search_window`` (``DetectorConfig`` fields, see there)
SEARCH_PARAMETERS = ("ball_radius", "depth_jump", "jump_sigmas", "noise_floor", "noise_std_at_1m", "noise_exponent",
                     "min_fill", "min_iou", "fit_rms_sigmas", "fit_rms_floor")


_EPS = 2.220446049250313e-16  # float64's machine epsilon


@njit(cache=True)
def _noise_std(z, floor, at_1m, exponent):
    return floor + at_1m * abs(z) ** exponent


@njit(cache=True)
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@njit(cache=True)
def _lstsq_n3(M, r):
    """Minimum-norm least-squares solution of ``M x = r`` for ``M`` of shape (n, 3): ``numpy.linalg.lstsq``.

    By a one-sided Jacobi SVD (accurate small singular values, which the normal equations would
    square away), with numpy's default cut: singular values <= eps max(n, 3) s_max count as zero.
    """
    n = M.shape[0]
    U = M.copy()
    V = np.eye(3)
    for _ in range(60):
        rotated = False
        for p in range(2):
            for q in range(p + 1, 3):
                alpha = beta = gamma = 0.0
                for i in range(n):
                    alpha += U[i, p] * U[i, p]
                    beta += U[i, q] * U[i, q]
                    gamma += U[i, p] * U[i, q]
                if gamma == 0.0 or abs(gamma) <= _EPS * math.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = c * t
                for i in range(n):
                    up, uq = U[i, p], U[i, q]
                    U[i, p], U[i, q] = c * up - s * uq, s * up + c * uq
                for i in range(3):
                    vp, vq = V[i, p], V[i, q]
                    V[i, p], V[i, q] = c * vp - s * vq, s * vp + c * vq
        if not rotated:
            break
    sigma2 = np.zeros(3)
    for j in range(3):
        for i in range(n):
            sigma2[j] += U[i, j] * U[i, j]
    cut = _EPS * max(n, 3) * math.sqrt(sigma2.max())
    x = np.zeros(3)
    for j in range(3):
        if math.sqrt(sigma2[j]) > cut:
            proj = 0.0
            for i in range(n):
                proj += U[i, j] * r[i]
            x += (proj / sigma2[j]) * V[:, j]
    return x


@njit(cache=True)
def _fit_sphere(points, radius, initial, max_shift, n_iter=15):
    """Gauss-Newton centre of a sphere of known radius: the twin of ``detection.fit_sphere_known_radius``.

    Returns ``(centre, residuals)``.
    """
    n = points.shape[0]
    c = initial.copy()
    unit = np.empty((n, 3))
    res = np.empty(n)
    for _ in range(n_iter):
        for i in range(n):
            d0, d1, d2 = points[i, 0] - c[0], points[i, 1] - c[1], points[i, 2] - c[2]
            dist = max(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), 1e-12)
            res[i] = dist - radius
            unit[i, 0], unit[i, 1], unit[i, 2] = d0 / dist, d1 / dist, d2 / dist
        # normal equations (J^T J) step = -J^T res with J = -unit, solved by cofactors
        a00 = a01 = a02 = a11 = a12 = a22 = b0 = b1 = b2 = 0.0
        for i in range(n):
            u0, u1, u2, r = unit[i, 0], unit[i, 1], unit[i, 2], res[i]
            a00 += u0 * u0
            a01 += u0 * u1
            a02 += u0 * u2
            a11 += u1 * u1
            a12 += u1 * u2
            a22 += u2 * u2
            b0 += u0 * r
            b1 += u1 * r
            b2 += u2 * r
        c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
        det = a00 * c00 + a01 * c01 + a02 * c02
        if det != 0.0 and math.isfinite(det):
            c11, c12, c22 = a00 * a22 - a02 * a02, a01 * a02 - a00 * a12, a00 * a11 - a01 * a01
            s0 = (c00 * b0 + c01 * b1 + c02 * b2) / det
            s1 = (c01 * b0 + c11 * b1 + c12 * b2) / det
            s2 = (c02 * b0 + c12 * b1 + c22 * b2) / det
        else:  # singular (the centre far off, the rays nearly parallel): the least-squares step
            step = _lstsq_n3(unit, res)
            s0, s1, s2 = step[0], step[1], step[2]
        c[0] += s0
        c[1] += s1
        c[2] += s2
        if math.sqrt(s0 * s0 + s1 * s1 + s2 * s2) < 1e-6:
            break
        e0, e1, e2 = c[0] - initial[0], c[1] - initial[1], c[2] - initial[2]
        if e0 * e0 + e1 * e1 + e2 * e2 > max_shift * max_shift:
            break
    for i in range(n):
        d0, d1, d2 = points[i, 0] - c[0], points[i, 1] - c[1], points[i, 2] - c[2]
        res[i] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - radius
    return c, res


@njit(cache=True)
def _label(z, mask, connectivity8, depth_jump, jump_sigmas, floor, at_1m, exponent):
    """Depth-continuous regions of ``mask``: labels (-1 outside) numbered by first pixel in raster order.

    Neighbours join when their depths differ by less than the smaller of their two jump limits, as in
    ``BallDetector._label`` (which takes the plain connected components when no neighbour pair breaks).
    """
    h, w = mask.shape
    n = h * w
    parent = np.arange(n)
    jump = np.zeros(n)
    root2 = math.sqrt(2.0)
    for v in range(h):
        for u in range(w):
            if mask[v, u]:
                jump[v * w + u] = depth_jump + jump_sigmas * root2 * _noise_std(z[v, u], floor, at_1m, exponent)
    n_off = 4 if connectivity8 else 2
    offsets = ((0, 1), (1, 0), (1, 1), (1, -1))
    for v in range(h):
        for u in range(w):
            if not mask[v, u]:
                continue
            a = v * w + u
            for k in range(n_off):
                vb, ub = v + offsets[k][0], u + offsets[k][1]
                if vb >= h or ub < 0 or ub >= w or not mask[vb, ub]:
                    continue
                b = vb * w + ub
                if abs(z[v, u] - z[vb, ub]) < min(jump[a], jump[b]):
                    ra, rb = _find(parent, a), _find(parent, b)
                    if ra < rb:
                        parent[rb] = ra
                    elif rb < ra:
                        parent[ra] = rb
    labels = np.full((h, w), -1, dtype=np.int64)
    label_of_root = np.full(n, -1, dtype=np.int64)
    n_regions = 0
    for v in range(h):
        for u in range(w):
            if mask[v, u]:
                r = _find(parent, v * w + u)
                if label_of_root[r] < 0:
                    label_of_root[r] = n_regions
                    n_regions += 1
                labels[v, u] = label_of_root[r]
    return labels, n_regions


@njit(cache=True)
def _evaluate(z, valid, labels, k, vs, us, v0, u0, H, W, rays, unit_rays, fx, fy, cx, cy, p, min_pixels):
    """Score region ``k`` of the window (the twin of ``BallDetector._evaluate``).

    Returns ``(ok, center, points, pixels, uc, vc, iou, rms, score, clipped)``: the inlier core's 3-D
    points (n, 3) and image pixels ``(v, u)`` (n, 2).
    """
    R, floor, at_1m, exponent = p[0], p[3], p[4], p[5]
    min_fill, min_iou, fit_rms_sigmas, fit_rms_floor = p[6], p[7], p[8], p[9]
    h, w = z.shape
    fail = (False, np.zeros(3), np.empty((0, 3)), np.empty((0, 2), dtype=np.int64), 0.0, 0.0, 0.0, 0.0, 0.0, False)
    n = vs.size
    zs = np.empty(n)
    for i in range(n):
        zs[i] = z[vs[i], us[i]]
    zs.sort()
    z_ref = 0.5 * (zs[(n - 1) // 2] + zs[n // 2]) + 2.0 / 3.0 * R
    rx, ry = fx * R / z_ref, fy * R / z_ref
    if n < min_fill * math.pi * rx * ry:
        return fail
    # the silhouette a ball would have at that depth, slid over the region
    ax, ay = rx + 0.5, ry + 0.5
    ku, kv = int(math.ceil(ax)), int(math.ceil(ay))
    kernel = np.zeros((2 * kv + 1, 2 * ku + 1))
    for a in range(-kv, kv + 1):
        for b in range(-ku, ku + 1):
            if (b * b) / (ax * ax) + (a * a) / (ay * ay) <= 1.0:
                kernel[a + kv, b + ku] = 1.0
    vmin, vmax, umin, umax = vs.min(), vs.max(), us.min(), us.max()
    c_v0, c_v1 = max(vmin - kv, 0), min(vmax + kv + 1, h)
    c_u0, c_u1 = max(umin - ku, 0), min(umax + ku + 1, w)
    ch, cw = c_v1 - c_v0, c_u1 - c_u0
    cover = np.zeros((ch, cw))
    best_cover = -1.0
    for i in range(ch):
        for j in range(cw):
            s = 0.0
            for a in range(-kv, kv + 1):
                ii = i + a
                if ii < 0 or ii >= ch:
                    continue
                for b in range(-ku, ku + 1):
                    jj = j + b
                    if jj < 0 or jj >= cw:
                        continue
                    if labels[ii + c_v0, jj + c_u0] == k:
                        s += kernel[a + kv, b + ku]
            cover[i, j] = s
            best_cover = max(best_cover, s)
    sv = su = 0.0
    n_best = 0
    for i in range(ch):
        for j in range(cw):
            if cover[i, j] >= best_cover - 1e-9:
                sv += i
                su += j
                n_best += 1
    cv = int(np.rint(sv / n_best)) + c_v0
    cu = int(np.rint(su / n_best)) + c_u0
    core = np.empty(n, dtype=np.bool_)
    n_core = 0
    for i in range(n):
        dv, du = (vs[i] - cv) / (ry + 1.0), (us[i] - cu) / (rx + 1.0)
        core[i] = du * du + dv * dv <= 1.0
        if core[i]:
            n_core += 1
    if n_core < min_pixels:
        return fail
    cvs, cus = vs[core], us[core]
    clipped = ((v0 > 0 and cvs.min() == 0) or (v0 + h < H and cvs.max() == h - 1)
               or (u0 > 0 and cus.min() == 0) or (u0 + w < W and cus.max() == w - 1))
    pts = np.empty((n_core, 3))
    mean = np.zeros(3)
    for i in range(n_core):
        zi = z[cvs[i], cus[i]]
        for j in range(3):
            pts[i, j] = rays[cvs[i] + v0, cus[i] + u0, j] * zi
            mean[j] += pts[i, j]
    mean /= n_core
    center0 = mean + 2.0 / 3.0 * R * mean / math.sqrt(mean[0] ** 2 + mean[1] ** 2 + mean[2] ** 2)
    max_shift, abort = 3.0 * R, 12.5 * R
    center, res = _fit_sphere(pts, R, center0, abort)
    if math.sqrt(((center - center0) ** 2).sum()) > max_shift:
        return fail
    sigma = floor + at_1m * abs(center[2]) ** exponent
    limit = max(3.0 * math.sqrt((res * res).sum() / n_core), 3.0 * sigma + 1e-3)
    inlier = np.abs(res) <= limit
    n_in = int(inlier.sum())
    if n_in >= min_pixels and n_in < n_core:
        center, res_in = _fit_sphere(pts[inlier], R, center, abort)
        if math.sqrt(((center - center0) ** 2).sum()) > max_shift:
            return fail
    else:
        inlier[:] = True
        n_in = n_core
        res_in = res
    if center[2] <= R:
        return fail
    rms = math.sqrt((res_in * res_in).sum() / res_in.size)
    rms_limit = fit_rms_sigmas * sigma + fit_rms_floor
    if rms > rms_limit:
        return fail
    # the fitted sphere's silhouette in a window of twice its size, against the region
    ccx, ccy, ccz = center[0], center[1], center[2]
    uc, vc = fx * ccx / ccz + cx, fy * ccy / ccz + cy
    rxf, ryf = fx * R / ccz, fy * R / ccz
    wv0, wv1 = max(int(math.floor(vc - 2 * ryf - 1)), 0), min(int(math.ceil(vc + 2 * ryf + 1)) + 1, H)
    wu0, wu1 = max(int(math.floor(uc - 2 * rxf - 1)), 0), min(int(math.ceil(uc + 2 * rxf + 1)) + 1, W)
    lv0, lv1 = max(wv0 - v0, 0), min(wv1 - v0, h)
    lu0, lu1 = max(wu0 - u0, 0), min(wu1 - u0, w)
    clipped = clipped or lv0 != wv0 - v0 or lv1 != wv1 - v0 or lu0 != wu0 - u0 or lu1 != wu1 - u0
    if lv0 >= lv1 or lu0 >= lu1:
        return fail
    norm2 = ccx * ccx + ccy * ccy + ccz * ccz
    n_pred = inter = union = 0
    for i in range(lv0, lv1):
        for j in range(lu0, lu1):
            d = unit_rays[i + v0, j + u0]
            along = d[0] * ccx + d[1] * ccy + d[2] * ccz
            pred = (norm2 - along * along < R * R) and along > 0
            reg = labels[i, j] == k
            if pred:
                n_pred += 1
                if reg:
                    inter += 1
            if (pred or reg) and (valid[i, j] or reg):
                union += 1
    if n_pred == 0:
        return fail
    iou = inter / max(union, 1)
    if n_in < min_fill * n_pred or iou < min_iou:
        return fail
    score = iou * (1.0 - 0.5 * rms / rms_limit)
    pixels = np.empty((n_in, 2), dtype=np.int64)
    pixels[:, 0], pixels[:, 1] = cvs[inlier] + v0, cus[inlier] + u0
    return (True, center, pts[inlier], pixels, uc, vc, iou, rms, score, clipped)


@njit(cache=True)
def search_window(z, fg_limit, v0, v1, u0, u1, rays, unit_rays, fx, fy, cx, cy, p, min_pixels, connectivity8):
    """The best ball candidate in rows ``v0:v1``, columns ``u0:u1`` (the twin of ``BallDetector._search``).

    Parameters
    ----------
    z, fg_limit : ndarray of shape (H, W)
        The frame's z-depth and the foreground limit (background minus its threshold).
    rays, unit_rays : ndarray of shape (H, W, 3)
    p : ndarray of shape (10,)
        The float parameters in the order of ``SEARCH_PARAMETERS``.

    Returns
    -------
    tuple
        ``(found, n_candidates, center, points, pixels, uc, vc, iou, rms, score, clipped)``:
        the fitted centre (camera frame), the inlier core's 3-D points (n, 3) and image pixels
        ``(v, u)`` (n, 2).
    """
    H, W = z.shape
    h, w = v1 - v0, u1 - u0
    zw = z[v0:v1, u0:u1]
    valid = np.zeros((h, w), dtype=np.bool_)
    mask = np.zeros((h, w), dtype=np.bool_)
    n_fg = 0
    for i in range(h):
        for j in range(w):
            zij = zw[i, j]
            if zij > 0 and math.isfinite(zij):
                valid[i, j] = True
                if zij < fg_limit[i + v0, j + u0]:
                    mask[i, j] = True
                    n_fg += 1
    best = (False, np.zeros(3), np.empty((0, 3)), np.empty((0, 2), dtype=np.int64), 0.0, 0.0, 0.0, 0.0, 0.0, False)
    if n_fg < min_pixels:
        return (False, 0) + best[1:]
    labels, n_regions = _label(zw, mask, connectivity8, p[1], p[2], p[3], p[4], p[5])
    sizes = np.zeros(n_regions, dtype=np.int64)
    for i in range(h):
        for j in range(w):
            if labels[i, j] >= 0:
                sizes[labels[i, j]] += 1
    n_candidates = 0
    for k in range(n_regions):
        if sizes[k] < min_pixels:
            continue
        n_candidates += 1
        vs = np.empty(sizes[k], dtype=np.int64)
        us = np.empty(sizes[k], dtype=np.int64)
        m = 0
        for i in range(h):
            for j in range(w):
                if labels[i, j] == k:
                    vs[m], us[m] = i, j
                    m += 1
        candidate = _evaluate(zw, valid, labels, k, vs, us, v0, u0, H, W, rays, unit_rays, fx, fy, cx, cy, p,
                              min_pixels)
        if candidate[0] and (not best[0] or candidate[8] > best[8]):  # (ok, ..., score at 8)
            best = candidate
    return (best[0], n_candidates) + best[1:]


@njit(cache=True)
def _ellipse_box(uc, vc, rx, ry, H, W):
    """Rows ``v0:v1`` and columns ``u0:u1`` of an (H, W) image that hold the ellipse (centre ``uc, vc``,
    semi-axes ``rx, ry`` pixels)."""
    return (max(int(math.floor(vc - ry)), 0), min(int(math.ceil(vc + ry)) + 1, H),
            max(int(math.floor(uc - rx)), 0), min(int(math.ceil(uc + rx)) + 1, W))


@njit(cache=True)
def _ellipse_fraction(mask, v0, u0, uc, vc, rx, ry):
    """Fraction of the ellipse's pixels that ``mask`` (a box of the image whose first pixel is row
    ``v0``, column ``u0``) marks."""
    h, w = mask.shape
    n = covered = 0
    for i in range(h):
        dv = (i + v0 - vc) / ry
        for j in range(w):
            du = (j + u0 - uc) / rx
            if du * du + dv * dv <= 1.0:
                n += 1
                if mask[i, j]:
                    covered += 1
    return covered / n if n else 0.0


@njit(cache=True)
def occlusion(arm_mask, uc, vc, rx, ry):
    """Fraction of the ellipse (centre ``uc, vc``, semi-axes ``rx, ry`` pixels) covered by ``arm_mask``:
    the twin of ``experiments.arm_occlusion``."""
    H, W = arm_mask.shape
    v0, v1, u0, u1 = _ellipse_box(uc, vc, rx, ry, H, W)
    return _ellipse_fraction(arm_mask[v0:max(v1, v0), u0:max(u1, u0)], v0, u0, uc, vc, rx, ry)


# ---------------------------------------------------------------------------- the tracker
@njit(cache=True)
def kalman_step(x, P, F, Ft, Q, z, has_z, r2, gate_chi2):
    """One step of ``BallTracker.update`` after its checks: predict, then fuse ``z`` unless gated out.

    ``x`` (order, 3) and ``P`` (order, order) are the state and the per-axis covariance. Returns
    ``(x, P, status)``: status 0 fused, 1 gated out (``z`` rejected), 2 no detection.
    """
    x = F @ x
    P = F @ P @ Ft + Q
    if not has_z:
        return x, P, 2
    S = P[0, 0] + r2
    i0, i1, i2 = z[0] - x[0, 0], z[1] - x[0, 1], z[2] - x[0, 2]
    if (i0 * i0 + i1 * i1 + i2 * i2) / S > gate_chi2:
        return x, P, 1
    n = x.shape[0]
    gain = P[:, 0] / S
    row = P[0].copy()
    for a in range(n):
        x[a, 0] += gain[a] * i0
        x[a, 1] += gain[a] * i1
        x[a, 2] += gain[a] * i2
        for b in range(n):
            P[a, b] -= gain[a] * row[b]
    P = 0.5 * (P + P.T)
    return x, P, 0


# ---------------------------------------------------------------------------- the camera's frame
@njit(cache=True)
def composite(buffer, seg, static_buffer, static_seg):
    """Per pixel the nearer of a rendered frame and the static layer, with its segmentation id.

    The twin of the two ``np.where`` of ``Camera.render_buffer``; ``buffer`` and ``seg`` of shape
    (H, W) are overwritten (the frame pybullet just returned: nothing else holds it).
    """
    H, W = buffer.shape
    for i in range(H):
        for j in range(W):
            if not buffer[i, j] < static_buffer[i, j]:
                buffer[i, j] = static_buffer[i, j]
                seg[i, j] = static_seg[i, j]
    return buffer, seg


@njit(cache=True)
def self_filter(depth, seg, body_id, object_mask):
    """The arm's pixels and the depth image with them invalid (0): one pass for the two ``numpy`` steps
    ``(seg & object_mask) == body_id`` and ``np.where(mask, 0.0, depth)``.

    Returns ``(mask, filtered)``, each of the shape (H, W) of ``depth`` and ``seg``.
    """
    H, W = depth.shape
    mask = np.empty((H, W), dtype=np.bool_)
    out = np.empty((H, W))
    for i in range(H):
        for j in range(W):
            mine = (seg[i, j] & object_mask) == body_id
            mask[i, j] = mine
            out[i, j] = 0.0 if mine else depth[i, j]
    return mask, out


@njit(cache=True)
def true_depth(buffer, near, far):
    """Metric z-depth (H, W) of an OpenGL depth buffer: the twin of ``Camera.true_depth``'s arithmetic."""
    H, W = buffer.shape
    z = np.empty((H, W))
    scale, numerator = -(far - near), far * near
    for i in range(H):
        for j in range(W):
            z[i, j] = numerator / (float(buffer[i, j]) * scale + far)
    return z


@njit(cache=True)
def in_range(z, z_min, z_max, v0, v1, u0, u1):
    """The pixels of rows ``v0:v1``, columns ``u0:u1`` within their working range, and their count."""
    valid = np.empty((v1 - v0, u1 - u0), dtype=np.bool_)
    n = 0
    for i in range(v0, v1):
        for j in range(u0, u1):
            ok = z[i, j] >= z_min[i, j] and z[i, j] <= z_max[i, j]
            valid[i - v0, j - u0] = ok
            if ok:
                n += 1
    return valid, n


@njit(cache=True)
def drop(valid, indices):
    """Invalidate the flat ``indices`` of ``valid``; the number of valid pixels dropped."""
    flat = valid.reshape(-1)
    n = 0
    for k in indices:
        if flat[k]:
            flat[k] = False
            n += 1
    return n


@njit(cache=True)
def drop_gaps(valid, gaps, position):
    """Invalidate the successes of a Bernoulli process over the flat pixels of ``valid`` given its gaps
    (geometric draws): the trials at ``position + g_1 - 1``, ``+ g_2``, ... Returns the number of valid
    pixels dropped and the position after the last gap used, past the last pixel (> its size) when
    the process has covered every pixel, else the caller draws more gaps and goes on from there
    (``camera._bernoulli_indices``'s trials and draws, without building the indices)."""
    flat = valid.reshape(-1)
    n = flat.size
    dropped = 0
    for g in gaps:
        position += g
        if position > n:
            return dropped, position
        if flat[position - 1]:
            flat[position - 1] = False
            dropped += 1
    return dropped, position


@njit(cache=True)
def noisy_reading(z, valid, noise, v0, u0, at_1m, exponent, floor, invalid):
    """The sensor's reading of a window: ``z + noise * std(z)`` where ``valid`` (the standard normal
    ``noise`` drawn for those pixels in order), ``invalid`` elsewhere (``Camera._read``'s arithmetic)."""
    h, w = valid.shape
    out = np.empty((h, w))
    k = 0
    for i in range(h):
        for j in range(w):
            if valid[i, j]:
                zi = z[i + v0, j + u0]
                std = zi * zi if exponent == 2.0 else abs(zi) ** exponent
                std *= at_1m
                if floor:
                    std += floor
                out[i, j] = noise[k] * std + zi
                k += 1
            else:
                out[i, j] = invalid
    return out


@njit(cache=True)
def window_depth(buffer, seg, static_buffer, static_seg, composited, near, far, z_min, z_max, v0, v1, u0, u1, z):
    """The camera's window path up to the random draws, in rows ``v0:v1``, columns ``u0:u1`` alone:
    composite with the static layer (unless ``composited``; ``buffer``, ``seg`` in place), convert to
    z-depth (written into ``z``, shape (H, W)) and test the working range (:func:`composite`,
    :func:`true_depth` and :func:`in_range` in one pass). Returns ``(valid, n_valid)`` of the window.
    """
    scale, numerator = -(far - near), far * near
    valid = np.empty((v1 - v0, u1 - u0), dtype=np.bool_)
    n = 0
    for i in range(v0, v1):
        for j in range(u0, u1):
            if not composited and not buffer[i, j] < static_buffer[i, j]:
                buffer[i, j] = static_buffer[i, j]
                seg[i, j] = static_seg[i, j]
            zij = numerator / (float(buffer[i, j]) * scale + far)
            z[i, j] = zij
            ok = zij >= z_min[i, j] and zij <= z_max[i, j]
            valid[i - v0, j - u0] = ok
            if ok:
                n += 1
    return valid, n


@njit(cache=True)
def window_reading(z, valid, noise, v0, u0, at_1m, exponent, floor, invalid, seg, body_id, object_mask, exclude,
                   raw, depth):
    """The rest of the window path after the draws: :func:`noisy_reading` of the window into ``raw``
    and, with the pixels of ``body_id`` (``(seg & object_mask) == body_id``) read 0 if ``exclude``,
    into ``depth`` (:func:`self_filter` on the window). ``raw`` and ``depth`` (H, W) are written in
    the window only.
    """
    h, w = valid.shape
    k = 0
    for i in range(h):
        for j in range(w):
            ii, jj = i + v0, j + u0
            if valid[i, j]:
                zi = z[ii, jj]
                std = zi * zi if exponent == 2.0 else abs(zi) ** exponent
                std *= at_1m
                if floor:
                    std += floor
                r = noise[k] * std + zi
                k += 1
            else:
                r = invalid
            raw[ii, jj] = r
            depth[ii, jj] = 0.0 if exclude and (seg[ii, jj] & object_mask) == body_id else r


@njit(cache=True)
def body_occlusion(buffer, seg, static_buffer, static_seg, body_id, object_mask, uc, vc, rx, ry):
    """:func:`occlusion` of the pixels of ``body_id`` in the frame composited with the static layer,
    the compositing done per pixel here (idempotent where it is done already), so no mask is built."""
    H, W = seg.shape
    v0, v1, u0, u1 = _ellipse_box(uc, vc, rx, ry, H, W)
    mine = np.zeros((max(v1 - v0, 0), max(u1 - u0, 0)), dtype=np.bool_)
    for v in range(v0, v1):
        for u in range(u0, u1):
            ident = seg[v, u] if buffer[v, u] < static_buffer[v, u] else static_seg[v, u]
            mine[v - v0, u - u0] = (ident & object_mask) == body_id
    return _ellipse_fraction(mine, v0, u0, uc, vc, rx, ry)


# ---------------------------------------------------------------------------- the arm's command
@njit(cache=True)
def arm_kinematics(q, origins, tool, base_rotation, base_position):
    """World position (3,) of the tool point and its translational Jacobian (3, 5) at ``q``.

    The chain of ``robot.forward_kinematics`` (URDF joint origins, rotations about each joint's z);
    column ``j`` of the Jacobian is ``z_j x (p - o_j)`` for joint ``j``'s axis ``z_j`` through ``o_j``
    (what ``KatanaArm.jacobian`` asks pybullet for).
    """
    n = q.size
    T = np.eye(4)
    axes = np.empty((n, 3))
    points = np.empty((n, 3))
    for j in range(n):
        T = T @ origins[j]
        axes[j] = T[:3, 2]
        points[j] = T[:3, 3]
        c, s = math.cos(q[j]), math.sin(q[j])
        Rz = np.eye(4)
        Rz[0, 0], Rz[0, 1], Rz[1, 0], Rz[1, 1] = c, -s, s, c
        T = T @ Rz
    p = np.empty(3)
    for i in range(3):
        p[i] = T[i, 0] * tool[0, 3] + T[i, 1] * tool[1, 3] + T[i, 2] * tool[2, 3] + T[i, 3]
    J = np.empty((3, n))
    for j in range(n):
        a, r = axes[j], p - points[j]
        J[0, j] = a[1] * r[2] - a[2] * r[1]
        J[1, j] = a[2] * r[0] - a[0] * r[2]
        J[2, j] = a[0] * r[1] - a[1] * r[0]
    return base_rotation @ p + base_position, base_rotation @ J


# the closed form in scalars, compiled from robot's own source (one formula, two ways to run it)
_smallest_eigenvalue_sym3 = njit(cache=True)(_robot._smallest_eigenvalue_sym3)


@njit(cache=True)
def _dls_3(J, v, damping, threshold, qd0):
    """``robot._dls_3`` (damped least squares by a 3x3 cofactor solve): ``(qd, lambda, ok)``.

    ``ok`` False where the numpy code falls back to the SVD form (undamped and rank-deficient).
    """
    A = J @ J.T
    a00, a01, a02, a11, a12, a22 = A[0, 0], A[0, 1], A[0, 2], A[1, 1], A[1, 2], A[2, 2]
    sigma_min = math.sqrt(max(_smallest_eigenvalue_sym3(a00, a01, a02, a11, a12, a22), 0.0))
    lam2 = 0.0 if sigma_min >= threshold else damping**2 * (1.0 - (sigma_min / threshold) ** 2)
    if lam2 == 0.0 and sigma_min < 1e-6:
        return qd0, 0.0, False
    a00, a11, a22 = a00 + lam2, a11 + lam2, a22 + lam2
    b = v - J @ qd0
    b0, b1, b2 = b[0], b[1], b[2]
    c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0 or not math.isfinite(det):
        return qd0, 0.0, False
    c11, c12, c22 = a00 * a22 - a02 * a02, a01 * a02 - a00 * a12, a00 * a11 - a01 * a01
    y = np.array([(c00 * b0 + c01 * b1 + c02 * b2) / det, (c01 * b0 + c11 * b1 + c12 * b2) / det,
                  (c02 * b0 + c12 * b1 + c22 * b2) / det])
    return y @ J + qd0, math.sqrt(lam2), True


@njit(cache=True)
def _braking_bounds(q, lower, upper, accel, dt):
    """``robot._braking_bounds``: the velocity bounds from which every joint can still stop at its limits."""
    n = q.size
    lo, hi = np.empty(n), np.empty(n)
    for j in range(n):
        step = accel[j] * dt * dt
        for side in range(2):
            d = max(q[j] - lower[j], 0.0) if side == 0 else max(upper[j] - q[j], 0.0)
            m = math.floor(0.5 * (math.sqrt(1.0 + 8.0 * d / step) - 1.0))
            v = d / (dt * (m + 1.0)) + 0.5 * m * accel[j] * dt
            if side == 0:
                lo[j] = -v
            else:
                hi[j] = v
    return lo, hi


@njit(cache=True)
def _limit_joint_velocity(qd_des, q, qd_prev, lower, upper, speed, accel, dt):
    """``robot.limit_joint_velocity``: position, speed and acceleration limits, in that order."""
    v_lo, v_up = _braking_bounds(q, lower, upper, accel, dt)
    lo, hi = np.maximum(-speed, v_lo), np.minimum(speed, v_up)
    qd = np.minimum(np.maximum(qd_des, lo), hi)
    adt = accel * dt
    inside = (qd_prev >= lo) & (qd_prev <= hi)
    delta = qd - qd_prev
    step = np.abs(delta)
    share = 1.0
    for j in range(qd.size):
        if inside[j] and step[j] > adt[j]:
            share = min(share, adt[j] / step[j])
    qd = np.where(inside, qd_prev + share * delta, qd)
    return np.minimum(np.maximum(qd, qd_prev - adt), qd_prev + adt)


@njit(cache=True)
def arm_command(q, v_d, p_d, has_target, tcp, J, gains, rest, weights, lower, upper, speed, accel, qd_prev):
    """One period of ``KatanaArm.command`` from the configuration at which it acts: ``resolved_rate``, the
    speed scaling and ``limit_joint_velocity``.

    Parameters
    ----------
    q : ndarray of shape (5,)
        Joint positions when the command acts.
    v_d, p_d : ndarray of shape (3,)
        Desired TCP velocity and (if ``has_target``) position.
    tcp, J : ndarray of shape (3,) and (3, 5)
        The TCP position for the feedback and the Jacobian at ``q``.
    gains : ndarray of shape (7,)
        ``position_gain, feedback_accel, max_tcp_speed (inf: none), damping, singular_threshold,
        nullspace_gain, control_period``.

    Returns
    -------
    qd_desired, qd_commanded, v_cmd, damping, ok
        ``ok`` False where the numpy code solves by an SVD (an undamped singular Jacobian): the caller
        then runs it.
    """
    kp, feedback_accel, max_speed, damping, threshold, ns_gain, dt = (
        gains[0], gains[1], gains[2], gains[3], gains[4], gains[5], gains[6])
    n = q.size
    v_cmd = v_d.copy()
    if has_target:
        error = p_d - tcp
        feedback = kp * error
        dist = math.sqrt(error[0] * error[0] + error[1] * error[1] + error[2] * error[2])
        cap = math.sqrt(2.0 * feedback_accel * dist)
        if kp * dist > cap:
            feedback *= cap / (kp * dist)
        v_cmd += feedback
    v_norm = math.sqrt(v_cmd[0] * v_cmd[0] + v_cmd[1] * v_cmd[1] + v_cmd[2] * v_cmd[2])
    if v_norm > max_speed:
        v_cmd *= max_speed / v_norm
    qd0 = ns_gain * (rest - q)
    lo, hi = _braking_bounds(q, lower, upper, accel, dt)
    failed = (qd0, qd0, v_cmd, 0.0, False)
    u, lam, ok = _dls_3(J * weights, v_cmd, damping, threshold, qd0 / weights)
    if not ok:
        return failed
    qd = u * weights
    if np.max(np.maximum(qd - hi, lo - qd)) > 1e-12:
        # a joint would run into its limit faster than it can brake: freeze the worst at its bound and
        # re-solve with the others, one joint at a time
        frozen = np.zeros(n, dtype=np.bool_)
        qd_frozen = np.zeros(n)
        for _ in range(n):
            Jf = J.copy()
            v_rest = v_cmd.copy()
            qd0f = qd0.copy()
            for j in range(n):
                if frozen[j]:
                    Jf[:, j] = 0.0
                    v_rest -= J[:, j] * qd_frozen[j]
                    qd0f[j] = 0.0
            u, lam, ok = _dls_3(Jf * weights, v_rest, damping, threshold, qd0f / weights)
            if not ok:
                return failed
            qd = u * weights
            worst, worst_excess = 0, -np.inf
            for j in range(n):
                if frozen[j]:
                    qd[j] = qd_frozen[j]
                    e = 0.0
                else:
                    e = max(qd[j] - hi[j], lo[j] - qd[j])
                if e > worst_excess:
                    worst, worst_excess = j, e
            if worst_excess <= 1e-12:
                break
            frozen[worst] = True
            qd_frozen[worst] = min(max(qd[worst], lo[worst]), hi[worst])
    qd = np.minimum(np.maximum(qd, lo), hi)
    ratio = np.max(np.abs(qd) / speed)
    qd_des = qd / ratio if ratio > 1.0 else qd
    qd_cmd = _limit_joint_velocity(qd_des, q, qd_prev, lower, upper, speed, accel, dt)
    return qd, qd_cmd, v_cmd, lam, True


@njit(cache=True)
def arm_period(q, v_d, p_d, has_target, measured_tcp, use_measured, origins, tool, base_rotation, base_position,
               gains, rest, weights, lower, upper, speed, accel, qd_prev):
    """:func:`arm_kinematics` at ``q`` then :func:`arm_command` in one call (``KatanaArm.command``'s period):
    the feedback's TCP is ``measured_tcp`` if ``use_measured``, else the kinematics' tool point at ``q``."""
    tool_point, J = arm_kinematics(q, origins, tool, base_rotation, base_position)
    tcp = measured_tcp if use_measured else tool_point
    return arm_command(q, v_d, p_d, has_target, tcp, J, gains, rest, weights, lower, upper, speed, accel, qd_prev)


# ---------------------------------------------------------------------------- the learned field
@njit(cache=True)
def gmr_state(x, whiten, shift, log_weight, gain, offset):
    """GMR of one state: the twin of the field ``gmm.gmr_single_state`` returns (its arrays, flattened)."""
    K = log_weight.size
    d = x.size
    m = offset.size // K
    q = np.empty(K)
    for k in range(K):
        s = 0.0
        for i in range(d):
            z = -shift[k * d + i]
            for j in range(d):
                z += whiten[k * d + i, j] * x[j]
            s += z * z
        q[k] = log_weight[k] - 0.5 * s
    h = np.exp(np.maximum(q - q.max(), -700.0))
    h /= h.sum()
    out = np.zeros(m)
    for k in range(K):
        for o in range(m):
            y = offset[k * m + o]
            for j in range(d):
                y += gain[k * m + o, j] * x[j]
            out[o] += h[k] * y
    return out


@njit(cache=True)
def gmr_rk4(x, h, k1, whiten, shift, log_weight, gain, offset):
    """``rollout.rk4_step`` of the field :func:`gmr_state` from ``x`` (step ``h``, ``k1 = f(x)``), and the
    field at the new state: ``(x_next, f(x_next))``, in numpy's order of operations."""
    n = x.size
    half, sixth = 0.5 * h, h / 6.0
    y = np.empty(n)
    for i in range(n):
        y[i] = x[i] + half * k1[i]
    k2 = gmr_state(y, whiten, shift, log_weight, gain, offset)
    for i in range(n):
        y[i] = x[i] + half * k2[i]
    k3 = gmr_state(y, whiten, shift, log_weight, gain, offset)
    for i in range(n):
        y[i] = x[i] + h * k3[i]
    k4 = gmr_state(y, whiten, shift, log_weight, gain, offset)
    out = np.empty(n)
    for i in range(n):
        out[i] = x[i] + sixth * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    return out, gmr_state(out, whiten, shift, log_weight, gain, offset)


class CompiledField:
    """The compiled twin of ``gmm.gmr_single_state(terms)``: ``f(x)`` of shape (n_out,) for one state x (n_in,),
    and :meth:`rk4_step`, a whole RK4 step of ``x' = f(x)`` in one call (``n_out == n_in``)."""

    def __init__(self, terms):
        # writable C-ordered copies: a model's arrays are read-only, and numba compiles read-only arrays as
        # another type (a second specialisation, compiled at the first call: inside the first timed frame)
        self._arrays = tuple(np.array(a, dtype=float, order="C") for a in single_state_arrays(terms))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        # one memory layout, one compiled specialisation (a strided view would compile another mid-loop)
        return gmr_state(np.ascontiguousarray(x, dtype=float), *self._arrays)

    def rk4_step(self, x: np.ndarray, h: float, k1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(rollout.rk4_step(self, x, h, k1=k1), self(that))``: the step and the field at its end."""
        return gmr_rk4(np.ascontiguousarray(x, dtype=float), float(h), np.ascontiguousarray(k1, dtype=float),
                       *self._arrays)


def gmr_field(terms) -> CompiledField:
    """The compiled twin of ``gmm.gmr_single_state(terms)`` (:class:`CompiledField`)."""
    return CompiledField(terms)


_warm = False


def warm_up() -> None:
    """Load (or, the first time on a machine, compile) every kernel now rather than in a timed frame.

    Loading the cached machine code takes 0.5-0.6 s a process, compiling it 33 s once per machine
    (2-core AMD EPYC); a loop that timed its first frame would count either.
    """
    global _warm
    if _warm:
        return
    z = np.zeros((4, 4))
    rays = np.zeros((4, 4, 3))
    search_window(z, z, 0, 4, 0, 4, rays, rays, 1.0, 1.0, 2.0, 2.0, np.ones(len(SEARCH_PARAMETERS)), 1, True)
    five, three = np.ones(5), np.zeros(3)
    _, J = arm_kinematics(five, np.broadcast_to(np.eye(4), (5, 4, 4)).copy(), np.eye(4), np.eye(3), three)
    arm_command(five, three, three, True, three, J, np.ones(7), five, five, -five, five, five, five, five)
    arm_period(five, three, three, True, three, False, np.broadcast_to(np.eye(4), (5, 4, 4)).copy(), np.eye(4),
               np.eye(3), three, np.ones(7), five, five, -five, five, five, five, five)
    gmr_state(np.zeros(2), np.eye(2), np.zeros(2), np.zeros(1), np.eye(2), np.zeros(2))
    gmr_rk4(np.zeros(2), 0.1, np.zeros(2), np.eye(2), np.zeros(2), np.zeros(1), np.eye(2), np.zeros(2))
    frame = np.zeros((2, 2), dtype=np.float32)
    ids = np.zeros((2, 2), dtype=np.int32)
    composite(frame, ids, frame.copy(), ids.copy())
    self_filter(np.zeros((2, 2)), ids, 1, 255)
    occlusion(np.zeros((4, 4), dtype=np.bool_), 1.0, 1.0, 1.0, 1.0)
    depth = true_depth(frame, 0.1, 5.0)
    valid, _ = in_range(depth, depth, depth, 0, 2, 0, 2)
    drop(valid, np.zeros(1, dtype=np.int64))
    drop_gaps(valid, np.ones(2, dtype=np.int64), 0)
    noisy_reading(depth, valid, np.zeros(4), 0, 0, 1.0, 2.0, 0.0, 0.0)
    valid, _ = window_depth(frame, ids, frame.copy(), ids.copy(), False, 0.1, 5.0, depth, depth, 0, 2, 0, 2, depth)
    window_reading(depth, valid, np.zeros(4), 0, 0, 1.0, 2.0, 0.0, 0.0, ids, 1, 255, True, depth, depth.copy())
    body_occlusion(frame, ids, frame, ids, 1, 255, 1.0, 1.0, 1.0, 1.0)
    for order in (2, 3):
        eye = np.eye(order)
        kalman_step(np.zeros((order, 3)), eye.copy(), eye.copy(), eye.copy(), eye.copy(), np.zeros(3), True, 1.0, 1.0)
    _warm = True
