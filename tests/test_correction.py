"""The moment-corrected operator: exactness, fallback, accuracy, hostile input."""

import logging

import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import LocalizedLBO, mean_curvature
from torch_lbo.eq14.moments import DEGREES, correct_weights, tangent_frames
from torch_lbo.experiments import SURFACES, graph_vertices, regular_grid, unstructured_grid
from torch_lbo.mesh.geometry import monomial_exponents


def _rows_data(op, v, rows):
    m = op.matrix.coalesce()
    i, j = m.indices()
    return i.numpy(), j.numpy(), m.values().numpy()


@pytest.mark.parametrize("kind", ["quadratic", "quartic"])
def test_exact_on_the_monomials_it_claims_on_a_plane(kind):
    uv, faces = unstructured_grid(-1, 1, spacing=0.05)
    v = np.column_stack([uv, np.zeros(len(uv))])
    rows = np.flatnonzero((np.abs(uv) < 0.3).all(1))[:20]
    op = LocalizedLBO(v, faces, rows=rows, scale=1.0, method=f"eq14-{kind}")
    assert (op.row_order == DEGREES[kind]).all()
    i, j, w = _rows_data(op, v, rows)
    for a, b in monomial_exponents(DEGREES[kind], constant=False):
        target = 2.0 if (a, b) in ((2, 0), (0, 2)) else 0.0
        for k, x in enumerate(rows):
            sel = i == k
            # the plane's tangent frame is (e1, e2) up to a rotation: use a rotation-invariant test
            du, dv = uv[j[sel], 0] - uv[x, 0], uv[j[sel], 1] - uv[x, 1]
            val = (w[sel] * du**a * dv**b).sum()
            scale = np.abs(w[sel] * np.abs(du) ** a * np.abs(dv) ** b).sum()
            if a + b <= 2 or kind == "quartic":
                # degree <= 2 monomials span a rotation-invariant space: exact in any frame;
                # so do all monomials of degree <= 4 together
                assert abs(val - target) <= 1e-9 * max(scale, 1.0), (a, b, val)


def test_exact_in_its_own_frame_on_a_curved_surface():
    uv, faces = regular_grid(40, -1, 1)
    v = graph_vertices(SURFACES["F6"], uv * 0.3)
    rows = np.flatnonzero((np.abs(uv) < 0.4).all(1))[::7]
    from torch_lbo.eq14.assembly import assemble
    from torch_lbo.eq14.parameters import resolve_parameters
    from torch_lbo.geodesics import truncated_distances
    from torch_lbo.mesh.geometry import one_ring_areas, vertex_normals

    p = resolve_parameters(v, faces, rows, preset="regular", scale=1.0, law_factor=0.5, radius_in_sqrt_t=6.0)
    balls = truncated_distances(v, faces, rows, p.r)
    w = assemble(balls, p, one_ring_areas(v, faces) / 3.0)
    row_index = balls.row_index()
    x = rows[row_index]
    off = balls.indices != x
    ptr = np.zeros(len(rows) + 1, dtype=np.int64)
    np.cumsum(np.bincount(row_index[off], minlength=len(rows)), out=ptr[1:])
    rel = v[balls.indices[off]] - v[x[off]]
    normals = vertex_normals(v, faces)[rows]
    w2, level = correct_weights(rel, w[off], ptr, normals, "quartic")
    n, e1, e2 = tangent_frames(rel, w[off], ptr, normals)
    assert np.allclose(np.einsum("ij,ij->i", n, e1), 0) and np.allclose(np.linalg.norm(e2, axis=1), 1)
    for k in np.flatnonzero(level == 0):
        sl = slice(ptr[k], ptr[k + 1])
        u, vv = rel[sl] @ e1[k], rel[sl] @ e2[k]
        for a, b in monomial_exponents(4, constant=False):
            target = 2.0 if (a, b) in ((2, 0), (0, 2)) else 0.0
            val = (w2[sl] * u**a * vv**b).sum()
            scale = (np.abs(w2[sl]) * np.abs(u) ** a * np.abs(vv) ** b).sum()
            assert abs(val - target) <= 1e-9 * max(scale, 1.0)


def test_fallback_is_triggered_and_reported(caplog):
    m = trimesh.creation.icosphere(subdivisions=3)
    e = m.edges_unique_length.mean()
    # r of 1.2 edges: ~6 neighbours, fewer than the 14 quartic monomials
    with caplog.at_level(logging.INFO, logger="torch_lbo.eq14.moments"):
        op = LocalizedLBO(m.vertices, m.faces, method="eq14-quartic", r=1.2 * e)
    assert (op.row_order == 2).all()
    assert "fell back to quadratic" in caplog.text
    # r below one edge: only the vertex itself, nothing to correct
    op2 = LocalizedLBO(m.vertices, m.faces, method="eq14-quartic", r=0.5 * e)
    assert (op2.row_order == 0).all()
    assert torch.isfinite(op2.matrix.values()).all()


def test_jittered_sphere_accuracy():
    rng = np.random.default_rng(0)
    m = trimesh.creation.icosphere(subdivisions=5)  # 10,242 vertices
    v = np.asarray(m.vertices).copy()
    e = m.edges_unique_length.mean()
    v += rng.uniform(-0.3 * e, 0.3 * e, v.shape)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    rows = np.arange(0, len(v), 10)
    h = mean_curvature(v, m.faces, rows=rows, method="eq14-quartic").numpy()
    assert np.abs(h - 1).max() <= 1e-3
    plain = mean_curvature(v, m.faces, rows=rows, method="eq14").numpy()
    assert np.abs(plain - 1).max() > 5e-3


def test_never_nan_on_hostile_meshes(needle_mesh):
    v, faces = needle_mesh
    for kind in ("quadratic", "quartic"):
        op = LocalizedLBO(v, faces, scale=1.0, method=f"eq14-{kind}")
        assert torch.isfinite(op.matrix.values()).all()
    tri = LocalizedLBO([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], method="eq14-quartic")
    assert torch.isfinite(tri.matrix.values()).all()


def test_correction_argument_checks(small_sphere):
    v, f = small_sphere
    with pytest.raises(ValueError, match="`correction` .deprecated: use `method`. must be one of"):
        LocalizedLBO(v, f, correction="cubic")
    with pytest.raises(ValueError, match="`method` must be one of .* got 'eq14-cubic' .did you mean 'eq14-quartic'"):
        LocalizedLBO(v, f, method="eq14-cubic")
    with pytest.raises(ValueError, match="do not combine"):
        LocalizedLBO(v, f, correction="quartic", symmetric=True)
    op = LocalizedLBO(v, f, method="eq14-quadratic")
    base = LocalizedLBO(v, f, method="eq14")
    assert torch.allclose(op.t, base.t / 2)
    assert torch.allclose(op.r, 6 * torch.sqrt(op.t))
