"""The paper's experiments as a kit: test surfaces with exact curvature, meshes, error metric.

Surfaces F1-F6 (eq. (18)) and the fitting surfaces B0-B2 (eq. (19)) are height fields
z = F(u, v). Their exact mean curvature normal comes from the first and second derivatives of F,
which are taken by torch autograd in float64 from the formula itself (exact up to rounding, and
no hand-derived expression to get wrong).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

__all__ = [
    "FITTING_SURFACES",
    "PAPER_TABLE1",
    "SURFACES",
    "TABLE1_INTERVALS",
    "Surface",
    "evaluation_rows",
    "graph_vertices",
    "grid_points",
    "max_curvature_error",
    "midpoint_subdivision",
    "paper_mesh",
    "regular_grid",
    "table1_points",
    "unstructured_grid",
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
        fu, fv = torch.autograd.grad(z.sum(), (uu, vv), create_graph=True, allow_unused=True)
        zero = torch.zeros_like(uu)

        def grad(y):  # a first derivative that is constant in (u, v) has no graph: zero
            if y is None or not y.requires_grad:
                return None, None
            return torch.autograd.grad(y.sum(), (uu, vv), retain_graph=True, allow_unused=True)

        fuu, fuv = grad(fu)
        _, fvv = grad(fv)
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
    from scipy.spatial import Delaunay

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
    import trimesh

    v = np.column_stack([uv, np.zeros(len(uv))])
    for _ in range(times):
        v, faces = trimesh.remesh.subdivide(v, faces)
    return np.ascontiguousarray(v[:, :2]), np.asarray(faces, dtype=np.int64)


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

#: Table 2 of the paper (unstructured meshes, Fig. 2b), meshes 1-5, per method.
PAPER_TABLE2: dict[str, dict[str, tuple[float, ...]]] = {
    "F1": {
        "cotan": (0.235712, 0.235705, 0.235703, 0.235702, 0.235702),
        "mesh": (0.216080, 0.014542, 0.000771, 0.000421, 0.000322),
        "pcd": (0.001683, 0.005028, 0.013758, 0.095672, 0.287526),
        "ours": (0.101205, 0.032905, 0.013538, 0.011564, 0.006840),
    },
    "F2": {
        "cotan": (1.814936, 1.944597, 1.977632, 1.985597, 1.987404),
        "mesh": (1.541950, 0.142515, 0.145452, 0.146267, 0.146461),
        "pcd": (1.498230, 0.138436, 0.052086, 0.013285, 0.029403),
        "ours": (0.240210, 0.162081, 0.104578, 0.058352, 0.031748),
    },
    "F3": {
        "cotan": (3.852991, 2.893134, 3.830829, 4.602100, 4.840330),
        "mesh": (6.835887, 3.377893, 2.206625, 2.286917, 2.311476),
        "pcd": (3.324200, 2.358150, 4.457640, 6.918110, 14.614000),
        "ours": (4.535904, 1.942065, 1.530049, 1.244348, 0.898454),
    },
    "F4": {
        "cotan": (2.796931, 3.598438, 3.691693, 3.685935, 3.674926),
        "mesh": (0.830878, 0.768244, 0.750365, 0.745610, 0.744430),
        "pcd": (1.605960, 0.496808, 0.179935, 0.323418, 0.634843),
        "ours": (1.158992, 0.745525, 0.443030, 0.232326, 0.119999),
    },
    "F5": {
        "cotan": (1.691123, 5.564102, 7.846315, 8.482160, 8.628272),
        "mesh": (5.126129, 4.517994, 4.440401, 4.422669, 4.418278),
        "pcd": (7.769850, 6.531170, 0.813982, 0.396653, 0.869729),
        "ours": (5.562846, 4.468237, 3.372483, 2.446122, 1.648161),
    },
    "F6": {
        "cotan": (17.358684, 5.647897, 12.910192, 19.308704, 21.243011),
        "mesh": (20.929625, 17.808631, 17.768711, 17.774103, 17.775265),
        "pcd": (20.697100, 20.475700, 20.239800, 17.591600, 2.056850),
        "ours": (19.707274, 17.760350, 15.371045, 13.074602, 10.619516),
    },
}

PAPER_TABLES = {1: PAPER_TABLE1, 2: PAPER_TABLE2}

#: Preset of each table: the law the paper fitted on that mesh type.
TABLE_PRESETS = {1: "regular", 2: "unstructured"}

#: Methods of :func:`paper_table_errors`: name -> the parameters used.
METHODS: dict[str, str] = {
    "ours": "eq. (14), exact geodesics, the table's preset, scale=1.0, eta=1e-4",
    "cotan": "cotangent scheme, mixed Voronoi mass (Meyer et al. 2003), no edge flips",
    "mesh": "mesh Laplacian (Belkin et al. 2008): eq. (14) with chord distances, same t and r as 'ours'",
    "pcd": "PCD Laplacian (Belkin et al. 2009): weighted-PCA tangent plane, ball projected and "
    "Delaunay-triangulated in it for the weights, chord distances, same t and r as 'ours'",
    "corrected": "eq. (14) with quartic moment correction (quadratic fallback), half the table preset's t, "
    "r = 6 sqrt(t), exact geodesics, scale=1.0 (docs/beyond.md)",
}


def paper_mesh(table: int, level: int) -> tuple[np.ndarray, np.ndarray]:
    """The parameter-plane mesh of Table ``table`` (1 or 2) at mesh ``level`` (1-5)."""
    if table == 1:
        return regular_grid(TABLE1_INTERVALS[level - 1])
    if table == 2:
        return midpoint_subdivision(*unstructured_grid(), times=level - 1)
    raise ValueError(f"`table` must be 1 or 2, got {table!r}")


@functools.lru_cache(maxsize=1)
def _mesh1_vertex_count() -> int:
    """Vertices of Table 2's mesh 1; refinement appends new vertices after them."""
    return len(unstructured_grid()[0])


