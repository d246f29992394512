"""``LocalizedLBO(..., min_radius=rho)``: the local fit at a length of the surface (torch_lbo.fit.min_radius)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import torch
import trimesh
from numpy.testing import assert_allclose

from torch_lbo import LocalizedLBO, load_mesh
from torch_lbo.methods import BuildOptions

BUNNY = Path(__file__).parent / "data" / "bunny_small.ply"


def _csr(op) -> sp.csr_matrix:
    return sp.csr_matrix(
        (op.values.double().numpy(), op.col_indices.numpy(), op.crow_indices.numpy()), shape=tuple(op.shape)
    )


def _build(v, f, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return LocalizedLBO(v, f, progress=False, **kw)


def _mean_edge(v, f) -> float:
    return float(trimesh.Trimesh(v, f, process=False).edges_unique_length.mean())


def test_none_is_the_default_bitwise():
    m = trimesh.creation.icosphere(3)
    a, b = _build(m.vertices, m.faces), _build(m.vertices, m.faces, min_radius=None)
    assert torch.equal(a.values, b.values) and torch.equal(a.col_indices, b.col_indices)


def test_rows_reach_the_radius_and_wider_rows_are_kept():
    # a sphere refined on one side: rows there are narrower than rho, the others keep their fit
    m = trimesh.creation.icosphere(3)
    v, f = trimesh.remesh.subdivide(m.vertices, m.faces, face_index=np.flatnonzero(m.triangles_center[:, 2] > 0.3))
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    base = _build(v, f, referee=False)  # min_radius runs no referee
    rho = float(np.median(base.r.numpy()))
    op = _build(v, f, min_radius=rho)
    a, b = _csr(base), _csr(op)
    wide = base.r.numpy() >= rho
    assert 0 < wide.sum() < len(v)
    # the rows already as wide as rho: bitwise the plain fit's
    assert (a[wide] != b[wide]).nnz == 0
    # the others: k entries within rho, the farthest near it, and their radius is reported
    d = sp.coo_matrix(b[~wide])
    rows_v = np.flatnonzero(~wide)[d.row]
    dist = np.linalg.norm(v[d.col] - v[rows_v], axis=1)
    far = np.zeros((~wide).sum())
    np.maximum.at(far, d.row, dist)
    assert dist.max() <= rho * (1 + 1e-9)
    assert far.min() >= 0.75 * rho, far.min()
    assert_allclose(np.diff(b.indptr)[~wide], 28, err_msg="the refitted rows keep k = 28 entries")
    assert (op.r.numpy()[~wide] >= 0.75 * rho).all()


def test_exactness_and_the_price_on_a_sphere():
    m = trimesh.creation.icosphere(4)
    v, f = m.vertices, m.faces
    e = _mean_edge(v, f)
    err = {}
    for mult in (0, 3, 6):
        op = _build(v, f, min_radius=mult * e) if mult else _build(v, f)
        L = _csr(op)
        assert_allclose(L @ np.ones(len(v)), 0.0, atol=1e-9, err_msg="constants map to 0")
        err[mult] = np.abs(np.linalg.norm(L @ v, axis=1) / 2 - 1).max()
    # the operator converges to the surface smoothed at rho: the error grows with it, stays small
    assert err[0] < err[3] < err[6] < 5e-3, err
    assert err[3] > 1e-6, err


def test_plane_is_exact_on_quadratics():
    g = np.stack(np.meshgrid(np.linspace(0, 1, 41), np.linspace(0, 1, 41)), -1).reshape(-1, 2)
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(0)
    g[:, :] += rng.uniform(-0.3, 0.3, g.shape) / 40 * ((g > 0) & (g < 1))
    f = Delaunay(g).simplices
    v = np.c_[g, np.zeros(len(g))]
    op = _build(v, f, min_radius=0.1)
    L = _csr(op)
    inner = np.flatnonzero((np.abs(g - 0.5) < 0.3).all(1))
    assert (op.r.numpy()[inner] >= 0.075).all()
    for fn, lap in ((g[:, 0], 0.0), (g[:, 1], 0.0), ((g**2).sum(1), 4.0), (g[:, 0] * g[:, 1], 0.0)):
        assert_allclose((L @ fn)[inner], lap, atol=1e-8, err_msg="exact on the polynomials of degree 2")


def test_bunny_retriangulation_agrees_at_one_length():
    """The reason for the option: on the scan of tests/data, a 1-to-4 refinement (chord midpoints:
    the same polyhedron) changes H at the old vertices by several times its median by default
    (the stencil halves), far less at one length (measured 95th percentile 5.1 / 0.67 with jitter,
    benchmarks/real_meshes.py)."""
    mesh = load_mesh(BUNNY)
    v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    vr, fr = trimesh.remesh.subdivide(v, f)
    n = np.asarray(trimesh.Trimesh(v, f, process=False).vertex_normals)
    e = _mean_edge(v, f)
    p95 = {}
    for name, kw in (("default", {}), ("min_radius", {"min_radius": 6 * e})):
        h0 = ((_csr(_build(v, f, **kw)) @ v) * n).sum(1)
        h1 = ((_csr(_build(vr, fr, **kw)) @ vr)[: len(v)] * n).sum(1)
        p95[name] = np.percentile(np.abs(h1 - h0), 95) / np.median(np.abs(h0))
    assert p95["min_radius"] < 1.0 < p95["default"], p95
    assert p95["min_radius"] < p95["default"] / 3, p95


@pytest.mark.filterwarnings("ignore:method=.fit.. .* fell back")
def test_radius_beyond_the_surface_warns():
    m = trimesh.creation.icosphere(2, radius=0.1)
    with pytest.warns(UserWarning, match="min_radius=1: .* fitted within a smaller radius"):
        LocalizedLBO(m.vertices, m.faces, progress=False, min_radius=1.0)


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), True, "3"])
def test_bad_values_name_the_argument(bad):
    m = trimesh.creation.icosphere(1)
    with pytest.raises(ValueError, match="`min_radius` must be a positive finite length"):
        LocalizedLBO(m.vertices, m.faces, min_radius=bad)


def test_other_methods_and_the_referee_refuse_it():
    m = trimesh.creation.icosphere(1)
    with pytest.raises(ValueError, match="`min_radius` does not apply to method='eq14'"):
        LocalizedLBO(m.vertices, m.faces, method="eq14", min_radius=0.5)
    with pytest.raises(ValueError, match="`referee=True` does not apply with `min_radius`"):
        LocalizedLBO(m.vertices, m.faces, min_radius=0.5, referee=True)


def test_it_is_part_of_the_cache_key():
    assert BuildOptions.create(min_radius=0.25).cache_fields()["min_radius"] == 0.25
    assert BuildOptions.create().cache_fields()["min_radius"] is None
