"""Baseline operators with the call interface of :class:`torch_lbo.LocalizedLBO`.

``CotanLaplacian``
    The cotangent scheme (Pinkall & Polthier 1993) with the mixed Voronoi mass of Meyer et al.
    (2003): L = M^-1 C, C_ij = (cot a_ij + cot b_ij) / 2, C_ii = -sum_j C_ij. No intrinsic
    Delaunay flips: they break linear precision, and Lx is what curvature estimates need.
``MeshLaplacian``
    Belkin, Sun & Wang (2008): the Euclidean heat kernel integrated over the faces with the
    vertex quadrature A(p)/3, i.e. eq. (14) with chord distances; t fixed or adaptive.

Same sign convention as the localized operator: L approximates Delta = div grad (negative
semi-definite), so Lx = 2 **H**.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from scipy.spatial import Delaunay, QhullError, cKDTree

from .eq14.kernel import close_rows, heat_kernel
from .eq14.parameters import resolve_parameters
from .mesh.checks import check_mesh, check_rows, mesh_arrays
from .module import LocalizedLBO
from .progress import progress_bar
from .storage.operator import SparseOperator

__all__ = ["CotanLaplacian", "MeshLaplacian", "PCDLaplacian", "cotan_weights", "mixed_voronoi_areas"]


def _corner_cotangents(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """cot of the angle at each corner of each face, shape (F, 3)."""
    cots = np.empty(faces.shape, dtype=np.float64)
    for k in range(3):
        a = vertices[faces[:, k]]
        b = vertices[faces[:, (k + 1) % 3]] - a
        c = vertices[faces[:, (k + 2) % 3]] - a
        cots[:, k] = (b * c).sum(1) / np.linalg.norm(np.cross(b, c), axis=1)
    return cots


def cotan_weights(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cotangent matrix C as COO triplets (rows, cols, values), duplicates not summed.

    The edge opposite corner k of a face gets cot(angle at k) / 2 on both sides.
    """
    cots = _corner_cotangents(vertices, faces)
    i = np.concatenate([faces[:, (k + 1) % 3] for k in range(3)])
    j = np.concatenate([faces[:, (k + 2) % 3] for k in range(3)])
    w = 0.5 * np.concatenate([cots[:, k] for k in range(3)])
    rows = np.concatenate([i, j, i, j])
    cols = np.concatenate([j, i, i, j])
    vals = np.concatenate([w, w, -w, -w])
    return rows, cols, vals


