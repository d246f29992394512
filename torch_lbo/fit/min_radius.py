r"""Rows fitted at a length of the surface the user chooses: ``LocalizedLBO(..., min_radius=rho)``.

The default fit measures at the mesh's own spacing (28 nearest vertices), and at the surface's
curvature scale R* only where the mesh does not resolve the surface. On a scan whose detail the
mesh does not resolve, every such choice is tied to the triangulation: R* starts at the row's own
stencil radius, so at the rows whose curvature radius is below the mesh's spacing (features
of the scan's size) a 1-to-4 refinement of the same scan measures at half the length, and H there
changes by several times its median (the bunny of ``tests/data``: 95th percentile 5.1 / 4.5 of
the median |H|, docs/local-fit.md). A length given in the mesh's units is the same on every
triangulation of the surface:

* every row whose own stencil radius is below ``rho`` is refitted at the radius ``rho``, on k of
  the vertices within it chosen by farthest-point sampling from the row's vertex (the row keeps
  its k entries), at the row's order where that order resolves the surface there (the resolution
  and consistency tests of the fit at that radius), else order 2
  (:func:`torch_lbo.fit.scale.curvature_scale_rows` with R* fixed at ``rho``);
* rows already wider than ``rho`` (coarser parts of the mesh) keep their fit;
* the referee does not run (it judges rows at the mesh's own spacing).

The operator then converges to the surface smoothed at ``rho``, not to the surface: its error on
a smooth surface is the fit's at radius ``rho`` (~(rho |II|)^m at order m where resolved, order 2's
~(rho |II|)^2 elsewhere), at any resolution. It is the scale-space measurement of scans, for
curvature and features that must agree across triangulations; it is not for convergence.
"""

from __future__ import annotations

import math
import numbers
import warnings

import numpy as np

from ..mesh.geometry import monomial_exponents
from ..methods import user_stacklevel
from ..progress import progress_bar
from .reasons import NONE, UNRESOLVED
from .scale import curvature_scale_rows

__all__ = ["check_min_radius", "refit_at_radius"]

#: the candidates searched per row are at most this many times k (memory and time: ~7,000
#: candidates per row at k = 28, in blocks of 32 rows)
MAX_SEARCH = 256

#: rows per call of the fit (one progress step)
_CHUNK = 4096

#: a row whose farthest fitted vertex is nearer than this fraction of ``rho`` did not reach it
_REACHED = 0.75


def check_min_radius(value, referee) -> float:
    """``min_radius`` as a float, or the error that names it (before any work of the build)."""
    ok = not isinstance(value, bool) and isinstance(value, numbers.Real) and math.isfinite(value) and value > 0
    if not ok:
        raise ValueError(
            "`min_radius` must be a positive finite length in the mesh's units (e.g. 3 mean edge lengths) "
            f"or None (fit at the mesh's own spacing), got {value!r}"
        )
    if referee:
        raise ValueError(
            "`referee=True` does not apply with `min_radius` (the referee judges rows at the mesh's own "
            "spacing): drop one of them"
        )
    return float(value)


