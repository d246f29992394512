"""The truncated-distance backends' building blocks: colouring and multi-source heat balls."""

import numpy as np
import potpourri3d as pp3d
import pytest
import trimesh
from scipy.spatial.distance import pdist, squareform

from torch_lbo.geodesics import colour_sources, truncated_distances


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_colouring_separates_every_pair_of_one_colour(seed):
    rng = np.random.default_rng(seed)
    # clustered and uniform points, separations around the clusters' size
    pts = np.concatenate([rng.normal(size=(300, 3)) * 0.2, rng.uniform(-1, 1, size=(300, 3))])
    sep = [0.05, 0.3, 1.0][seed]
    colours = colour_sources(pts, sep)
    assert colours.min() == 0 and set(np.unique(colours)) == set(range(colours.max() + 1))
    d = squareform(pdist(pts))
    same = colours[:, None] == colours[None, :]
    np.fill_diagonal(same, False)
    assert (d[same] > sep).all()
    # greedy, not wasteful: no more colours than the largest neighbourhood + 1
    assert colours.max() + 1 <= (d <= sep).sum(1).max()


def test_colouring_of_nothing_and_of_one_point():
    assert colour_sources(np.zeros((0, 3)), 1.0).shape == (0,)
    assert colour_sources(np.zeros((1, 3)), 1.0).tolist() == [0]


def test_heat_balls_match_one_solve_per_source():
    """One multi-source solve per colour gives each ball its own source's distances, up to the
    heat method's own coupling through its global Poisson solve: measured 5.4% of r here (coarse,
    ~60 vertices per ball), 2.7% on 40,962 vertices. Balls of one colour overlapping would be off
    by a sizeable fraction of r."""
    m = trimesh.creation.icosphere(subdivisions=4)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    rows = np.arange(len(v))
    r = np.full(len(v), 0.3)
    balls = truncated_distances(v, f, rows, r, "heat", workers=1)
    solver = pp3d.MeshHeatMethodDistanceSolver(v, f)
    for s in range(0, len(v), 97):
        d = solver.compute_distance(int(s))
        cols = balls.indices[balls.indptr[s] : balls.indptr[s + 1]]
        got = balls.distances[balls.indptr[s] : balls.indptr[s + 1]]
        assert got[cols == s] == 0.0
        np.testing.assert_allclose(got, d[cols], atol=0.06 * 0.3)
        inside = np.flatnonzero(d <= 0.3 * 0.9)
        assert np.isin(inside, cols).all()  # nothing clearly inside the single-source ball is lost
