r"""The referee: each coarse row's value on the surface itself, chosen a posteriori.

Where a stencil spans a large part of the curvature radius (coarse meshes) the fit's error on the
surface's own coordinates (L x = 2 H n) is its truncation of the height, while a one-ring row can
be far more accurate there (the intrinsic Delaunay row on a symmetric lattice, where its errors
cancel). That cancellation is special to the coordinate functions: on general smooth functions
the same one-ring rows are 10-100x *less* accurate than the fit, so the row keeps its fit and
gets one more exactness condition instead. Per candidate row, with n the direction of the fit's
L x (so L x = s n):

* b = n . L6 x (an order-6 fit on 48 neighbours at the row's own scale: the referee; a row whose
  order-6 fit falls back is not refereed, and is not refitted at the curvature scale), c = n .
  (M^-1 W x)_i (the intrinsic Delaunay row, :func:`torch_lbo.fem.intrinsic.intrinsic_laplacian`);
* where |c - b| < |s - b|: w <- w + (c - s) theta r / sum(theta r^2), theta the fit weights
  (1 - d/eps)^4 and r the theta-weighted least-squares residual of the heights n . (x_j - x_i)
  against the monomials of degree <= 5 in the tangent coordinates. The change annihilates every
  polynomial of degree <= 5 (the row stays exact on the fit's polynomials, constants still map to
  0) and makes n . L x = c; on other functions it is of the size of the fit's own error.

Candidates: interior rows at the requested order whose stencil reaches no boundary, where
stencil radius x |L x| / 2 > :data:`REFEREE_RESOLUTION` (0.41, 0.20, 0.10, 0.052, 0.026 on
icospheres of 642 ... 163,842 vertices): finer rows' truncation, ~ (rho kappa)^4, is below ~1e-6
and skipping them keeps the build cost at 164k and 1M vertices. Rows with H ~ 0 are never
refereed. Refereed rows carry :data:`torch_lbo.fit.reasons.REFEREED` in ``op.row_fallback``.
Measurements (18 coarse cells, general functions, cost): docs/local-fit.md, "The referee".
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..fem.intrinsic import intrinsic_laplacian
from ..mesh.geometry import monomial_exponents, monomials, tangent_basis
from ._qr import least_squares_residuals
from .reasons import REFEREED

__all__ = ["REFEREE_RESOLUTION", "referee_rows"]

#: rows with stencil radius x |H| above this are refereed (module docstring)
REFEREE_RESOLUTION = 0.07

#: the intrinsic value is taken where it is this much closer to the referee than the fit is (0.5
#: and 0.25 were measured: they leave the coarse regular sphere and torus failing issue #23)
_MARGIN = 1.0

#: the correction's polynomial degree: it annihilates monomials up to this degree (needs > 21 points)
_DEGREE = 5

#: a correction larger than this times the row's off-diagonal |w| sum is not applied (a stencil
#: whose heights are nearly a degree-5 polynomial: the residual is too small to carry it without
#: amplifying noise; measured |delta| / |w| 1.0-2.8 on icospheres, up to 12 on jittered tori)
_MAX_CHANGE = 4.0

#: rows corrected per batch (peak ~ _BLOCK x 28 x 21 x 8 bytes x a few: ~100 MB)
_BLOCK = 4096


def _apply_rows(indptr, cols, vals, x):
    return sp.csr_matrix((vals, cols, indptr), shape=(len(indptr) - 1, x.shape[0])) @ x


def _correction(root, pu, pv, z, eps, target, degree, counts):
    """(P, K) delta = target theta r / sum(theta r^2) (r: the heights' residual against the monomials
    of ``degree``) and (P,) whether it does what it must, checked in floating point: delta . z =
    target and delta . u = delta . v = 0 to 1e-6 of the target (else rounding carried it)."""
    design = root[..., None] * monomials(pu, pv, monomial_exponents(degree))
    # the residual is ~(rho kappa)^4 of y on fine rows: least_squares_residuals subtracts the fitted
    # polynomial with the design itself before projecting (projecting y directly would carry the
    # projection's rounding x cond(design) x |y|, measured larger than the residual at 32,000 points)
    res = least_squares_residuals(design, root * z, counts)
    den = (res * res).sum(1)
    delta = target[:, None] * root * res / np.where(den > 0, den, 1.0)[:, None]
    tol = 1e-6 * np.abs(target) + 1e-300
    ok = (den > 0) & np.isfinite(delta).all(1)
    ok &= np.abs((delta * z).sum(1) - target) <= tol
    ok &= (np.abs((delta * pu).sum(1)) * eps <= tol) & (np.abs((delta * pv).sum(1)) * eps <= tol)
    return np.where(ok[:, None], delta, 0.0), ok


def _intrinsic_rows(v, faces, at):
    """(P, 3) (M^-1 W x) at the vertices ``at``: on the whole mesh, or where they are few (< 1/4 of
    the vertices) on the faces within three rings of them, so that a large mesh with a few coarse
    rows does not pay a whole intrinsic Delaunay build (the rows three rings in are the same:
    checked on the bunny and a random sphere, to rounding)."""
    if 4 * at.size >= v.shape[0]:
        w, mass = intrinsic_laplacian(v, faces, rescale=False)
        return (w[at] @ v) / mass[at, None]
    near = np.zeros(v.shape[0], dtype=bool)
    near[at] = True
    for _ in range(3):
        near[faces[near[faces].any(1)]] = True
    sub = faces[near[faces].any(1)]
    used, local = np.unique(sub, return_inverse=True)
    w, mass = intrinsic_laplacian(v[used], local.reshape(sub.shape), rescale=False)
    pos = np.searchsorted(used, at)
    return (w[pos] @ v[used]) / mass[pos, None]


def referee_rows(vertices, faces, rows, indptr, cols, vals, level, reason, reaches, radius, order, fit_rows, graph):
    """Referee the rows in place (``vals``, ``reason``); returns the number of rows changed.

    Parameters
    ----------
    vertices : (V, 3) float64, faces : (F, 3) int64; rows : (R,) int64, the built rows
    indptr, cols, vals : the fit's CSR (R, V); ``vals`` is modified in place
    level, reason, reaches, radius : (R,) per-row order, fallback code (modified in place: the
        :data:`REFEREED` flag), whether the stencil holds a boundary vertex, stencil radius
    order : the requested interior order
    fit_rows : callable (rows, order) -> (indptr, cols, vals, level, ...), the fit of other rows
    graph : the mesh's :class:`torch_lbo.neighbourhoods.surface.SurfaceGraph`
    """
    v = vertices
    lx = _apply_rows(indptr, cols, vals, v)
    s = np.linalg.norm(lx, axis=1)
    count = np.diff(indptr)
    need = monomial_exponents(_DEGREE).shape[0] + 4
    cand = np.flatnonzero(
        (level == order) & ~reaches & ~graph.on_boundary[rows] & (count >= need) & (radius * s / 2 > REFEREE_RESOLUTION)
    )
    if cand.size == 0:
        return 0
    n = lx[cand] / s[cand, None]
    ip6, ix6, w6, lv6 = fit_rows(rows[cand], 6)[:4]
    b = (_apply_rows(ip6, ix6, w6, v) * n).sum(1)
    c = (_intrinsic_rows(v, faces, rows[cand]) * n).sum(1)
    s_c = s[cand]
    take = (lv6 == 6) & (np.abs(c - b) < _MARGIN * np.abs(s_c - b))
    cand, n, c, s_c = cand[take], n[take], c[take], s_c[take]
    if cand.size == 0:
        return 0
    changed = 0
    for b0 in range(0, cand.size, _BLOCK):  # bounded memory: (block, k, 21) design matrices
        part = slice(b0, b0 + _BLOCK)
        ok = _correct_block(v, rows, indptr, cols, vals, count, cand[part], n[part], c[part] - s_c[part])
        reason[cand[part][ok]] |= REFEREED
        changed += int(ok.sum())
    return changed


def _correct_block(v, rows, indptr, cols, vals, count, cand, n, target):
    """Add the correction to the rows ``cand`` (positions in ``rows``) in place; (P,) which were changed."""
    # dense (P, K) stencils of the taken rows, padded with weight 0
    width = int(count[cand].max())
    slot = np.arange(width)
    filled = slot[None, :] < count[cand, None]
    at = np.where(filled, indptr[cand, None] + slot[None, :], 0)
    d = np.where(filled[..., None], v[cols[at]] - v[rows[cand], None, :], 0.0)
    dist = np.linalg.norm(d, axis=2)
    eps = 1.1 * dist.max(1)
    theta = np.where(filled, (1 - dist / eps[:, None]) ** 4, 0.0)
    e1, e2 = tangent_basis(n)
    pu = np.einsum("pkd,pd->pk", d, e1) / eps[:, None]
    pv = np.einsum("pkd,pd->pk", d, e2) / eps[:, None]
    z = np.einsum("pkd,pd->pk", d, n)
    root = np.sqrt(theta)
    delta, ok = _correction(root, pu, pv, z, eps, target, _DEGREE, count[cand])
    again = np.flatnonzero(~ok)
    if again.size:
        # degree 5 on ~28 points is nearly square where the outer weights vanish: its residual can be
        # rounding noise (measured on a 32,000-point random sphere); degree 4 keeps 13 free directions
        sub = (root[again], pu[again], pv[again], z[again], eps[again], target[again])
        delta[again], ok[again] = _correction(*sub, _DEGREE - 1, count[cand][again])
    w = vals[at] * filled
    offd = filled & (cols[at] != rows[cand, None])
    size = np.abs(np.where(offd, w, 0.0)).sum(1)
    ok &= np.abs(delta).sum(1) <= _MAX_CHANGE * size
    hit = filled & ok[:, None]
    vals[at[hit]] += delta[hit]
    # delta sums to 0 only to the rounding of the QR (|delta| ~ |w|): the diagonal is set to minus
    # the off-diagonal sum again, so constants map to exactly 0 as in every fit row
    w = vals[at] * filled
    diag = np.argmax(cols[at] == rows[cand, None], axis=1)
    sums = np.where(offd, w, 0.0).sum(1)
    pick = np.flatnonzero(ok)
    vals[at[pick, diag[pick]]] = -sums[pick]
    return ok