def evaluation_rows(table: int, uv: np.ndarray, points: str = "all") -> np.ndarray:
    """Rows where a table is evaluated.

    Table 1: the 121 points (i/5, j/5). Table 2: with ``points="all"`` every vertex in
    [-1, 1]^2 (the paper's choice), with ``points="mesh1"`` only the vertices of mesh 1 in
    [-1, 1]^2 (refinement keeps them, with their indices), so that every level is measured at
    the same points.
    """
    if table == 1:
        return grid_points(uv, table1_points())
    if points not in ("all", "mesh1"):
        raise ValueError(f"`points` must be 'all' or 'mesh1', got {points!r}")
    inside = (np.abs(uv) <= 1.0 + 1e-12).all(axis=1)
    if points == "mesh1":
        inside[_mesh1_vertex_count():] = False
    return np.flatnonzero(inside)


def method_operator(method: str, table: int, vertices: np.ndarray, faces: np.ndarray, rows: np.ndarray):
    """The operator of one method with the parameters stated in :data:`METHODS`."""
    from .baselines import CotanLaplacian, MeshLaplacian, PCDLaplacian
    from .module import LocalizedLBO

    preset = TABLE_PRESETS[table]
    if method == "ours":
        return LocalizedLBO(vertices, faces, preset=preset, scale=1.0, rows=rows, progress=False)
    if method == "cotan":
        return CotanLaplacian(vertices, faces, rows=rows)
    if method == "mesh":
        return MeshLaplacian(vertices, faces, preset=preset, scale=1.0, rows=rows, progress=False)
    if method == "pcd":
        return PCDLaplacian(vertices, faces, preset=preset, scale=1.0, rows=rows, progress=False)
    if method == "corrected":
        return LocalizedLBO(vertices, faces, preset=preset, scale=1.0, rows=rows, correction="quartic", progress=False)
    raise ValueError(f"unknown method {method!r}: choose from {sorted(METHODS)}")


