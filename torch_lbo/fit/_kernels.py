"""Compiled per-row kernels of the local-fit operator (:mod:`torch_lbo.fit.rows`), serial numba.

One weighted least-squares fit per row: normal matrix (from the weighted moments of u, v: the
entries of a monomial normal matrix depend only on the sum of the exponents), Jacobi scaling,
Cholesky factorisation once, then the two solves of the row (the height coefficients, then the Laplacian functional's
weights), where the batched ``np.linalg.solve`` spent most of its time in per-matrix call
overhead and factorised the same matrix twice. Serial ``@njit`` only (no ``parallel=True``): the
kernels run inside the forked workers of :mod:`torch_lbo.fit.parallel`, where numba's threading
layer must not have been started in the parent. Each row's arithmetic depends on that row's
inputs only, so results do not depend on how rows are grouped.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["MIN_PIVOT", "curvature_norm", "fit_weights", "orders_agree", "singular_normal_matrices"]

#: a fit whose Jacobi-scaled normal matrix (unit diagonal) has a Cholesky pivot at or below this
#: for a monomial of degree d (index d; degree-ordered monomials, so the pivots of a monomial are
#: the same in every order's fit on the same stencil) is singular: the monomial lies within
#: sqrt(pivot) of the span of the lower ones on the stencil (its points on one conic: the rings of
#: a latitude-longitude sphere next to the poles, where every fit returned |L x| 5-19x the truth).
#: Survey of 33 meshes (the remeshing benchmark's meshings, Tables 1 and 2, a cap, the bunny, a UV
#: sphere; boundary rows at order 6 included): singular fits 1e-15 - 3e-11 at degrees 2-3 (a conic
#: and one rim point of weight ~1e-4) and <= 1e-14 at degrees 4-6; working fits >= 7e-4 at degree
#: 2, 4e-4 at 3, 2e-6 at 4, 2e-8 at 5, 2e-10 at 6. The fallback is a stencil spread over the
#: directions (:func:`torch_lbo.neighbourhoods.surface.balanced_stencil_arrays`). The constant's
#: pivot is 1 (+ the ridge) by the scaling; 0 where every weight is 0
MIN_PIVOT = (0.5, 1e-8, 1e-8, 1e-8, 1e-10, 1e-11, 1e-11)


@njit(cache=True)
def _exponents(nm):  # pragma: no cover - compiled
    """(a, b) of the leading nm monomials u^a v^b in the order of monomial_exponents (u^(d-b) v^b,
    d = 0, 1, ..., b = 0..d), and the degree of the last."""
    ea = np.empty(nm, dtype=np.int64)
    eb = np.empty(nm, dtype=np.int64)
    c, d = 0, 0
    while c < nm:
        for b in range(d + 1):
            if c < nm:
                ea[c], eb[c] = d - b, b
                c += 1
        d += 1
    return ea, eb, d - 1


@njit(cache=True)
def _cholesky(m, nm, ea, eb):  # pragma: no cover - compiled
    """In place: M = L L^T of the Jacobi-scaled normal matrix (its lower triangle), stopped at the
    first pivot <= MIN_PIVOT of its monomial's degree; returns how many columns were factorised (nm:
    not singular)."""
    for j in range(nm):
        s = m[j, j]
        for q in range(j):
            s -= m[j, q] * m[j, q]
        if not s > MIN_PIVOT[ea[j] + eb[j]]:  # NaN too
            return j
        ljj = np.sqrt(s)
        m[j, j] = ljj
        il = 1.0 / ljj
        for i in range(j + 1, nm):
            s = m[i, j]
            for q in range(j):
                s -= m[i, q] * m[j, q]
            m[i, j] = s * il
    return nm


@njit(cache=True)
def _fit_rows(pmat, wt, z, nm, nm_low, out, info, info_low):  # pragma: no cover - compiled
    rows, _, k = pmat.shape
    # the leading nm monomials are those of degree <= deg (nm = (deg + 1)(deg + 2) / 2, checked by
    # fit_weights); their normal matrix needs the moments up to degree 2 deg
    ea, eb, deg = _exponents(nm)
    top = 2 * deg
    m = np.empty((nm, nm))
    dg = np.empty(nm)
    inv = np.empty(nm)
    rhs = np.empty(nm)
    y = np.empty(nm)
    a = np.empty(nm)
    pw = np.empty((nm, k))
    acc = np.empty(k)
    wu = np.empty((top + 1, k))
    vp = np.empty((top + 1, k))
    mom = np.empty((top + 1, top + 1))
    for r in range(rows):
        for i in range(nm):
            for p in range(k):
                pw[i, p] = pmat[r, i, p] * wt[r, p]
        # normal matrix M = P^T Phi P of the leading nm monomials from the weighted moments
        # mu_ab = sum_p phi_p u_p^a v_p^b (a + b <= 2 deg): M_ij = mu(a_i + a_j, b_i + b_j), so 91
        # sums build order 6's 406 entries (45 for order 4's 120); pmat[r, 1] and pmat[r, 2] are u, v
        for p in range(k):
            wu[0, p] = wt[r, p]
            vp[0, p] = 1.0
        for d in range(top):
            for p in range(k):
                wu[d + 1, p] = wu[d, p] * pmat[r, 1, p]
                vp[d + 1, p] = vp[d, p] * pmat[r, 2, p]
        for ia in range(top + 1):
            for ib in range(top + 1 - ia):
                # every sum runs over p in order in 4 interleaved chains (no latency-bound chain):
                # padded slots (weight 0) of a width that is a multiple of 4 leave a row's sums
                # bitwise unchanged, whatever the rows batched with it
                acc0 = acc1 = acc2 = acc3 = 0.0
                p = 0
                while p + 4 <= k:
                    acc0 += wu[ia, p] * vp[ib, p]
                    acc1 += wu[ia, p + 1] * vp[ib, p + 1]
                    acc2 += wu[ia, p + 2] * vp[ib, p + 2]
                    acc3 += wu[ia, p + 3] * vp[ib, p + 3]
                    p += 4
                while p < k:
                    acc0 += wu[ia, p] * vp[ib, p]
                    p += 1
                mom[ia, ib] = (acc0 + acc1) + (acc2 + acc3)
        for i in range(nm):
            for j in range(i + 1):
                m[i, j] = mom[ea[i] + ea[j], eb[i] + eb[j]]
        # Jacobi scaling and a small ridge
        for i in range(nm):
            dg[i] = np.sqrt(max(m[i, i], 1e-300))
            inv[i] = 1.0 / dg[i]
        for i in range(nm):
            for j in range(i + 1):
                m[i, j] = m[i, j] * inv[i] * inv[j]  # reciprocals: a division costs ~10 products
            m[i, i] += 1e-15
        # Cholesky M = L L^T in the lower triangle, stopped at the first pivot <= MIN_PIVOT[degree]; the
        # leading nm_low x nm_low block of L is the factor of the order-low fit (monomials are
        # degree-ordered), so the low fit costs two small solves, not a second factorisation
        done = _cholesky(m, nm, ea, eb)
        # D^-1 P^T Phi z, shared by both fits
        for i in range(nm):
            rhs[i] = 0.0
        for p in range(k):
            zp = z[r, p]
            for i in range(nm):
                rhs[i] += pw[i, p] * zp
        for i in range(nm):
            rhs[i] = rhs[i] / dg[i]
        _row_solution(m, dg, rhs, pmat, z, wt, r, nm, done, y, a, acc, out, info, True)
        if nm_low > 0:  # its Hessian and residual only (the resolution test), not its weights
            _row_solution(m, dg, rhs, pmat, z, wt, r, nm_low, done, y, a, acc, out, info_low, False)


@njit(cache=True)
def _row_solution(m, dg, rhs, pmat, z, wt, r, nm, done, y, a, acc, out, info, weights):  # pragma: no cover
    """(Hessian, residual) and, if ``weights``, the weights of row r's fit on the leading nm
    monomials, from the factor."""
    k = wt.shape[1]
    if done < nm:
        if weights:
            for p in range(k):
                out[r, p] = np.nan
        info[r, :] = np.nan
        return
    # height coefficients: (D^-1 M D^-1) y = D^-1 P^T Phi z, c_h = D^-1 y
    for i in range(nm):
        y[i] = rhs[i]
    _chol_solve(m, y, nm)
    hu, hv = y[1] / dg[1], y[2] / dg[2]
    huu, huv, hvv = 2 * y[3] / dg[3], y[4] / dg[4], 2 * y[5] / dg[5]
    # the height fit's weighted RMS residual: what the order-nm chart does not resolve
    for i in range(nm):
        y[i] = y[i] / dg[i]  # the height's coefficients c_h
    for p in range(k):
        acc[p] = z[r, p]
    for i in range(nm):
        c = y[i]
        for p in range(k):
            acc[p] -= c * pmat[r, i, p]
    res2 = 0.0
    sw = 0.0
    for p in range(k):
        res2 += wt[r, p] * acc[p] * acc[p]
        sw += wt[r, p]
    info[r, 0] = huu
    info[r, 1] = huv
    info[r, 2] = hvv
    info[r, 3] = np.sqrt(res2 / sw) if sw > 0 else 0.0
    if not weights:
        return
    # the Laplacian functional a of the fitted derivatives (module docstring of local_fit, step 5)
    g = 1 + hu * hu + hv * hv
    g11 = 1 - hu * hu / g
    g12 = -hu * hv / g
    g22 = 1 - hv * hv / g
    mean = (g11 * huu + 2 * g12 * huv + g22 * hvv) / g
    for i in range(nm):
        a[i] = 0.0
    a[1] = -mean * hu
    a[2] = -mean * hv
    a[3] = 2 * g11
    a[4] = 2 * g12
    a[5] = 2 * g22
    for i in range(nm):
        a[i] = a[i] / dg[i]
    _chol_solve(m, a, nm)
    # weights w = Phi P D^-1 t
    for i in range(nm):
        a[i] = a[i] / dg[i]
    for p in range(k):
        acc[p] = 0.0
    for i in range(nm):
        c = a[i]
        for p in range(k):
            acc[p] += c * pmat[r, i, p]
    for p in range(k):
        out[r, p] = acc[p] * wt[r, p]


@njit(cache=True)
def _chol_solve(low, b, n):  # pragma: no cover - compiled
    """Solve L L^T x = b in place (L in the lower triangle of ``low``, its leading n x n block)."""
    for i in range(n):
        s = b[i]
        for q in range(i):
            s -= low[i, q] * b[q]
        b[i] = s / low[i, i]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for q in range(i + 1, n):
            s -= low[q, i] * b[q]
        b[i] = s / low[i, i]


#: the monomial counts of degrees 2..6 in two variables: the leading blocks fit_weights accepts
_TRIANGULAR = (6, 10, 15, 21, 28)


def fit_weights(pmat: np.ndarray, wt: np.ndarray, z: np.ndarray, nm: int, nm_low: int = 0):
    """Weights (R, k), in units of eps, of the Laplacian of the order fitted on the leading ``nm``
    monomials of ``pmat`` (R, N, k), the transposed design of :func:`frames_design` with
    :func:`~torch_lbo.mesh.geometry.monomial_exponents` (degree-ordered, N >= 6: rows 1 and 2 are u
    and v, from which the normal matrix's moments are formed) with weights ``wt`` and heights ``z``
    (R, k); NaN rows where the normal matrix is singular (a Cholesky pivot <= :data:`MIN_PIVOT`
    of its monomial's degree). Also (R, 4):
    the fitted height's Hessian (h_uu, h_uv, h_vv) at 0 and the weighted RMS residual of the
    height fit, sqrt(sum_p wt_p (z_p - h(u_p, v_p))^2 / sum_p wt_p), all in units of eps.

    With ``nm_low`` in 6..nm, the (R, 4) Hessian and residual of the fit on the leading ``nm_low``
    monomials with the same weights follow (from the same factorisation): three arrays in all."""
    for count, name in ((nm, "nm"), (nm_low, "nm_low")):
        if count and (count not in _TRIANGULAR or count > pmat.shape[1]):
            raise ValueError(
                f"{name} must be the number of monomials of a degree (6, 10, 15, 21, 28) and at most the "
                f"design's {pmat.shape[1]} rows, got {count!r}"
            )
    out = np.empty(wt.shape)
    info = np.empty((wt.shape[0], 4))
    low = int(nm_low)
    info_low = np.empty((wt.shape[0], 4) if low else (0, 4))
    _fit_rows(
        np.ascontiguousarray(pmat, dtype=np.float64),
        np.ascontiguousarray(wt, dtype=np.float64),
        np.ascontiguousarray(z, dtype=np.float64),
        int(nm),
        low,
        out,
        info,
        info_low,
    )
    return (out, info, info_low) if low else (out, info)


@njit(cache=True)
def _singular(ms, out):  # pragma: no cover - compiled
    rows, nm, _ = ms.shape
    ea, eb, _ = _exponents(nm)
    work = np.empty((nm, nm))
    for r in range(rows):
        work[:, :] = ms[r]
        out[r] = _cholesky(work, nm, ea, eb) < nm


def singular_normal_matrices(ms: np.ndarray) -> np.ndarray:
    """(R,) bool: the Jacobi-scaled normal matrices ``ms`` (R, N, N) (unit diagonal, degree-ordered
    monomials) that the fit kernel calls singular, a Cholesky pivot <= :data:`MIN_PIVOT` of its
    monomial's degree (or not finite): the same rule for the fits that solve their normal equations
    elsewhere (the tangent gradient's)."""
    out = np.empty(ms.shape[0], dtype=np.bool_)
    _singular(np.ascontiguousarray(ms, dtype=np.float64), out)
    return out


def curvature_norm(info: np.ndarray) -> np.ndarray:
    """(R,) Frobenius norm of the fitted height's Hessian, sqrt(h_uu^2 + 2 h_uv^2 + h_vv^2), per row
    of a :func:`fit_weights` info array (the curvature norm |II|, in units of 1/eps)."""
    return np.linalg.norm(info[:, :3] * np.array([1.0, np.sqrt(2.0), 1.0]), axis=1)


def orders_agree(lx_hi: np.ndarray, lx_lo: np.ndarray, curv_lo: np.ndarray, consistency: float) -> np.ndarray:
    """(R,) the consistency test of the order choice: the order-m and order-2 mean-curvature
    vectors Lx (R, 3) agree, |L_m x - L_2 x| <= consistency (max(|L_2 x|, |II_2|) + 1e-3), all in
    units of eps (``curv_lo``: |II_2| of the order-2 fit; relative to the curvature norm, not |H|:
    a saddle with H = 0 is still curved)."""
    scale = np.maximum(np.linalg.norm(lx_lo, axis=1), np.nan_to_num(curv_lo))
    return np.linalg.norm(lx_hi - lx_lo, axis=1) <= consistency * (scale + 1e-3)


@njit(cache=True)
def _frames_design(pts, wt, normal0, expo, uu, vv, zz, pmat, frames):  # pragma: no cover - compiled
    rows, k, _ = pts.shape
    nmon = expo.shape[0]
    deg = 0
    for i in range(nmon):
        deg = max(deg, expo[i, 0], expo[i, 1])
    cov = np.empty((3, 3))
    up = np.empty((deg + 1, k))
    vp = np.empty((deg + 1, k))
    for r in range(rows):
        # weighted-PCA frame: n the eigenvector of the smallest eigenvalue (oriented like normal0),
        # e1 that of the largest, e2 = n x e1
        sw = 0.0
        c0 = c1 = c2 = 0.0
        for p in range(k):
            sw += wt[r, p]
            c0 += wt[r, p] * pts[r, p, 0]
            c1 += wt[r, p] * pts[r, p, 1]
            c2 += wt[r, p] * pts[r, p, 2]
        c0, c1, c2 = c0 / sw, c1 / sw, c2 / sw
        cov[:, :] = 0.0
        for p in range(k):
            d0, d1, d2 = pts[r, p, 0] - c0, pts[r, p, 1] - c1, pts[r, p, 2] - c2
            w = wt[r, p]
            cov[0, 0] += w * d0 * d0
            cov[0, 1] += w * d0 * d1
            cov[0, 2] += w * d0 * d2
            cov[1, 1] += w * d1 * d1
            cov[1, 2] += w * d1 * d2
            cov[2, 2] += w * d2 * d2
        cov[1, 0], cov[2, 0], cov[2, 1] = cov[0, 1], cov[0, 2], cov[1, 2]
        if not np.isfinite(cov).all():
            uu[r, :] = np.nan
            vv[r, :] = np.nan
            zz[r, :] = np.nan
            pmat[r, :, :] = np.nan
            frames[r, :, :] = np.nan
            continue
        _, vec = np.linalg.eigh(cov)
        n0, n1, n2 = vec[0, 0], vec[1, 0], vec[2, 0]
        if n0 * normal0[r, 0] + n1 * normal0[r, 1] + n2 * normal0[r, 2] < 0:
            n0, n1, n2 = -n0, -n1, -n2
        a0, a1, a2 = vec[0, 2], vec[1, 2], vec[2, 2]
        b0, b1, b2 = n1 * a2 - n2 * a1, n2 * a0 - n0 * a2, n0 * a1 - n1 * a0
        frames[r, 0, 0], frames[r, 0, 1], frames[r, 0, 2] = a0, a1, a2
        frames[r, 1, 0], frames[r, 1, 1], frames[r, 1, 2] = b0, b1, b2
        frames[r, 2, 0], frames[r, 2, 1], frames[r, 2, 2] = n0, n1, n2
        for p in range(k):
            x, y, z = pts[r, p, 0], pts[r, p, 1], pts[r, p, 2]
            uu[r, p] = x * a0 + y * a1 + z * a2
            vv[r, p] = x * b0 + y * b1 + z * b2
            zz[r, p] = x * n0 + y * n1 + z * n2
            up[0, p] = 1.0
            vp[0, p] = 1.0
        for d in range(deg):
            for p in range(k):
                up[d + 1, p] = up[d, p] * uu[r, p]
                vp[d + 1, p] = vp[d, p] * vv[r, p]
        for i in range(nmon):
            for p in range(k):
                pmat[r, i, p] = up[expo[i, 0], p] * vp[expo[i, 1], p]


def frames_design(pts: np.ndarray, wt: np.ndarray, normal0: np.ndarray, expo: np.ndarray, with_frames: bool = False):
    """Local coordinates (u, v, z), each (R, k), and the transposed design matrix (R, N, k) of the
    monomials ``expo`` in (u, v), from the weighted-PCA frames (module docstring of local_fit, step 3);
    with ``with_frames`` also the frames (R, 3, 3), rows a, b, n (n the direction of least weighted
    spread, oriented like ``normal0``; a that of the largest; b = n x a)."""
    rows, k = wt.shape
    uu, vv, zz = (np.empty((rows, k)) for _ in range(3))
    pmat = np.empty((rows, expo.shape[0], k))
    frames = np.empty((rows, 3, 3))
    _frames_design(
        np.ascontiguousarray(pts, dtype=np.float64),
        np.ascontiguousarray(wt, dtype=np.float64),
        np.ascontiguousarray(normal0, dtype=np.float64),
        np.ascontiguousarray(expo, dtype=np.int64),
        uu,
        vv,
        zz,
        pmat,
        frames,
    )
    return (uu, vv, zz, pmat, frames) if with_frames else (uu, vv, zz, pmat)
