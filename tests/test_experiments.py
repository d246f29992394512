"""The experiment kit: meshes, refinement, Table 2 trend, the Section 5 fitting."""

import numpy as np
import pytest

from torch_lbo.experiments import (
    FITTING_SURFACES,
    fit_power_law,
    fit_time_law,
    midpoint_subdivision,
    paper_table_errors,
    regular_grid,
    unstructured_grid,
)
from torch_lbo.mesh.geometry import unique_edges


def _signed_areas(uv, f):
    a, b, c = uv[f[:, 0]], uv[f[:, 1]], uv[f[:, 2]]
    return 0.5 * ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])


@pytest.mark.parametrize("mesh", [regular_grid(10), unstructured_grid()])
def test_meshes_tile_the_square_counter_clockwise(mesh):
    uv, f = mesh
    area = _signed_areas(uv, f)
    assert np.all(area > 0)
    assert abs(area.sum() - 36.0) < 1e-9


def test_unstructured_grid_is_unstructured_and_matches_paper_size():
    uv, f = unstructured_grid()
    inside = (np.abs(uv) <= 1).all(1)
    assert 130 <= inside.sum() <= 175  # the paper's mesh 1 has 152 vertices in [-1, 1]^2
    valence = np.bincount(unique_edges(f).ravel())
    assert {5, 6, 7} <= set(valence[inside].tolist())


def test_midpoint_subdivision():
    uv, f = unstructured_grid(0, 1, spacing=0.2)
    uv2, f2 = midpoint_subdivision(uv, f)
    assert len(f2) == 4 * len(f)
    assert len(uv2) == len(uv) + len(unique_edges(f))
    assert np.allclose(uv2[: len(uv)], uv)  # old vertices keep their indices
    np.testing.assert_allclose(_signed_areas(uv2, f2).sum(), _signed_areas(uv, f).sum())
    assert np.all(_signed_areas(uv2, f2) > 0)


def test_fit_power_law_recovers_a_known_law():
    d = np.array([0.05, 0.025, 0.0125, 0.00625] * 3)
    beta, gamma = fit_power_law(d, 0.2601 * d**1.7947)
    assert abs(beta - 0.2601) < 1e-10 and abs(gamma - 1.7947) < 1e-10
    rng = np.random.default_rng(0)
    beta, gamma = fit_power_law(d, 0.0568 * d**0.9215 * np.exp(rng.normal(0, 0.01, d.size)))
    assert abs(gamma - 0.9215) < 0.03 and abs(beta / 0.0568 - 1) < 0.1
    with pytest.raises(ValueError, match="1-D of the same length >= 2"):
        fit_power_law(np.array([1.0]), np.array([1.0]))


def test_fit_time_law_grid_search_finds_the_error_minimum():
    fit = fit_time_law("regular", levels=2, t_grid=np.geomspace(1e-5, 0.05, 300), progress=False)
    assert set(fit.best_t) == set(FITTING_SURFACES)
    assert fit.beta > 0 and np.isfinite(fit.gamma)
    assert np.allclose(fit.d, [0.05, 0.025])
    for name in FITTING_SURFACES:
        assert np.all(fit.best_error[name] < 0.05)


def test_table2_our_error_falls_on_the_first_levels():
    errors = paper_table_errors(2, levels=[1, 2], methods=["ours"], surfaces=["F1", "F2"], progress=False)
    for s in ("F1", "F2"):
        assert errors[(s, "ours")][2] < 0.8 * errors[(s, "ours")][1], errors


def test_table2_mesh1_points_are_the_same_at_every_level():
    from torch_lbo.experiments import evaluation_rows, paper_mesh

    uv1, _ = paper_mesh(2, 1)
    uv2, _ = paper_mesh(2, 2)
    r1, r2 = evaluation_rows(2, uv1, "mesh1"), evaluation_rows(2, uv2, "mesh1")
    assert np.array_equal(r1, r2) and np.allclose(uv1[r1], uv2[r2])
    assert len(evaluation_rows(2, uv2)) > 3 * len(r2)
    with pytest.raises(ValueError, match="`points`"):
        evaluation_rows(2, uv1, "some")
