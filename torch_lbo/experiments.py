"""The paper's experiments as a kit: test surfaces with exact curvature, meshes, error metric.

Surfaces F1-F6 (eq. (18)) and the fitting surfaces B0-B2 (eq. (19)) are height fields
z = F(u, v). Their exact mean curvature normal comes from the first and second derivatives of F,
which are taken by torch autograd in float64 from the formula itself (exact up to rounding, and
no hand-derived expression to get wrong).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

__all__ = [
    "FITTING_SURFACES",
    "PAPER_TABLE1",
    "SURFACES",
    "TABLE1_INTERVALS",
    "TABLE1_METHODS",
    "Surface",
    "graph_vertices",
    "grid_points",
    "max_curvature_error",
    "regular_grid",
    "table1_errors",
    "table1_points",
]


@dataclass(frozen=True)
class Surface:
    """A height field z = F(u, v) given as a torch expression."""

    name: str
    formula: str
    fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]

    def height(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """F(u, v), same shape as u and v, float64."""
        with torch.no_grad():
            return self.fn(torch.as_tensor(u, dtype=torch.float64), torch.as_tensor(v, dtype=torch.float64)).numpy()

    def derivatives(self, u: np.ndarray, v: np.ndarray) -> dict[str, np.ndarray]:
        """F_u, F_v, F_uu, F_uv, F_vv at the points, by autograd (each of shape (N,))."""
        uu = torch.as_tensor(np.ravel(u), dtype=torch.float64).clone().requires_grad_(True)
        vv = torch.as_tensor(np.ravel(v), dtype=torch.float64).clone().requires_grad_(True)
        z = self.fn(uu, vv)
        fu, fv = torch.autograd.grad(z.sum(), (uu, vv), create_graph=True)
        fuu, fuv = torch.autograd.grad(fu.sum(), (uu, vv), retain_graph=True, allow_unused=True)
        _, fvv = torch.autograd.grad(fv.sum(), (uu, vv), allow_unused=True)
        zero = torch.zeros_like(uu)
        out = {"fu": fu, "fv": fv, "fuu": fuu, "fuv": fuv, "fvv": fvv}
        return {k: (zero if x is None else x).detach().numpy() for k, x in out.items()}

    def mean_curvature_normal(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Exact **H** = (Delta x) / 2 at the points, shape (N, 3).

        For a graph, **H** = h n with n = (-F_u, -F_v, 1) / W the upward normal,
        W = sqrt(1 + F_u^2 + F_v^2) and
        h = ((1 + F_v^2) F_uu - 2 F_u F_v F_uv + (1 + F_u^2) F_vv) / (2 W^3).
        """
        d = self.derivatives(u, v)
        w = np.sqrt(1.0 + d["fu"] ** 2 + d["fv"] ** 2)
        h = ((1 + d["fv"] ** 2) * d["fuu"] - 2 * d["fu"] * d["fv"] * d["fuv"] + (1 + d["fu"] ** 2) * d["fvv"]) / (
            2 * w**3
        )
        n = np.stack([-d["fu"], -d["fv"], np.ones_like(w)], axis=1) / w[:, None]
        return h[:, None] * n

    def abs_mean_curvature(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """|H| at the points, shape (N,)."""
        return np.linalg.norm(self.mean_curvature_normal(u, v), axis=1)


SURFACES: dict[str, Surface] = {
    s.name: s
    for s in [
        Surface("F1", "sqrt(18 - u^2 - v^2)", lambda u, v: torch.sqrt(18 - u**2 - v**2)),
        Surface("F2", "u^2 + v^2", lambda u, v: u**2 + v**2),
        Surface("F3", "tanh(9v - 9u)", lambda u, v: torch.tanh(9 * v - 9 * u)),
        Surface(
            "F4",
            "(1.25 + cos(5.4v)) / (6 + 6(3u - 1)^2)",
            lambda u, v: (1.25 + torch.cos(5.4 * v)) / (6 + 6 * (3 * u - 1) ** 2),
        ),
        Surface("F5", "exp(-81/16 (u^2 + v^2))", lambda u, v: torch.exp(-81.0 / 16.0 * (u**2 + v**2))),
        Surface("F6", "sin(5u) sin(5v)", lambda u, v: torch.sin(5 * u) * torch.sin(5 * v)),
    ]
}
"""The six test surfaces of eq. (18), over [-3, 3]^2."""

FITTING_SURFACES: dict[str, Surface] = {
    s.name: s
    for s in [
        Surface("B0", "u^2", lambda u, v: u**2 + 0 * v),
        Surface("B1", "(u + 1)(v + 1)", lambda u, v: (u + 1) * (v + 1)),
        Surface("B2", "v^2", lambda u, v: v**2 + 0 * u),
    ]
}
"""The fitting surfaces of eq. (19), over [0, 1]^2."""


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


def graph_vertices(surface: Surface, uv: np.ndarray) -> np.ndarray:
    """Lift planar points onto z = F(u, v), shape (N, 3)."""
    return np.column_stack([uv, surface.height(uv[:, 0], uv[:, 1])])


def grid_points(uv: np.ndarray, points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Indices of the vertices at the given (u, v) points (each must be a vertex), shape (P,)."""
    from scipy.spatial import cKDTree

    dist, idx = cKDTree(uv).query(points)
    if np.any(dist > tol):
        bad = points[np.argmax(dist)]
        raise ValueError(f"point {bad.tolist()} is not a vertex of the mesh (nearest at {dist.max():.3g})")
    return idx.astype(np.int64)


def table1_points() -> np.ndarray:
    """The 121 evaluation points (i/5, j/5), i, j = -5..5, of Table 1, shape (121, 2)."""
    s = np.arange(-5, 6) / 5.0
    uu, vv = np.meshgrid(s, s, indexing="ij")
    return np.stack([uu.ravel(), vv.ravel()], axis=1)


def max_curvature_error(approx_normal: np.ndarray, surface: Surface, uv: np.ndarray) -> float:
    """The paper's metric max | |L x| / 2 - |H| | over the points.

    Parameters
    ----------
    approx_normal : (N, 3) the estimate of **H** = (L x) / 2 at the points
    surface : the exact surface
    uv : (N, 2) the points' parameters
    """
    exact = surface.abs_mean_curvature(uv[:, 0], uv[:, 1])
    return float(np.max(np.abs(np.linalg.norm(approx_normal, axis=1) - exact)))


# One grid spacing in the paper's Table 1 is 0.1 / 2^k on [-3, 3]^2: n = 60 * 2^k.
TABLE1_INTERVALS = tuple(60 * 2**k for k in range(5))


#: Table 1 of the paper (regular meshes), max | |Lx|/2 - |H| | at meshes 1-5, per method.
PAPER_TABLE1: dict[str, dict[str, tuple[float, ...]]] = {
    "F1": {
        "cotan": (0.235702,) * 5,
        "mesh": (0.000411, 0.000468, 0.000430, 0.000416, 0.000412),
        "pcd": (0.001552, 0.003481, 0.008454, 0.004977, 0.000901),
        "ours": (0.000060, 0.000020, 0.000006, 0.000002, 0.000001),
    },
    "F2": {
        "cotan": (1.508710, 1.524443, 1.528437, 1.529439, 1.529690),
        "mesh": (0.137564, 0.147730, 0.150068, 0.150726, 0.150856),
        "pcd": (0.128634, 0.043275, 0.010182, 0.010499, 0.004664),
        "ours": (0.106606, 0.034988, 0.010797, 0.003247, 0.000966),
    },
    "F3": {
        "cotan": (0.803238, 2.623072, 3.268838, 3.446476, 3.491986),
        "mesh": (1.129171, 1.075224, 1.155793, 1.166884, 1.169671),
        "pcd": (1.739820, 0.791107, 0.201265, 0.263039, 0.299344),
        "ours": (0.817050, 0.267496, 0.070618, 0.019475, 0.005532),
    },
    "F4": {
        "cotan": (2.396574, 2.519787, 2.554907, 2.564053, 2.566364),
        "mesh": (1.219628, 1.192671, 1.185124, 1.183230, 1.182732),
        "pcd": (0.848218, 0.241403, 0.058406, 0.024557, 0.015631),
        "ours": (0.945236, 0.290051, 0.071237, 0.018535, 0.005268),
    },
    "F5": {
        "cotan": (1.319973, 2.020372, 3.005013, 3.280313, 3.351187),
        "mesh": (5.854427, 5.848452, 5.847980, 5.848257, 5.848202),
        "pcd": (8.480840, 2.580990, 0.690788, 0.185750, 0.083480),
        "ours": (5.284975, 2.730238, 1.152661, 0.406840, 0.128737),
    },
    "F6": {
        "cotan": (4.168940, 4.634181, 6.063968, 6.596706, 6.744826),
        "mesh": (4.185271, 3.726886, 3.770037, 3.780960, 3.783662),
        "pcd": (5.389650, 5.944800, 6.644630, 1.852490, 0.580877),
        "ours": (4.084806, 3.381458, 2.162143, 1.054748, 0.365619),
    },
}

#: Methods of :func:`table1_errors`: name -> description of the parameters used.
TABLE1_METHODS: dict[str, str] = {
    "ours": "eq. (14), exact geodesics, preset 'regular', scale=1.0, eta=1e-4",
    "cotan": "cotangent scheme, mixed Voronoi mass (Meyer et al. 2003), no edge flips",
    "mesh": "mesh Laplacian (Belkin et al. 2008): eq. (14) with chord distances, same t and r as 'ours'",
}


def _table1_operator(method: str, vertices: np.ndarray, faces: np.ndarray, rows: np.ndarray, progress):
    from .baselines import CotanLaplacian, MeshLaplacian
    from .module import LocalizedLBO

    if method == "ours":
        return LocalizedLBO(vertices, faces, preset="regular", scale=1.0, rows=rows, progress=progress)
    if method == "cotan":
        return CotanLaplacian(vertices, faces, rows=rows)
    if method == "mesh":
        return MeshLaplacian(vertices, faces, preset="regular", scale=1.0, rows=rows, progress=progress)
    raise ValueError(f"unknown method {method!r}: choose from {sorted(TABLE1_METHODS)}")


def table1_errors(
    levels: list[int] | tuple[int, ...] = (1, 2, 3, 4, 5),
    methods: list[str] | tuple[str, ...] = ("ours", "cotan"),
    surfaces: list[str] | tuple[str, ...] = tuple(SURFACES),
    progress: bool | None = None,
) -> dict[tuple[str, str], dict[int, float]]:
    """Table 1's metric for each (surface, method) at each mesh level (1-based).

    Regular meshes of [-3, 3]^2 with 60 * 2^(k-1) intervals per side (spacing 0.1 / 2^(k-1)),
    evaluated at the 121 points (i/5, j/5); only those rows are built.
    """
    from tqdm.auto import tqdm

    for m in methods:
        if m not in TABLE1_METHODS:
            raise ValueError(f"unknown method {m!r}: choose from {sorted(TABLE1_METHODS)}")
    out: dict[tuple[str, str], dict[int, float]] = {}
    jobs = [(k, s, m) for k in levels for s in surfaces for m in methods]
    grids: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    with tqdm(total=len(jobs), desc="Table 1", disable=progress is False) as bar:
        for k, s, m in jobs:
            if k not in grids:
                grids.clear()
                uv, faces = regular_grid(TABLE1_INTERVALS[k - 1])
                grids[k] = (uv, faces, grid_points(uv, table1_points()))
            uv, faces, rows = grids[k]
            surface = SURFACES[s]
            vertices = graph_vertices(surface, uv)
            op = _table1_operator(m, vertices, faces, rows, False)
            hn = op(torch.from_numpy(vertices)).numpy() / 2.0
            out.setdefault((s, m), {})[k] = max_curvature_error(hn, surface, uv[rows])
            bar.set_postfix_str(f"mesh {k} {s} {m}")
            bar.update(1)
    return out
