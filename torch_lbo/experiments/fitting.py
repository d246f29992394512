"""The parameter fitting of Section 5: the best t per mesh and the power law t = beta d^gamma."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..eq14.kernel import heat_kernel
from ..geodesics import truncated_distances
from ..mesh.geometry import lumped_mass, mean_edge_lengths, unique_edges
from ..progress import progress_bar
from .meshes import graph_vertices, midpoint_subdivision, regular_grid, unstructured_grid
from .surfaces import FITTING_SURFACES

__all__ = ["TimeLawFit", "fit_power_law", "fit_time_law", "paper_t_grid"]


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
    with progress_bar(levels * len(FITTING_SURFACES), f"fit ({mesh_type})", progress, unit="fit", auto_min=1) as bar:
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
                mass = lumped_mass(v, faces)
                exact = surface.abs_mean_curvature(uv[points, 0], uv[points, 1])
                err = np.zeros(len(grid))
                for j in range(len(points)):
                    sl = slice(balls.indptr[j], balls.indptr[j + 1])
                    cols, dist = balls.indices[sl], balls.distances[sl]
                    lx = heat_kernel(dist[None, :], grid[:, None], mass[cols]) @ (v[cols] - v[points[j]])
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
