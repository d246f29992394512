"""Eq. (14) of Li, Xu & Zhang (2015): parameters t and r, and assembly of the sparse operator.

For each row vertex x and each vertex p of its geodesic ball V_r(x) = {p : d(p, x) <= r_x},

    w_xp = 1 / (4 pi t_x^2) * A(p) / 3 * exp(-d(p, x)^2 / (4 t_x)),      p != x
    w_xx = -sum_{p != x} w_xp

so that (L f)(x) = sum_p w_xp (f(p) - f(x)) approximates the Laplace-Beltrami operator
Delta = div grad (negative semi-definite; Delta x = 2 H, eq. (4)). Everything here is NumPy
float64; :class:`torch_lbo.LocalizedLBO` wraps it as a torch module.
"""

from __future__ import annotations

import logging
import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from .geodesics import TruncatedBalls
from .geometry import mean_edge_lengths, one_ring_areas
from .mesh_checks import as_numpy

__all__ = [
    "PRESETS",
    "OperatorParameters",
    "assemble",
    "corrected_assemble",
    "kernel_times",
    "reference_length",
    "resolve_parameters",
    "symmetric_assemble",
    "truncation_radii",
]

log = logging.getLogger(__name__)

#: (beta, gamma) of t = beta * d**gamma fitted in Section 5: eq. (20) on three-directional
#: ("regular") meshes and eq. (21) on unstructured meshes, in the paper's units.
PRESETS: dict[str, tuple[float, float]] = {
    "regular": (0.2601, 1.7947),
    "unstructured": (0.0568, 0.9215),
}


def reference_length(vertices: np.ndarray, faces: np.ndarray) -> float:
    """The length unit of ``scale="auto"``: sqrt(A / (4 pi)), A the total surface area.

    It is the radius of the sphere with the same area. The presets were fitted on surfaces whose
    curvature radii are of order one (B0 = u^2 on the unit square has radius of curvature 1.4 at
    the fitting point); by the Willmore inequality a closed surface measured in this unit has an
    RMS mean curvature of at least one, so the presets see the conditions they were fitted in,
    and the unit is proportional to the mesh's size (scale covariance) but independent of its
    resolution (convergence).
    """
    return math.sqrt(float(one_ring_areas(vertices, faces).sum()) / 3.0 / (4.0 * math.pi))


def kernel_times(d: np.ndarray, beta: float, gamma: float, scale: float) -> np.ndarray:
    """t = scale^2 * beta * (d / scale)^gamma: the preset applied to lengths measured in ``scale``."""
    return scale**2 * beta * (d / scale) ** gamma


def truncation_radii(
    vertices: np.ndarray,
    faces: np.ndarray,
    t: np.ndarray,
    eta: float,
    scale: float,
    rows: np.ndarray,
) -> np.ndarray:
    """r_x of eq. (22), r = sqrt(-4 t ln(4 pi t^2 eta / T_x)), for the vertices ``rows``.

    T_x = sqrt(sum_c (|c(x)| A(S) + ||c||_L1)^2) over the coordinates c, with the area and the L1
    norms by the same lumped quadrature as eq. (14). The bound behind eq. (22) holds for the
    coordinates measured from any origin, since only c(y) - c(x) enters the integral; we measure
    them from the area centroid, which makes r independent of where the mesh sits in space.
    Lengths are measured in ``scale`` (``t`` is given in mesh units), so that scaling the mesh
    scales r. Where the logarithm is not negative (tiny meshes, huge eta) r is floored at
    3 sqrt(t), the radius at which the Gaussian has fallen to e^(-9/4).
    """
    mass = one_ring_areas(vertices, faces) / 3.0 / scale**2
    area = mass.sum()
    centroid = (mass[:, None] * vertices).sum(0) / area
    x = (vertices - centroid) / scale
    l1 = (mass[:, None] * np.abs(x)).sum(0)
    T = np.sqrt(((np.abs(x[rows]) * area + l1) ** 2).sum(1))
    ts = t[rows] / scale**2
    log_ratio = np.log(T / (4.0 * math.pi * ts**2 * eta))
    r = scale * np.sqrt(4.0 * ts * np.maximum(log_ratio, 0.0))
    floor = 3.0 * np.sqrt(t[rows])
    if (r < floor).any():
        log.warning(
            "eq. (22) gives r < 3 sqrt(t) at %d vertices (mesh too small for eta=%g): using 3 sqrt(t)",
            int((r < floor).sum()),
            eta,
        )
    return np.maximum(r, floor)


