"""The paper's data: Tables 1 and 2 as printed, their meshes, evaluation points and error metric."""

from __future__ import annotations

import functools

import numpy as np

from .meshes import grid_points, midpoint_subdivision, regular_grid, unstructured_grid
from .surfaces import Surface

__all__ = [
    "PAPER_TABLE1",
    "PAPER_TABLE2",
    "PAPER_TABLES",
    "TABLE1_INTERVALS",
    "TABLE_PRESETS",
    "evaluation_rows",
    "max_curvature_error",
    "paper_mesh",
    "table1_points",
]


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
        inside[_mesh1_vertex_count() :] = False
    return np.flatnonzero(inside)
