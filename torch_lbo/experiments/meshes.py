"""Meshes of the parameter plane: the paper's regular and unstructured grids, refinement, lifting."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, Delaunay, cKDTree

from ..mesh.geometry import mean_edge_lengths
from .surfaces import Surface

__all__ = [
    "graph_vertices",
    "grid_points",
    "jittered_icosphere",
    "lattice_torus",
    "midpoint_subdivision",
    "random_sphere",
    "regular_grid",
    "torus_normals_and_curvature",
    "unstructured_grid",
]


def regular_grid(n: int, lo: float = -3.0, hi: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Three-directional triangulation of [lo, hi]^2 (Fig. 2a): n intervals per side.

    Each square is split by its (1, 1) diagonal; triangles are counter-clockwise in (u, v), so a
    graph over them has upward normals.

    Returns
    -------
    uv : ((n+1)^2, 2) float64, vertex k = i * (n + 1) + j at (u_i, v_j)
    faces : (2 n^2, 3) int64
    """
    s = np.linspace(lo, hi, n + 1)
    uu, vv = np.meshgrid(s, s, indexing="ij")
    uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    b = a + (n + 1)  # (i+1, j)
    c = b + 1  # (i+1, j+1)
    d = a + 1  # (i, j+1)
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return uv, faces.astype(np.int64)


def unstructured_grid(
    lo: float = -3.0, hi: float = 3.0, spacing: float = 0.175, jitter: float = 0.3, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """An unstructured triangulation of [lo, hi]^2 in the spirit of Fig. 2b.

    Delaunay triangulation of a hexagonal point set of the given spacing whose interior points
    are jittered by up to ``jitter * spacing`` in each coordinate (valences 5, 6 and 7 mixed),
    with the square's boundary sampled at the same spacing. The paper's own mesh is not
    published; with the defaults [-1, 1]^2 holds 152 vertices like the paper's mesh 1.

    Returns
    -------
    uv : (N, 2) float64
    faces : (F, 3) int64, counter-clockwise in (u, v)
    """
    rng = np.random.default_rng(seed)
    side = np.linspace(lo, hi, round((hi - lo) / spacing) + 1)
    boundary = np.concatenate(
        [
            np.stack([side, np.full_like(side, lo)], 1),
            np.stack([side, np.full_like(side, hi)], 1),
            np.stack([np.full_like(side[1:-1], lo), side[1:-1]], 1),
            np.stack([np.full_like(side[1:-1], hi), side[1:-1]], 1),
        ]
    )
    dy = spacing * np.sqrt(3) / 2
    rows = []
    for k, y in enumerate(np.arange(lo + dy, hi - dy / 2, dy)):
        xs = np.arange(lo + spacing * (0.5 if k % 2 else 1.0), hi - spacing / 2, spacing)
        rows.append(np.stack([xs, np.full_like(xs, y)], 1))
    inner = np.concatenate(rows)
    inner = inner + rng.uniform(-jitter * spacing, jitter * spacing, inner.shape)
    uv = np.concatenate([boundary, inner])
    faces = Delaunay(uv).simplices.astype(np.int64)
    a, b, c = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
    clockwise = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0] < 0
    faces[clockwise] = faces[clockwise][:, [0, 2, 1]]
    return uv, faces


def midpoint_subdivision(uv: np.ndarray, faces: np.ndarray, times: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The paper's "bisection linear subdivision": split every triangle 1-to-4 at edge midpoints.

    Done in the parameter plane (the surface is lifted afterwards), by trimesh.
    """
    v = np.column_stack([uv, np.zeros(len(uv))])
    for _ in range(times):
        v, faces = trimesh.remesh.subdivide(v, faces)
    return np.ascontiguousarray(v[:, :2]), np.asarray(faces, dtype=np.int64)


def graph_vertices(surface: Surface, uv: np.ndarray) -> np.ndarray:
    """Lift planar points onto z = F(u, v), shape (N, 3)."""
    return np.column_stack([uv, surface.height(uv[:, 0], uv[:, 1])])


def grid_points(uv: np.ndarray, points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Indices of the vertices at the given (u, v) points (each must be a vertex), shape (P,)."""
    dist, idx = cKDTree(uv).query(points)
    if np.any(dist > tol):
        bad = points[np.argmax(dist)]
        raise ValueError(f"point {bad.tolist()} is not a vertex of the mesh (nearest at {dist.max():.3g})")
    return idx.astype(np.int64)


def jittered_icosphere(sub: int, amp: float = 0.35, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere with tangential jitter up to ``amp`` local mean edge lengths, reprojected.

    Returns (V, 3) float64 vertices on the unit sphere and (F, 3) int64 outward faces.
    """
    m = trimesh.creation.icosphere(subdivisions=sub)
    v = np.asarray(m.vertices).copy()
    f = np.asarray(m.faces)
    d = mean_edge_lengths(v, f)
    rng = np.random.default_rng(seed)
    t = rng.standard_normal(v.shape)
    t -= (t * v).sum(1, keepdims=True) * v
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    v = v + t * (amp * d * rng.uniform(0, 1, len(v)))[:, None]
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def random_sphere(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of n uniform random points on the unit sphere (slivers, no structure), faces outward."""
    rng = np.random.default_rng(seed)
    v = rng.standard_normal((n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = ConvexHull(v).simplices.astype(np.int64)
    nrm = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    flip = (nrm * v[f].mean(1)).sum(1) < 0
    f[flip] = f[flip][:, ::-1]
    return v, f


def lattice_torus(nu: int, nv: int, major: float = 1.0, minor: float = 0.4) -> tuple[np.ndarray, np.ndarray]:
    """The (nu x nv) parameter lattice of the torus of radii (``major``, ``minor``).

    Vertex i * nv + j sits at u = 2 pi i / nu around the axis and w = 2 pi j / nv around the tube;
    each quad is split along its (i, j)-(i+1, j+1) diagonal. Returns (V, 3) float64 vertices and
    (2 V, 3) int64 outward faces.
    """
    u, w = np.meshgrid(2 * np.pi * np.arange(nu) / nu, 2 * np.pi * np.arange(nv) / nv, indexing="ij")
    ring = major + minor * np.cos(w.ravel())
    u = u.ravel()
    v = np.stack([ring * np.cos(u), ring * np.sin(u), minor * np.sin(w.ravel())], 1)
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b = idx, np.roll(idx, -1, 0)
    c, d = np.roll(b, -1, 1), np.roll(a, -1, 1)
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return v, f.astype(np.int64)


def torus_normals_and_curvature(
    points: np.ndarray, major: float = 1.0, minor: float = 0.4
) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals (P, 3) and mean curvature H (P,) of the torus (``major``, ``minor``) at
    points on it: H = (R + 2 r cos w) / (2 r (R + r cos w)), positive outside (+1/R on a sphere:
    Delta x = -2 H n)."""
    rho = np.hypot(points[:, 0], points[:, 1])
    u, w = np.arctan2(points[:, 1], points[:, 0]), np.arctan2(points[:, 2], rho - major)
    n = np.stack([np.cos(w) * np.cos(u), np.cos(w) * np.sin(u), np.sin(w)], 1)
    return n, (major + 2 * minor * np.cos(w)) / (2 * minor * (major + minor * np.cos(w)))