@dataclass
class OperatorParameters:
    """The resolved parameters of one build.

    Attributes
    ----------
    t : (V,) float64, kernel time t_x of every vertex (mesh units squared)
    r : (R,) float64, truncation radius of every built row (mesh units)
    rows : (R,) int64, the built rows
    scale : float, the length unit the presets were applied in
    beta, gamma : float or None, the law t = beta d^gamma when one was used
    """

    t: np.ndarray
    r: np.ndarray
    rows: np.ndarray
    scale: float
    beta: float | None
    gamma: float | None


def _positive_per_vertex(value: Any, name: str, n: int) -> np.ndarray:
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        arr = np.full(n, float(value))
    else:
        arr = as_numpy(value, name)
        if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
            raise TypeError(f"`{name}` must be a positive number or a (V,) float array, got dtype {arr.dtype}")
        if arr.ndim == 0:
            arr = np.full(n, float(arr))
        elif arr.shape != (n,):
            raise ValueError(f"`{name}` should be a scalar or have shape (V,) = ({n},), got {tuple(arr.shape)}")
        arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)) or not np.all(arr > 0):
        bad = np.flatnonzero(~(np.isfinite(arr) & (arr > 0)))
        raise ValueError(
            f"`{name}` must be positive and finite, got {arr[bad[0]]!r} at vertex {bad[0]} ({bad.size} bad value(s))"
        )
    return arr


