"""Moment correction of eq. (14): minimally changed weights that are exact on polynomials.

For a row x with off-diagonal weights w_p >= 0 (eq. (14)), local tangent coordinates
(u_p, v_p) = ((p - x) . e1, (p - x) . e2) and a set of monomials phi_k(u, v) (no constant), find

    w' = argmin sum_p (w'_p - w_p)^2 / w_p   subject to   sum_p w'_p phi_k(p) = (Delta phi_k)(x)

The Lagrangian gives w' = w (1 + Phi lambda) with (Phi^T W Phi) lambda = b - Phi^T w, W = diag(w),
b_k = (Delta phi_k)(0): 2 for u^2 and v^2, 0 for every other monomial. In tangent coordinates the
surface is a graph z = h(u, v) with h(0) = 0 and grad h(0) = 0, so the metric is the identity at
x with vanishing first derivatives and Delta_S f(x) = f_uu + f_vv there: a row exact on u, v and
the quadratics maps the coordinates to 2H n up to the cubic and higher terms of h, and exactness
on the cubics and quartics also removes the O(t) bias of the kernel's fourth moment.

Sets: ``"quadratic"`` (u, v, u^2, uv, v^2) and ``"quartic"`` (all 14 monomials of degree 1-4).
A quartic row falls back to the quadratic set when its moment matrix is ill-conditioned or the
correction is large (sum |w'| > 2 sum w); a quadratic row that still fails keeps eq. (14)'s
weights. Corrected weights can be negative: the operator is no longer a positive kernel.
"""

from __future__ import annotations

import logging

import numpy as np

from ..mesh.geometry import monomial_exponents, tangent_basis

__all__ = ["CORRECTIONS", "DEGREES", "correct_weights", "log_levels", "tangent_frames"]

log = logging.getLogger(__name__)

#: The monomial sets and their top degree.
DEGREES = {"quadratic": 2, "quartic": 4}
CORRECTIONS = tuple(DEGREES)

# A row whose moment matrix is worse conditioned than this (in kernel-width units) is not trusted.
_MAX_CONDITION = 1e10
# Fallback when the correction needs more than this much total |weight| relative to eq. (14):
# 2 (not 3) measured best on the paper's surfaces, docs/beyond.md.
_MAX_L1_RATIO = 2.0
# Rows per batch of small solves: bounds the (rows, ball, monomials) work arrays.
_CHUNK_ROWS = 4096


def _targets(exponents: list[tuple[int, int]], scale: np.ndarray) -> np.ndarray:
    """Delta (u^a v^b / s^(a+b)) at 0 for each row's scale s, shape (R, m)."""
    b = np.zeros((len(scale), len(exponents)))
    for k, (a, c) in enumerate(exponents):
        if (a, c) in ((2, 0), (0, 2)):
            b[:, k] = 2.0 / scale**2
    return b