def paper_table_errors(
    table: int = 1,
    levels: list[int] | tuple[int, ...] = (1, 2, 3, 4, 5),
    methods: list[str] | tuple[str, ...] = ("ours", "cotan"),
    surfaces: list[str] | tuple[str, ...] = tuple(SURFACES),
    progress: bool | None = None,
    points: str = "all",
) -> dict[tuple[str, str], dict[int, float]]:
    """The paper's metric for each (surface, method) at each mesh level (1-based).

    Table 1: regular meshes of [-3, 3]^2 with 60 * 2^(k-1) intervals per side, evaluated at the
    121 points (i/5, j/5). Table 2: :func:`unstructured_grid` refined k-1 times by
    :func:`midpoint_subdivision`, evaluated at every vertex in [-1, 1]^2. Only those rows are
    built; ``points`` picks Table 2's points (:func:`evaluation_rows`).
    Returns ``{(surface, method): {level: error}}``.
    """
    from tqdm.auto import tqdm

    for m in methods:
        if m not in METHODS:
            raise ValueError(f"unknown method {m!r}: choose from {sorted(METHODS)}")
    out: dict[tuple[str, str], dict[int, float]] = {}
    jobs = [(k, s, m) for k in levels for s in surfaces for m in methods]
    mesh: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    with tqdm(total=len(jobs), desc=f"Table {table}", disable=progress is False) as bar:
        for k, s, m in jobs:
            if k not in mesh:
                mesh.clear()
                uv, faces = paper_mesh(table, k)
                mesh[k] = (uv, faces, evaluation_rows(table, uv, points))
            uv, faces, rows = mesh[k]
            surface = SURFACES[s]
            vertices = graph_vertices(surface, uv)
            op = method_operator(m, table, vertices, faces, rows)
            hn = op(torch.from_numpy(vertices)).numpy() / 2.0
            out.setdefault((s, m), {})[k] = max_curvature_error(hn, surface, uv[rows])
            bar.set_postfix_str(f"mesh {k} {s} {m}")
            bar.update(1)
    return out


@dataclass
class TimeLawFit:
    """Result of :func:`fit_time_law`: t = beta * d^gamma fitted to the best t of each mesh.

    Attributes
    ----------
    beta, gamma : the least-squares fit of ln t = ln beta + gamma ln d (normal equations)
    d : (L,) mesh size of each level
    best_t : {surface: (L,) best t at each level}
    best_error : {surface: (L,) the error at that t}
    """

    beta: float
    gamma: float
    d: np.ndarray
    best_t: dict[str, np.ndarray]
    best_error: dict[str, np.ndarray]


def paper_t_grid() -> np.ndarray:
    """The paper's example grid t_j = j * 1e-4, j = 1..1000."""
    return np.arange(1, 1001) * 1e-4