def _positive_scalar(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"`{name}` must be a positive number, got {type(value).__name__} {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"`{name}` must be positive and finite, got {value!r}")
    return float(value)


def resolve_parameters(
    vertices: np.ndarray,
    faces: np.ndarray,
    rows: np.ndarray,
    *,
    preset: str = "unstructured",
    beta: float | None = None,
    gamma: float | None = None,
    t: Any = None,
    r: Any = None,
    eta: float = 1e-4,
    scale: Any = "auto",
    law_factor: float = 1.0,
    radius_in_sqrt_t: float | None = None,
) -> OperatorParameters:
    """Turn the user's options into per-vertex t and per-row r (see :class:`LocalizedLBO`).

    ``law_factor`` multiplies the t of a law (preset or beta/gamma, not a given ``t``);
    ``radius_in_sqrt_t`` replaces eq. (22) by r = that * sqrt(t) when ``r`` is not given.
    """
    n = vertices.shape[0]
    if isinstance(scale, str):
        if scale != "auto":
            raise ValueError(f"`scale` must be 'auto' or a positive length, got {scale!r}")
        scale_value = reference_length(vertices, faces)
    else:
        scale_value = _positive_scalar(scale, "scale")
    eta = _positive_scalar(eta, "eta")
    if eta >= 1:
        raise ValueError(f"`eta` is the truncation error threshold of eq. (22) and must be < 1, got {eta!r}")

    if t is not None:
        if beta is not None or gamma is not None:
            raise ValueError("give either `t` or (`beta`, `gamma`), not both")
        t_arr = _positive_per_vertex(t, "t", n)
        used_beta = used_gamma = None
    else:
        if (beta is None) != (gamma is None):
            raise ValueError(f"`beta` and `gamma` go together, got beta={beta!r}, gamma={gamma!r}")
        if beta is None:
            if not isinstance(preset, str) or preset not in PRESETS:
                raise ValueError(f"`preset` must be one of {tuple(PRESETS)}, got {preset!r}")
            used_beta, used_gamma = PRESETS[preset]
        else:
            used_beta, used_gamma = _positive_scalar(beta, "beta"), _positive_scalar(gamma, "gamma")
        t_arr = law_factor * kernel_times(mean_edge_lengths(vertices, faces), used_beta, used_gamma, scale_value)

    if r is not None:
        r_arr = _positive_per_vertex(r, "r", n)[rows]
    elif radius_in_sqrt_t is not None:
        r_arr = radius_in_sqrt_t * np.sqrt(t_arr[rows])
    else:
        r_arr = truncation_radii(vertices, faces, t_arr, eta, scale_value, rows)
    return OperatorParameters(t_arr, r_arr, rows, scale_value, used_beta, used_gamma)


# Entries per block of the assembly: its temporaries (~60 bytes per entry) stay near 60 MB.
_ASSEMBLY_ENTRIES = 1 << 20
# The same for the moment correction, whose temporaries are several hundred bytes per entry.
_CORRECTION_ENTRIES = 1 << 16


def _row_blocks(indptr: np.ndarray, entries: int):
    """Consecutive row blocks of about ``entries`` entries each (at least one row).

    Yields ``(a, b, lo, hi, local_row)``: rows [a, b), their entries [lo, hi), and each entry's
    row within the block (hi - lo,) int64.
    """
    n_rows = len(indptr) - 1
    a = 0
    while a < n_rows:
        b = int(np.searchsorted(indptr, indptr[a] + entries, side="right")) - 1
        b = min(max(b, a + 1), n_rows)
        local_row = np.repeat(np.arange(b - a), np.diff(indptr[a : b + 1]))
        yield a, b, int(indptr[a]), int(indptr[b]), local_row
        a = b


def assemble(
    balls: TruncatedBalls,
    params: OperatorParameters,
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    overwrite: bool = False,
) -> np.ndarray:
    """Entries of eq. (14) in the balls' CSR layout (row i of ``params.rows`` is ``balls`` row i).

    Parameters
    ----------
    overwrite : bool
        Write the values into ``balls.distances`` (which then no longer holds distances) instead
        of a new array: the build then needs no second array per entry.

    Returns
    -------
    values : (nnz,) in ``balls.distances``' dtype (computed in float64), w_xp off the diagonal, -sum of the row's w_xp on it
    """
    mass = one_ring_areas(vertices, faces) / 3.0
    out = balls.distances if overwrite else np.empty_like(balls.distances)
    for a, b, lo, hi, local_row in _row_blocks(balls.indptr, _ASSEMBLY_ENTRIES):
        x = params.rows[a:b]
        tx = params.t[x][local_row]
        cols = balls.indices[lo:hi]
        d = balls.distances[lo:hi].astype(np.float64, copy=False)
        w = mass[cols] * np.exp(-(d**2) / (4.0 * tx)) / (4.0 * math.pi * tx**2)
        diag = cols == x[local_row]
        w[diag] = 0.0
        w[diag] = -np.bincount(local_row, weights=w, minlength=b - a)[local_row[diag]]
        out[lo:hi] = w
    return out


def symmetric_assemble(
    balls: TruncatedBalls,
    params: OperatorParameters,
    vertices: np.ndarray,
    faces: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The symmetrizable variant of eq. (14): L = M^-1 W with W symmetric, M diagonal positive.

    Eq. (14) reads L = C (K A - diag(K a)) with C = diag(1 / (4 pi t_x^2)), A = diag(a),
    a_p = A(p)/3 and K_xp = exp(-d^2 / 4 t_x). With one time per pair, t_xp = sqrt(t_x t_p),
    the normalised kernel G_xp = exp(-d^2 / 4 t_xp) / (4 pi t_xp^2) is symmetric, and on the
    union of the balls (d_xp from either row; their mean where both rows have it, which only
    differs for the heat backend)

        W_xp = a_x G_xp a_p (x != p),   W_xx = -sum_p W_xp,   M = diag(a)

    give (M^-1 W f)(x) = sum_p G_xp a_p (f(p) - f(x)), eq. (14) with t_xp in place of t_x.
    W is symmetric with non-negative off-diagonal and zero row sums, so -W is positive
    semi-definite and W psi = -lambda M psi has real eigenvalues lambda >= 0 and M-orthogonal
    eigenvectors.

    Returns
    -------
    indptr : (V+1,) int64 and cols : (nnz,) int32, the CSR pattern of W (columns sorted per row)
    values : (nnz,) float64, entries of W
    mass : (V,) float64, the diagonal of M
    """
    import scipy.sparse as sp

    n = vertices.shape[0]
    mass = one_ring_areas(vertices, faces) / 3.0
    # B holds d + c (c = the largest radius: never 0, so that scipy's sum, which drops zeros,
    # keeps every entry of the union; and on the scale of d, so that subtracting it back loses
    # nothing that matters) and ones; B + B.T and ones + ones.T then share the union's pattern,
    # with d1 + d2 + 2c and 2 where both rows have the pair, d + c and 1 where one has it.
    shift = float(params.r.max())
    shifted = sp.csr_matrix((balls.distances + shift, balls.indices, balls.indptr), shape=(n, n))
    ones = sp.csr_matrix((np.ones(len(balls.indices)), balls.indices, balls.indptr), shape=(n, n))
    total = (shifted + shifted.T.tocsr()).tocsr()
    del shifted
    count = (ones + ones.T.tocsr()).tocsr()
    del ones
    total.sort_indices()
    count.sort_indices()
    indptr, cols = total.indptr.astype(np.int64), total.indices
    values = total.data  # overwritten block by block: distances, then weights
    np.divide(values, count.data, out=values)
    values -= shift
    del count
    for a, b, lo, hi, local_row in _row_blocks(indptr, _ASSEMBLY_ENTRIES):
        x = a + local_row
        p = cols[lo:hi]
        txp = np.sqrt(params.t[x] * params.t[p])
        w = mass[x] * mass[p] * np.exp(-(values[lo:hi] ** 2) / (4.0 * txp)) / (4.0 * math.pi * txp**2)
        diag = p == x
        w[diag] = 0.0
        w[diag] = -np.bincount(local_row, weights=w, minlength=b - a)[local_row[diag]]
        values[lo:hi] = w
    return indptr, cols, values, mass


def corrected_assemble(
    balls: TruncatedBalls,
    params: OperatorParameters,
    vertices: np.ndarray,
    faces: np.ndarray,
    kind: str,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (14) with moment-corrected off-diagonal weights (:mod:`torch_lbo.correction`).

    Returns
    -------
    values : (nnz,) float64, in the balls' CSR layout: corrected w'_xp off the diagonal, -sum of the row's w' on it
    level : (R,) int8, per row: 0 corrected as asked, 1 fell back to quadratic, 2 uncorrected
    """
    from .correction import correct_weights
    from .geometry import vertex_normals

    # in place over the distances, then corrected block by block: the temporaries (tangent
    # coordinates, moment systems) of one block of rows at a time, not of the whole operator
    w = assemble(balls, params, vertices, faces, overwrite=True)
    normals = vertex_normals(vertices, faces)
    level = np.empty(len(params.rows), dtype=np.int8)
    for a, b, lo, hi, local_row in _row_blocks(balls.indptr, _CORRECTION_ENTRIES):
        x = params.rows[a:b][local_row]
        cols = balls.indices[lo:hi]
        off = cols != x
        off_rows = local_row[off]
        ptr = np.zeros(b - a + 1, dtype=np.int64)
        np.cumsum(np.bincount(off_rows, minlength=b - a), out=ptr[1:])
        rel = vertices[cols[off]] - vertices[x[off]]
        block = w[lo:hi]
        w_off, level[a:b] = correct_weights(rel, block[off], ptr, normals[params.rows[a:b]], kind)
        block[off] = w_off
        block[~off] = -np.bincount(off_rows, weights=w_off, minlength=b - a)[local_row[~off]]
    return w, level
