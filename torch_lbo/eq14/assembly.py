"""Assembly of eq. (14) and its variants from truncated balls, in the balls' CSR layout.

Every function takes the lumped mass ``mass`` = A(p)/3 (computed once per build) and writes the
entries row block by row block, so that the temporaries of one block of about
``_ASSEMBLY_ENTRIES`` entries are alive at a time, not those of the whole operator. The kernel
itself is :mod:`torch_lbo.eq14.kernel`'s.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..geodesics import TruncatedBalls
from .kernel import close_rows, heat_kernel
from .moments import correct_weights
from .parameters import OperatorParameters

__all__ = ["assemble", "corrected_assemble", "row_blocks", "symmetric_assemble"]

# Entries per block of the assembly: its temporaries (~60 bytes per entry) stay near 60 MB.
_ASSEMBLY_ENTRIES = 1 << 20
# The same for the moment correction, whose temporaries are several hundred bytes per entry.
_CORRECTION_ENTRIES = 1 << 16


def row_blocks(indptr: np.ndarray, entries: int):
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
    mass: np.ndarray,
    *,
    overwrite: bool = False,
) -> np.ndarray:
    """Entries of eq. (14) in the balls' CSR layout (row i of ``params.rows`` is ``balls`` row i).

    Parameters
    ----------
    balls : the rows' balls with their distances
    params : the build's t (per vertex) and rows
    mass : (V,) float64, the lumped mass A(p)/3
    overwrite : bool
        Write the values into ``balls.distances`` (which then no longer holds distances) instead
        of a new array: the build then needs no second array per entry.

    Returns
    -------
    values : (nnz,) in ``balls.distances``' dtype (computed in float64), w_xp off the diagonal,
        -sum of the row's w_xp on it
    """
    out = balls.distances if overwrite else np.empty_like(balls.distances)
    for a, b, lo, hi, local_row in row_blocks(balls.indptr, _ASSEMBLY_ENTRIES):
        x = params.rows[a:b]
        cols = balls.indices[lo:hi]
        d = balls.distances[lo:hi].astype(np.float64, copy=False)
        w = heat_kernel(d, params.t[x][local_row], mass[cols])
        out[lo:hi] = close_rows(w, local_row, cols == x[local_row], b - a)
    return out


def symmetric_assemble(
    balls: TruncatedBalls,
    params: OperatorParameters,
    mass: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
    """
    n = len(mass)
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
    for a, b, lo, hi, local_row in row_blocks(indptr, _ASSEMBLY_ENTRIES):
        x = a + local_row
        p = cols[lo:hi]
        w = heat_kernel(values[lo:hi], np.sqrt(params.t[x] * params.t[p]), mass[x] * mass[p])
        values[lo:hi] = close_rows(w, local_row, p == x, b - a)
    return indptr, cols, values


def corrected_assemble(
    balls: TruncatedBalls,
    params: OperatorParameters,
    mass: np.ndarray,
    vertices: np.ndarray,
    normals: np.ndarray,
    kind: str,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (14) with moment-corrected off-diagonal weights (:mod:`torch_lbo.eq14.moments`).

    Parameters
    ----------
    normals : (V, 3) unit vertex normals (the tangent frames start from them)
    kind : a name of :data:`torch_lbo.eq14.moments.CORRECTIONS`

    Returns
    -------
    values : (nnz,) float64, in the balls' CSR layout: corrected w'_xp off the diagonal, -sum of the row's w' on it
    row_order : (R,) int8, the degree each row is exact on (:func:`torch_lbo.eq14.moments.correct_weights`)
    """
    # in place over the distances, then corrected block by block: the temporaries (tangent
    # coordinates, moment systems) of one block of rows at a time, not of the whole operator
    w = assemble(balls, params, mass, overwrite=True)
    row_order = np.empty(len(params.rows), dtype=np.int8)
    for a, b, lo, hi, local_row in row_blocks(balls.indptr, _CORRECTION_ENTRIES):
        x = params.rows[a:b][local_row]
        cols = balls.indices[lo:hi]
        off = cols != x
        off_rows = local_row[off]
        ptr = np.zeros(b - a + 1, dtype=np.int64)
        np.cumsum(np.bincount(off_rows, minlength=b - a), out=ptr[1:])
        rel = vertices[cols[off]] - vertices[x[off]]
        block = w[lo:hi]
        w_off, row_order[a:b] = correct_weights(rel, block[off], ptr, normals[params.rows[a:b]], kind)
        block[off] = w_off
        block[~off] = -np.bincount(off_rows, weights=w_off, minlength=b - a)[local_row[~off]]
    return w, row_order
