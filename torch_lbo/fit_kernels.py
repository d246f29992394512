"""Compiled per-row kernels of the local-fit operator (:mod:`torch_lbo.local_fit`), serial numba.

One weighted least-squares fit per row: normal matrix, Jacobi scaling, Cholesky factorisation
once, then the two solves of the row (the height coefficients, then the Laplacian functional's
weights), where the batched ``np.linalg.solve`` spent most of its time in per-matrix call
overhead and factorised the same matrix twice. Serial ``@njit`` only (no ``parallel=True``): the
kernels run inside the forked workers of :mod:`torch_lbo.fit_build`, where numba's threading
layer must not have been started in the parent. Each row's arithmetic depends on that row's
inputs only, so results do not depend on how rows are grouped.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["fit_weights"]


@njit(cache=True)
def _fit_rows(pmat, wt, z, nm, out):  # pragma: no cover - compiled
    rows, _, k = pmat.shape
    m = np.empty((nm, nm))
    dg = np.empty(nm)
    y = np.empty(nm)
    a = np.empty(nm)
    for r in range(rows):
        # normal matrix M = P^T Phi P of the leading nm monomials, Jacobi-scaled, small ridge
        for i in range(nm):
            for j in range(i + 1):
                s = 0.0
                for p in range(k):
                    s += pmat[r, i, p] * wt[r, p] * pmat[r, j, p]
                m[i, j] = s
        for i in range(nm):
            dg[i] = np.sqrt(max(m[i, i], 1e-300))
        for i in range(nm):
            for j in range(i + 1):
                m[i, j] = m[i, j] / dg[i] / dg[j]
            m[i, i] += 1e-15
        # Cholesky M = L L^T in the lower triangle; a non-positive pivot marks the row non-finite
        ok = True
        for j in range(nm):
            s = m[j, j]
            for q in range(j):
                s -= m[j, q] * m[j, q]
            if not s > 0.0:
                ok = False
                break
            ljj = np.sqrt(s)
            m[j, j] = ljj
            for i in range(j + 1, nm):
                s = m[i, j]
                for q in range(j):
                    s -= m[i, q] * m[j, q]
                m[i, j] = s / ljj
        if not ok:
            for p in range(k):
                out[r, p] = np.nan
            continue
        # height coefficients: (D^-1 M D^-1) y = D^-1 P^T Phi z, c_h = D^-1 y
        for i in range(nm):
            s = 0.0
            for p in range(k):
                s += pmat[r, i, p] * wt[r, p] * z[r, p]
            y[i] = s / dg[i]
        _chol_solve(m, y, nm)
        hu, hv = y[1] / dg[1], y[2] / dg[2]
        huu, huv, hvv = 2 * y[3] / dg[3], y[4] / dg[4], 2 * y[5] / dg[5]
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
            s = 0.0
            for i in range(nm):
                s += a[i] * pmat[r, i, p]
            out[r, p] = s * wt[r, p]


@njit(cache=True)
def _chol_solve(low, b, n):  # pragma: no cover - compiled
    """Solve L L^T x = b in place (L in the lower triangle of ``low``)."""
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


def fit_weights(pmat: np.ndarray, wt: np.ndarray, z: np.ndarray, nm: int) -> np.ndarray:
    """Weights (R, k), in units of eps, of the Laplacian of the order fitted on the leading ``nm``
    monomials of ``pmat`` (R, N, k) (degree-ordered, N >= 6) with weights ``wt`` and heights ``z``
    (R, k); NaN rows where the normal matrix is not numerically positive definite."""
    out = np.empty(wt.shape)
    _fit_rows(
        np.ascontiguousarray(pmat, dtype=np.float64),
        np.ascontiguousarray(wt, dtype=np.float64),
        np.ascontiguousarray(z, dtype=np.float64),
        int(nm),
        out,
    )
    return out