def _padded(row_ptr: np.ndarray, rows: np.ndarray, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """Entries of the given CSR rows as (len(rows), max size) arrays.

    Returns the validity mask, the entry positions, then each array padded with zeros.
    """
    sizes = row_ptr[rows + 1] - row_ptr[rows]
    width = max(int(sizes.max()), 1)
    mask = np.arange(width)[None, :] < sizes[:, None]
    idx = np.where(mask, row_ptr[rows][:, None] + np.arange(width)[None, :], 0)

    def pad(a: np.ndarray) -> np.ndarray:
        if len(a) == 0:  # no off-diagonal entry at all (balls holding only their vertex)
            return np.zeros(idx.shape + a.shape[1:])
        return np.where(mask if a.ndim == 1 else mask[..., None], a[idx], 0)

    return (mask, idx) + tuple(pad(a) for a in arrays)


def _row_chunks(row_ptr: np.ndarray):
    """Chunks of rows ordered by their number of entries, so that each padded chunk wastes little."""
    order = np.argsort(np.diff(row_ptr), kind="stable")
    for start in range(0, len(order), _CHUNK_ROWS):
        yield order[start : start + _CHUNK_ROWS]


def _project(r: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Coordinates of padded offsets r (R, B, 3) along one axis per row (R, 3): (R, B)."""
    return np.einsum("rbk,rk->rb", r, axis)


def _rms_radius(u: np.ndarray, v: np.ndarray, ww: np.ndarray) -> np.ndarray:
    """Kernel-weighted RMS radius of each padded row, (R,): the unit the monomials are taken in."""
    return np.sqrt(np.maximum((ww * (u * u + v * v)).sum(1) / np.maximum(ww.sum(1), 1e-300), 1e-300))


def _condition(gram: np.ndarray) -> np.ndarray:
    """Condition numbers of a batch of symmetric positive semi-definite matrices, (R,)."""
    ev = np.linalg.eigvalsh(gram)  # cheaper than the SVD behind np.linalg.cond
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ev[:, 0] > 0, ev[:, -1] / ev[:, 0], np.inf)


def tangent_frames(
    rel: np.ndarray, w: np.ndarray, row_ptr: np.ndarray, normals: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tangent frames of the rows: the vertex normal tilted by a weighted quadratic fit.

    PCA of the ball fails when the ball is wider than the curvature radius (the smallest
    principal direction can become tangent); the area-weighted vertex normal is robust but only
    first-order accurate. We fit the height h = (p - x) . n ~ a u + b v + c u^2 + d uv + e v^2
    with the kernel weights and tilt n by the fitted gradient (a, b).

    Parameters
    ----------
    rel : (nnz, 3) p - x of every off-diagonal entry, row-major
    w : (nnz,) eq. (14) weights
    row_ptr : (R+1,) CSR pointer of the entries
    normals : (R, 3) unit vertex normals of the rows

    Returns
    -------
    n, e1, e2 : (R, 3) each, orthonormal, n with the orientation of ``normals``
    """
    n = normals.copy()
    e1, e2 = tangent_basis(n)
    for rows in _row_chunks(row_ptr):
        _, _, r, ww = _padded(row_ptr, rows, rel, w)
        u, v, h = _project(r, e1[rows]), _project(r, e2[rows]), _project(r, n[rows])
        s = _rms_radius(u, v, ww)[:, None]
        us, vs = u / s, v / s
        basis = np.stack([us, vs, us * us, us * vs, vs * vs], axis=2)  # (R, B, 5)
        weighted = basis * ww[..., None]
        gram = weighted.transpose(0, 2, 1) @ basis + 1e-12 * np.eye(5)
        rhs = np.einsum("rbi,rb->ri", weighted, h / s)
        ok = _condition(gram) < _MAX_CONDITION
        coef = np.zeros((len(rows), 5))
        coef[ok] = np.linalg.solve(gram[ok], rhs[ok][..., None])[..., 0]
        tilt = n[rows] - coef[:, :1] * e1[rows] - coef[:, 1:2] * e2[rows]
        n[rows] = tilt / np.linalg.norm(tilt, axis=1, keepdims=True)
    e1, e2 = tangent_basis(n)
    return n, e1, e2


def _solve_rows(u, v, ww, mask, kind):
    """Corrected weights of padded rows for one monomial set; (w', failed) per row."""
    exps = monomial_exponents(DEGREES[kind], constant=False)
    s = _rms_radius(u, v, ww)
    us, vs = u / s[:, None], v / s[:, None]
    top = max(a + b for a, b in exps)
    pu, pv = [np.ones_like(us)], [np.ones_like(vs)]
    for _ in range(top):
        pu.append(pu[-1] * us)
        pv.append(pv[-1] * vs)
    phi = np.empty(us.shape + (len(exps),))  # (R, B, m), monomials in kernel-width units
    for k, (a, b) in enumerate(exps):
        np.multiply(pu[a], pv[b], out=phi[..., k])
    weighted = phi * ww[..., None]
    gram = weighted.transpose(0, 2, 1) @ phi  # batched BLAS: faster than a 3-operand einsum
    resid = _targets(exps, s) - weighted.sum(axis=1)
    cond = _condition(gram)
    ok = np.isfinite(cond) & (cond < _MAX_CONDITION)
    lam = np.zeros(resid.shape)
    if ok.any():
        lam[ok] = np.linalg.solve(gram[ok], resid[ok][..., None])[..., 0]
    w_new = ww * (1.0 + (phi @ lam[..., None])[..., 0])
    w_new = np.where(mask, w_new, 0.0)
    too_big = np.abs(w_new).sum(1) > _MAX_L1_RATIO * ww.sum(1)
    failed = ~ok | too_big | ~np.isfinite(w_new).all(1)
    return w_new, failed


def correct_weights(
    rel: np.ndarray, w: np.ndarray, row_ptr: np.ndarray, normals: np.ndarray, kind: str
) -> tuple[np.ndarray, np.ndarray]:
    """Moment-corrected off-diagonal weights of every row (see the module docstring).

    Parameters
    ----------
    rel : (nnz, 3) p - x of every off-diagonal entry, row-major
    w : (nnz,) eq. (14) weights (>= 0)
    row_ptr : (R+1,) CSR pointer of the entries
    normals : (R, 3) unit vertex normals of the rows
    kind : "quadratic" or "quartic"

    Returns
    -------
    w_new : (nnz,) corrected weights
    row_order : (R,) int8, the degree each row is exact on: ``DEGREES[kind]`` as asked, 2 when a
        quartic row fell back to the quadratic set, 0 when left uncorrected (ill-conditioned)
    """
    if kind not in CORRECTIONS:
        raise ValueError(f"`correction` must be None or one of {CORRECTIONS}, got {kind!r}")
    n, e1, e2 = tangent_frames(rel, w, row_ptr, normals)
    w_new = w.copy()
    row_order = np.full(len(n), DEGREES[kind], dtype=np.int8)
    for rows in _row_chunks(row_ptr):
        mask, idx, r, ww = _padded(row_ptr, rows, rel, w)
        u, v = _project(r, e1[rows]), _project(r, e2[rows])
        best, failed = _solve_rows(u, v, ww, mask, kind)
        got = np.full(len(rows), DEGREES[kind], dtype=np.int8)
        if kind == "quartic" and failed.any():
            quad, failed_q = _solve_rows(u[failed], v[failed], ww[failed], mask[failed], "quadratic")
            best[failed] = quad
            got[failed] = np.where(failed_q, 0, 2)
            failed = got == 0
        else:
            got[failed] = 0
        best[failed] = ww[failed]
        row_order[rows] = got
        w_new[idx[mask]] = best[mask]
    return w_new, row_order


def log_levels(row_order: np.ndarray, kind: str) -> None:
    """One log line for a whole build: how many rows fell back (``correct_weights`` runs per block)."""
    if len(row_order):
        log.info(
            "moment correction (%s): %d rows fell back to quadratic, %d left uncorrected, of %d",
            kind,
            int((row_order == 2).sum()) if kind == "quartic" else 0,
            int((row_order == 0).sum()),
            len(row_order),
        )