def mixed_voronoi_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Mixed Voronoi area of each vertex (Meyer, Desbrun, Schroeder & Barr 2003), shape (V,).

    Non-obtuse triangles give each corner its Voronoi region; an obtuse triangle gives half its
    area to the obtuse corner and a quarter to the others.
    """
    cots = _corner_cotangents(vertices, faces)
    sq = np.empty(faces.shape)  # squared length of the edge opposite each corner
    for k in range(3):
        sq[:, k] = ((vertices[faces[:, (k + 1) % 3]] - vertices[faces[:, (k + 2) % 3]]) ** 2).sum(1)
    e1 = vertices[faces[:, 1]] - vertices[faces[:, 0]]
    e2 = vertices[faces[:, 2]] - vertices[faces[:, 0]]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    # Voronoi part of corner k: (|e_{k,k+1}|^2 cot(angle k+2) + |e_{k,k+2}|^2 cot(angle k+1)) / 8
    vor = np.empty(faces.shape)
    for k in range(3):
        k1, k2 = (k + 1) % 3, (k + 2) % 3
        vor[:, k] = (sq[:, k2] * cots[:, k2] + sq[:, k1] * cots[:, k1]) / 8.0
    obtuse = cots < 0  # angle > 90 degrees
    any_obtuse = obtuse.any(1)
    part = np.where(any_obtuse[:, None], np.where(obtuse, area[:, None] / 2, area[:, None] / 4), vor)
    return np.bincount(faces.ravel(), weights=part.ravel(), minlength=vertices.shape[0])


class CotanLaplacian(SparseOperator):
    """Cotangent Laplacian with mixed Voronoi mass, L = M^-1 C.

    Parameters
    ----------
    vertices : (V, 3) float tensor or array
    faces : (F, 3) integer tensor or array
    rows : (R,) integer array, optional
        Keep only these rows (the operator is (R, V)).
    """

    def __init__(self, vertices: Any, faces: Any = None, *, rows: Any = None) -> None:
        super().__init__()
        v, f = check_mesh(*mesh_arrays(vertices, faces))
        n = v.shape[0]
        row_idx = check_rows(rows, n)
        row_idx = np.arange(n, dtype=np.int64) if row_idx is None else row_idx
        if len(np.unique(row_idx)) != len(row_idx):
            raise ValueError("`rows` must not repeat a vertex for CotanLaplacian")
        i, j, w = cotan_weights(v, f)
        mass = mixed_voronoi_areas(v, f)
        w = w / mass[i]
        position = np.full(n, -1, dtype=np.int64)
        position[row_idx] = np.arange(len(row_idx))
        keep = position[i] >= 0
        index = torch.from_numpy(np.stack([position[i[keep]], j[keep]]))
        matrix = torch.sparse_coo_tensor(
            index, torch.from_numpy(w[keep]), (len(row_idx), n), check_invariants=False
        ).coalesce()
        self._register_coo(matrix, row_idx, n)
        self.register_buffer("mass", torch.from_numpy(mass))

    @property
    def spectrum_bounded(self) -> bool:
        """L = M^-1 C with C the (symmetric negative semi-definite) P1 stiffness: always bounded."""
        return True


class MeshLaplacian(LocalizedLBO):
    """Belkin, Sun & Wang (2008) mesh Laplacian: eq. (14) with Euclidean distances.

    The heat kernel exp(-|p - x|^2 / 4t) / (4 pi t^2) integrated over the faces with the vertex
    quadrature A(p)/3. ``t`` fixed (a number) or adaptive (a preset law, as in
    :class:`LocalizedLBO`); truncated at eq. (22)'s r unless ``r`` is given. All other options are
    those of :class:`LocalizedLBO`.
    """

    def __init__(self, vertices: Any, faces: Any, **options: Any) -> None:
        if options.get("geodesic", "euclidean") != "euclidean":
            raise ValueError("MeshLaplacian uses Euclidean distances by definition: do not pass `geodesic`")
        options["geodesic"] = "euclidean"
        super().__init__(vertices, faces, method="eq14", **options)


class PCDLaplacian(SparseOperator):
    """PCD Laplacian of Belkin, Sun & Wang (2009), as Li, Xu & Zhang (2015) describe it.

    The vertices are treated as a point cloud. For each row x, the points within Euclidean
    distance r_x are projected onto the tangent plane at x, estimated by PCA of the ball with
    the kernel's weights exp(-|p - x|^2 / 4t); a Delaunay triangulation of the projected points
    gives each point the area weight mu_p (a third of its incident triangles' area), and

        (L f)(x) = 1 / (4 pi t^2) sum_p mu_p exp(-|p - x|^2 / 4t) (f(p) - f(x)).

    ``faces`` are used only to derive t and r exactly as :class:`LocalizedLBO` does (same options),
    so that the comparison isolates the discretization.
    """

    def __init__(self, vertices: Any, faces: Any, *, rows: Any = None, progress: bool | None = None, **options: Any):
        super().__init__()
        v, f = check_mesh(vertices, faces)
        n = v.shape[0]
        row_idx = check_rows(rows, n)
        row_idx = np.arange(n, dtype=np.int64) if row_idx is None else row_idx
        params = resolve_parameters(v, f, row_idx, **options)
        tree = cKDTree(v)
        out_rows, out_cols, out_vals = [], [], []
        with progress_bar(len(row_idx), "PCD Laplacian", progress) as bar:
            for i, (x, r) in enumerate(zip(row_idx.tolist(), params.r.tolist(), strict=True)):
                t = params.t[x]
                nb = np.asarray(tree.query_ball_point(v[x], r), dtype=np.int64)
                rel = v[nb] - v[x]
                k = np.exp(-(rel**2).sum(1) / (4 * t))
                centred = rel - (k[:, None] * rel).sum(0) / k.sum()
                _, vecs = np.linalg.eigh((k[:, None] * centred).T @ centred)
                plane = rel @ vecs[:, 1:]  # the two largest principal directions span the plane
                mu = np.zeros(len(nb))
                try:
                    tri = Delaunay(plane).simplices
                    a, b, c = plane[tri[:, 0]], plane[tri[:, 1]], plane[tri[:, 2]]
                    area = 0.5 * np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
                    mu = np.bincount(tri.ravel(), weights=np.repeat(area / 3, 3), minlength=len(nb))
                except QhullError:  # fewer than 3 points, or all collinear: an empty row
                    pass
                w = close_rows(heat_kernel(np.sqrt((rel**2).sum(1)), t, mu), np.zeros(len(nb), np.int64), nb == x, 1)
                out_rows.append(np.full(len(nb), i, dtype=np.int64))
                out_cols.append(nb)
                out_vals.append(w)
                bar.update(1)
        index = torch.from_numpy(np.stack([np.concatenate(out_rows), np.concatenate(out_cols)]))
        matrix = torch.sparse_coo_tensor(
            index, torch.from_numpy(np.concatenate(out_vals)), (len(row_idx), n), check_invariants=False
        ).coalesce()
        self._register_coo(matrix, row_idx, n)
        self.register_buffer("t", torch.from_numpy(params.t))
        self.register_buffer("r", torch.from_numpy(params.r))