def refit_at_radius(
    v, graph, rows, indptr, cols, vals, level, reason, radius, reaches, rho, k_of, fit_options, progress=None
):
    """The rows narrower than ``rho`` refitted at ``rho`` (module docstring); returns the new CSR
    (indptr, cols, vals) and updates ``level``, ``reason``, ``radius``, ``reaches`` in place.

    Parameters
    ----------
    v : (V, 3) float64; graph : the mesh's SurfaceGraph; rows : (R,) int64 the built rows
    indptr, cols, vals : the fit's CSR (R, V), columns sorted per row, the diagonal included
    level, reason, radius, reaches : (R,) the fit's per-row arrays
    rho : float, the length
    k_of : callable(boundary: bool) -> (order, k, max_stability) of the interior / boundary rows
    fit_options : dict of curvature_scale_rows' other keywords (support, min_normal_dot, consistency,
        resolved)
    progress : the build's ``progress`` (a tqdm bar over the refitted rows)
    """
    n = v.shape[0]
    taken = []  # (positions, (P, k) columns, values, filled) per group
    short_rows = []
    bar = progress_bar(int((radius < rho).sum()), f"fit at min_radius={rho:g}", progress)
    for boundary in (False, True):
        m, k, limit = k_of(boundary)
        at = np.flatnonzero((radius < rho) & (graph.on_boundary[rows] == boundary))
        if at.size == 0:
            continue
        # enough candidates to cover rho: the k nearest cover ~radius^2, rho^2 needs (rho/radius)^2 k
        need = np.percentile((rho / np.maximum(radius[at], 1e-300)) ** 2, 90)
        search = int(np.clip(np.ceil(2.0 * need), 2, MAX_SEARCH))
        start = np.full(at.size, float(rho))
        expo = monomial_exponents(m)
        parts = []
        for c0 in range(0, at.size, _CHUNK):  # in chunks, for the progress bar
            sub = slice(c0, c0 + _CHUNK)
            parts.append(
                curvature_scale_rows(
                    v,
                    graph,
                    rows[at[sub]],
                    start[sub],
                    start[sub],
                    k,
                    expo,
                    search=search,
                    max_stability=limit,
                    **fit_options,
                )
            )
            bar.update(len(at[sub]))
        out_cols, out_vals, _, out_level, ok = (np.concatenate([p[i] for p in parts]) for i in range(5))
        at, out_cols, out_vals, out_level = at[ok], out_cols[ok], out_vals[ok], out_level[ok]
        filled = out_cols < n
        reach = np.linalg.norm(v[np.where(filled, out_cols, 0)] - v[rows[at]][:, None, :], axis=2)
        reach = np.where(filled, reach, 0.0).max(1)
        short_rows.append(reach[reach < _REACHED * rho])
        taken.append((at, out_cols, out_vals, filled))
        level[at] = out_level
        reason[at] = np.where(out_level == m, NONE, UNRESOLVED)
        radius[at] = np.maximum(reach, radius[at])
        reaches[at] = (graph.on_boundary[np.minimum(out_cols, n - 1)] & filled).any(1)
    bar.close()
    short = np.concatenate(short_rows) if short_rows else np.zeros(0)
    if short.size:
        warnings.warn(
            f"min_radius={rho:g}: {short.size} of {len(rows)} rows were fitted within a smaller radius (median "
            f"{np.median(short):.3g}): their part of the surface (or the {MAX_SEARCH * k_of(False)[1]} nearest "
            "vertices searched) does not reach that far; pass a smaller min_radius for one scale everywhere",
            UserWarning,
            stacklevel=user_stacklevel(),
        )
    if not taken:
        return indptr, cols, vals
    # splice: the old entries of the rows not refitted, then the new rows' (each row's columns come
    # from one source, already sorted), ordered by row with a stable sort
    replaced = np.zeros(len(rows), dtype=bool)
    for at, *_ in taken:
        replaced[at] = True
    row_of = np.repeat(np.arange(len(rows)), np.diff(indptr))
    keep = ~replaced[row_of]
    parts_row, parts_col, parts_val = [row_of[keep]], [cols[keep]], [vals[keep]]
    for at, out_cols, out_vals, filled in taken:
        parts_row.append(np.broadcast_to(at[:, None], filled.shape)[filled])
        parts_col.append(out_cols[filled].astype(cols.dtype))
        parts_val.append(out_vals[filled])
    row_all = np.concatenate(parts_row)
    by_row = np.argsort(row_all, kind="stable")
    out_ptr = np.concatenate([[0], np.cumsum(np.bincount(row_all, minlength=len(rows)))]).astype(indptr.dtype)
    return out_ptr, np.concatenate(parts_col)[by_row], np.concatenate(parts_val)[by_row]
