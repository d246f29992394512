"""Accuracy against analytic mean curvature and against the paper's Table 1."""

import numpy as np
import pytest
import trimesh

from torch_lbo import mean_curvature, mean_curvature_normal
from torch_lbo.experiments import (
    SURFACES,
    TABLE1_INTERVALS,
    graph_vertices,
    grid_points,
    max_curvature_error,
    regular_grid,
    table1_points,
)

# Table 1 of Li, Xu & Zhang (2015), "Our discretization", meshes 1 and 2.
PAPER_TABLE1 = {
    "F1": (0.000060, 0.000020),
    "F2": (0.106606, 0.034988),
    "F3": (0.817050, 0.267496),
    "F4": (0.945236, 0.290051),
    "F5": (5.284975, 2.730238),
    "F6": (4.084806, 3.381458),
}


@pytest.mark.parametrize("radius", [2.0, 2000.0])
def test_sphere_defaults_within_one_percent(radius):
    m = trimesh.creation.icosphere(subdivisions=5, radius=radius)  # 10,242 vertices
    valence = np.bincount(m.edges_unique.ravel())
    # the 12 valence-5 vertices and a random sample
    rows = np.union1d(
        np.flatnonzero(valence != 6), np.random.default_rng(0).choice(len(m.vertices), 300, replace=False)
    )
    h = mean_curvature(m.vertices, m.faces, rows=rows).numpy()
    rel = np.abs(h * radius - 1.0)
    assert rel.max() < 0.01, rel.max()
    assert np.all(h > 0)  # outward faces: H = +1/R


def test_sphere_error_decreases_under_refinement():
    # the fit's own convergence (on a sphere the referee makes every level exact: test_referee.py)
    errs = []
    for sub in (3, 4, 5):
        m = trimesh.creation.icosphere(subdivisions=sub, radius=2.0)
        rows = np.arange(0, len(m.vertices), max(1, len(m.vertices) // 150))
        h = mean_curvature(m.vertices, m.faces, rows=rows, referee=False).numpy()
        errs.append(np.abs(h * 2.0 - 1.0).max())
    assert errs[0] > errs[1] > errs[2], errs


@pytest.mark.parametrize("level", [0, 1])
@pytest.mark.parametrize("name", list(PAPER_TABLE1))
def test_paper_table1(name, level):
    uv, faces = regular_grid(TABLE1_INTERVALS[level])
    rows = grid_points(uv, table1_points())
    surface = SURFACES[name]
    hn = mean_curvature_normal(
        graph_vertices(surface, uv), faces, method="eq14", preset="regular", scale=1.0, rows=rows
    )
    err = max_curvature_error(hn.numpy(), surface, uv[rows])
    paper = PAPER_TABLE1[name][level]
    # The paper prints 6 decimals: F1's 0.000060 is itself only known to +-0.5e-6.
    tol = max(0.01 * paper, 0.5e-6)
    assert abs(err - paper) <= tol, (name, level, err, paper)


@pytest.mark.parametrize("level", [pytest.param(0, marks=pytest.mark.slow), 1])  # level 0: 5-20 s a cell
@pytest.mark.parametrize("name", ["F2", "F3", "F4", "F5", "F6"])
def test_paper_table1_with_dgpc_geodesics(name, level):
    # eq. (14) on the compiled DGPC balls: the cells it claims within 1% of the paper (measured
    # 0.9998-1.0026; F1, printed with one significant digit, is 1.012 / 1.013)
    uv, faces = regular_grid(TABLE1_INTERVALS[level])
    rows = grid_points(uv, table1_points())
    surface = SURFACES[name]
    hn = mean_curvature_normal(
        graph_vertices(surface, uv), faces, method="eq14", preset="regular", scale=1.0, rows=rows, geodesic="dgpc"
    )
    err = max_curvature_error(hn.numpy(), surface, uv[rows])
    paper = PAPER_TABLE1[name][level]
    assert abs(err - paper) <= 0.01 * paper, (name, level, err, paper)


def test_exact_surface_curvatures():
    # F1 is a sphere of radius sqrt(18); F2 at the origin has H = 2 along +z.
    uv = np.array([[0.0, 0.0], [0.3, -0.7], [1.0, 1.0]])
    np.testing.assert_allclose(SURFACES["F1"].abs_mean_curvature(uv[:, 0], uv[:, 1]), 1 / np.sqrt(18), rtol=1e-12)
    hn = SURFACES["F2"].mean_curvature_normal(np.array([0.0]), np.array([0.0]))
    np.testing.assert_allclose(hn, [[0.0, 0.0, 2.0]], atol=1e-14)
    # F6 at a saddle point (0, 0): H = 0; at (pi/10, pi/10) a peak with f_uu = f_vv = -25
    assert abs(SURFACES["F6"].abs_mean_curvature(np.array([0.0]), np.array([0.0]))[0]) < 1e-12
    np.testing.assert_allclose(
        SURFACES["F6"].mean_curvature_normal(np.array([np.pi / 10]), np.array([np.pi / 10])), [[0, 0, -25.0]], atol=1e-9
    )
