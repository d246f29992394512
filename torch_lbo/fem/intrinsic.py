"""The compact diffusion operator: linear FEM on the intrinsic Delaunay triangulation.

The cotangent Laplacian of the mesh itself has negative weights on obtuse and sliver triangles
and is undefined on non-manifold edges. Flipping edges intrinsically (keeping the surface's
metric, changing only which geodesic edges connect the vertices) until every edge is Delaunay
makes every cotangent weight non-negative, so W = -L is a weighted graph Laplacian: symmetric,
negative semi-definite, with the mesh's own vertices and about as many entries per row as the
mesh has edges. The tufted cover (Sharp & Crane, SGP 2020) extends this to non-manifold edges
and vertices; a tiny mollification of the edge lengths to degenerate faces. We depend on their
``robust_laplacian`` package for it: it is the reference implementation of that paper, kept by
its authors, compiled, and as fast as a cotan build (docs/spectral.md has the measurements).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from ..mesh.geometry import boundary_vertices
from ..methods import RowWeights

__all__ = ["MOLLIFY_FACTOR", "build_intrinsic", "intrinsic_laplacian"]

#: robust-laplacian's default: edge lengths are shifted by this fraction of the mean edge length
#: wherever a face violates the strict triangle inequality (degenerate faces).
MOLLIFY_FACTOR = 1e-5


def intrinsic_laplacian(
    vertices: np.ndarray, faces: np.ndarray, *, rescale: bool = True
) -> tuple[sp.csr_matrix, np.ndarray]:
    """W (V, V) CSR, symmetric negative semi-definite, and the mass M (V,) > 0.

    W_ij = (cot a_ij + cot b_ij) / 2 >= 0 for i != j on the intrinsic Delaunay triangulation of
    the tufted cover, W_ii = -sum_j W_ij. M is the circumcentric (Voronoi) dual area of that
    triangulation, M_i = (1/4) sum_j W_ij l_ij^2, which is positive on a Delaunay triangulation
    and gave spectra 1-4% closer to the sphere's than its barycentric mass (docs/spectral.md).
    l_ij is the chord; for an edge the flips created it is a little shorter than the intrinsic
    length, so M is rescaled to the triangulation's total area (a change of ~1e-3 on open meshes,
    none on closed Delaunay ones; ``rescale=False`` keeps the local dual areas, as the fit's referee
    does: a row's value then depends only on its neighbourhood), and floored at 5% of the
    barycentric mass for safety.
    Sign convention: W approximates the weak form of Delta, so (M^-1 W f)(x) ~ Delta f(x) and
    -W is the stiffness matrix.
    """
    w, mass, _ = _intrinsic(vertices, faces, rescale)
    return w, mass


def _intrinsic(vertices: np.ndarray, faces: np.ndarray, rescale: bool) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
    """:func:`intrinsic_laplacian`'s W and M, and the squared chord of every stored entry of W, in
    its CSR order (0 on the diagonal): the builder's row radii reuse them."""
    try:
        import robust_laplacian
    except ImportError as exc:  # pragma: no cover - a core dependency
        raise ImportError(
            "method='intrinsic-delaunay' needs the robust-laplacian package: pip install robust-laplacian"
        ) from exc
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    stiffness, barycentric = robust_laplacian.mesh_laplacian(v, f, mollify_factor=MOLLIFY_FACTOR)
    w = (-sp.csr_matrix(stiffness)).tocsr()
    w = ((w + w.T) * 0.5).tocsr()  # exactly symmetric (the library's is to rounding)
    w.sort_indices()
    barycentric = np.asarray(barycentric.diagonal(), dtype=np.float64)
    row_of = np.repeat(np.arange(v.shape[0]), np.diff(w.indptr))
    length2 = ((v[row_of] - v[w.indices]) ** 2).sum(axis=1)  # 0 on the diagonal: no term of the dual
    dual = np.bincount(row_of, weights=w.data * length2, minlength=v.shape[0]) / 4.0
    if rescale and dual.sum() > 0:
        dual *= barycentric.sum() / dual.sum()
    return w, np.maximum(dual, 0.05 * barycentric), length2


def build_intrinsic(
    vertices: np.ndarray, faces: np.ndarray, rows: np.ndarray, mass: np.ndarray, options: Any
) -> RowWeights:
    """The rows of L = M^-1 W of the intrinsic Delaunay Laplacian (builder of METHODS)."""
    if len(rows) != vertices.shape[0]:
        raise ValueError(
            "method='intrinsic-delaunay' needs every row (W is symmetric over all vertices): do not pass `rows`"
        )
    w, own_mass, length2 = _intrinsic(vertices, faces, rescale=True)
    if not np.all(own_mass > 0):
        bad = np.flatnonzero(~(own_mass > 0))
        raise ValueError(
            f"the intrinsic triangulation gives {bad.size} vertex(es) no area (first: {bad[:5].tolist()}): "
            "remove unreferenced vertices and zero-area faces"
        )
    sub = w  # every row (checked above), in order
    indptr = sub.indptr.astype(np.int64)
    indices = sub.indices.astype(np.int32)
    stiffness = sub.data.astype(np.float64)
    row_of = np.repeat(np.arange(rows.size), np.diff(indptr))
    values = stiffness / own_mass[row_of]
    # each row's reach: the longest chord to a neighbour (every row holds its diagonal: no empty row)
    radius = np.sqrt(np.maximum.reduceat(length2, indptr[:-1]))
    on_boundary = np.zeros(vertices.shape[0], dtype=bool)
    on_boundary[boundary_vertices(faces)] = True
    reaches = np.logical_or.reduceat(on_boundary[indices], indptr[:-1])
    return RowWeights(
        indptr,
        indices,
        values,
        radius,
        np.diff(indptr).astype(np.int64),
        reaches,
        t=None,
        stiffness=stiffness,
        row_order=None,
        mass=own_mass,
    )