def fit_time_law(
    mesh_type: str = "regular",
    levels: int = 4,
    t_grid: np.ndarray | None = None,
    radius: float = math.sqrt(2) / 2,
    unstructured_spacing: float = 1 / 15,
    seed: int = 0,
    tie_factor: float = 1.0,
    progress: bool | None = None,
) -> TimeLawFit:
    """The parameter fitting of Section 5 on the unit square with the surfaces B0-B2.

    ``"regular"``: three-directional meshes of [0, 1]^2 with spacing d_i = 1 / (20 * 2^i), the
    error of | |Lx|/2 - |H| | at (0.5, 0.5). ``"unstructured"``: :func:`unstructured_grid` of
    [0, 1]^2 refined i times by :func:`midpoint_subdivision`, the vertex nearest the centre and
    its one-ring, d_i the mean of their mean edge lengths, the error averaged over them. For each
    level and surface the t of the grid with the smallest error is kept, then
    ln t = ln beta + gamma ln d is solved in the least-squares sense. Geodesics are exact and
    the ball is the fixed r = sqrt(2)/2 of the paper.

    The error as a function of t crosses zero more than once (|Lx|/2 - |H| changes sign), so
    its global minimum can sit at a t far from the trend (on the regular B0 at d = 1/20 it is
    t = 0.021 against ~1e-3 for the other surfaces). Section 5 takes the minimum; with
    ``tie_factor`` > 1 the smallest t whose error is within that factor of the minimum is kept
    instead (the theory wants t -> 0).
    """
    from tqdm.auto import tqdm

    from .geodesics import truncated_distances
    from .geometry import mean_edge_lengths, one_ring_areas, unique_edges

    if mesh_type not in ("regular", "unstructured"):
        raise ValueError(f"`mesh_type` must be 'regular' or 'unstructured', got {mesh_type!r}")
    grid = np.geomspace(1e-6, 0.1, 1500) if t_grid is None else np.asarray(t_grid, dtype=np.float64)
    if grid.ndim != 1 or grid.size < 2 or np.any(grid <= 0):
        raise ValueError(f"`t_grid` must be a 1-D array of positive times, got shape {grid.shape}")
    d_levels = np.zeros(levels)
    best_t = {s: np.zeros(levels) for s in FITTING_SURFACES}
    best_err = {s: np.zeros(levels) for s in FITTING_SURFACES}
    if mesh_type == "unstructured":
        base_uv, base_faces = unstructured_grid(0.0, 1.0, spacing=unstructured_spacing, seed=seed)
        centre = int(np.argmin(((base_uv - 0.5) ** 2).sum(1)))
    with tqdm(total=levels * len(FITTING_SURFACES), desc=f"fit ({mesh_type})", disable=progress is False) as bar:
        for i in range(levels):
            if mesh_type == "regular":
                n = 20 * 2**i
                uv, faces = regular_grid(n, 0.0, 1.0)
                points = np.array([(n // 2) * (n + 1) + n // 2])
                d_levels[i] = 1.0 / n
            else:
                uv, faces = midpoint_subdivision(base_uv, base_faces, times=i)
                e = unique_edges(faces)
                ring = np.concatenate([e[e[:, 0] == centre, 1], e[e[:, 1] == centre, 0]])
                points = np.concatenate([[centre], ring])
            for name, surface in FITTING_SURFACES.items():
                v = graph_vertices(surface, uv)
                if mesh_type == "unstructured":
                    d_levels[i] = mean_edge_lengths(v, faces)[points].mean()
                balls = truncated_distances(v, faces, points, np.full(len(points), radius), "exact", progress=False)
                mass = one_ring_areas(v, faces) / 3.0
                exact = surface.abs_mean_curvature(uv[points, 0], uv[points, 1])
                err = np.zeros(len(grid))
                for j in range(len(points)):
                    sl = slice(balls.indptr[j], balls.indptr[j + 1])
                    cols, dist = balls.indices[sl], balls.distances[sl]
                    kernel = np.exp(-(dist[None, :] ** 2) / (4 * grid[:, None])) / (4 * np.pi * grid[:, None] ** 2)
                    lx = (kernel * mass[cols]) @ (v[cols] - v[points[j]])
                    err += np.abs(np.linalg.norm(lx, axis=1) / 2 - exact[j])
                err /= len(points)
                k = int(np.flatnonzero(err <= tie_factor * err.min())[0]) if err.min() > 0 else int(np.argmin(err))
                best_t[name][i], best_err[name][i] = grid[k], err[k]
                bar.update(1)
    beta, gamma = fit_power_law(
        np.concatenate([d_levels] * len(FITTING_SURFACES)), np.concatenate([best_t[s] for s in FITTING_SURFACES])
    )
    return TimeLawFit(beta, gamma, d_levels, best_t, best_err)


def fit_power_law(d: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """(beta, gamma) of t = beta d^gamma: least squares on ln t = ln beta + gamma ln d.

    Solved by its normal equations, as in Section 5.
    """
    d, t = np.asarray(d, dtype=np.float64), np.asarray(t, dtype=np.float64)
    if d.shape != t.shape or d.ndim != 1 or d.size < 2:
        raise ValueError(f"`d` and `t` must be 1-D of the same length >= 2, got {d.shape} and {t.shape}")
    if np.any(d <= 0) or np.any(t <= 0):
        raise ValueError("`d` and `t` must be positive")
    a = np.column_stack([np.ones_like(d), np.log(d)])
    ln_beta, gamma = np.linalg.solve(a.T @ a, a.T @ np.log(t))
    return float(np.exp(ln_beta)), float(gamma)
