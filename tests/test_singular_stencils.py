"""Stencils whose k nearest vertices lie on one curve: latitude-longitude spheres next to the poles.

There every polynomial fit on the k nearest is singular (the points lie on one conic), and before
the pivot bound of :data:`torch_lbo.fit._kernels.MIN_PIVOT` the fit returned |L x| 5-19x the
truth on the rows next to the poles, at order 4, with no fallback and no warning.
"""

import numpy as np
import pytest
import torch
import trimesh
from numpy.testing import assert_allclose

import torch_lbo
from torch_lbo.baselines import CotanLaplacian
from torch_lbo.fit._kernels import fit_weights
from torch_lbo.mesh.geometry import monomial_exponents, monomials
from torch_lbo.neighbourhoods.surface import SurfaceGraph, balanced_stencil_arrays, stencil_arrays


def _design(u, v, order):
    """(1, N, k) transposed design of monomial_exponents(order) at the points (u, v) (k,)."""
    return np.ascontiguousarray(monomials(u, v, monomial_exponents(order)).T[None])


def _uv_sphere(count):
    m = trimesh.creation.uv_sphere(radius=1.0, count=count)
    return np.asarray(m.vertices), np.asarray(m.faces)


@pytest.mark.parametrize("order", [2, 4])
def test_a_stencil_on_one_conic_is_singular_and_points_off_it_make_it_regular(order):
    t = np.linspace(0.0, 2.0, 30)
    u, v = 0.3 + 0.5 * np.cos(t), 0.5 * np.sin(t) - 0.1  # an arc of a circle: (u-0.3)^2 + (v+0.1)^2 = 1/4
    z = 0.2 * u * u + 0.1 * v * v
    wt = np.ones((1, u.size))
    w, info = fit_weights(_design(u, v, order), wt, z[None], monomial_exponents(order).shape[0])
    assert np.isnan(w).all() and np.isnan(info).all(), f"order {order}: a fit on one conic must be flagged singular"
    # points off the circle make it regular (order 2 needs one, order 4 six: q times the quadratics)
    rng = np.random.default_rng(0)
    off = rng.uniform(-0.6, 0.6, (8, 2))
    u2, v2 = np.concatenate([u, off[:, 0]]), np.concatenate([v, off[:, 1]])
    z2 = 0.2 * u2 * u2 + 0.1 * v2 * v2
    w2, info2 = fit_weights(_design(u2, v2, order), np.ones((1, u2.size)), z2[None], monomial_exponents(order).shape[0])
    assert np.isfinite(w2).all()
    assert_allclose(info2[0, :3], [0.4, 0.0, 0.2], atol=1e-6, err_msg="the Hessian of an exact quadratic height")


@pytest.mark.parametrize("order", [2, 4, 6])
def test_the_moment_normal_matrix_fits_like_a_per_row_weighted_lstsq(order):
    rng = np.random.default_rng(order)
    rows, k = 5, 2 * monomial_exponents(order).shape[0]
    u, v = rng.uniform(-0.9, 0.9, (2, rows, k))
    z = 0.3 * u * u - 0.2 * u * v + 0.1 * v**3 + 0.05 * np.sin(3 * u) + 0.02 * rng.standard_normal((rows, k))
    wt = (1 - np.minimum(np.hypot(u, v) / 1.3, 1.0)) ** 4
    expo = monomial_exponents(order)
    pmat = np.ascontiguousarray(monomials(u, v, expo).transpose(0, 2, 1))
    _, info = fit_weights(pmat, wt, z, expo.shape[0])
    for r in range(rows):
        root = np.sqrt(wt[r])
        coef = np.linalg.lstsq(pmat[r].T * root[:, None], z[r] * root, rcond=None)[0]
        hess = [2 * coef[3], coef[4], 2 * coef[5]]
        resid = z[r] - coef @ pmat[r]
        assert_allclose(info[r, :3], hess, rtol=1e-8, atol=1e-10, err_msg=f"order {order} row {r}: Hessian")
        assert_allclose(info[r, 3], np.sqrt((wt[r] * resid**2).sum() / wt[r].sum()), rtol=1e-6, err_msg="residual")


def test_balanced_stencils_reach_the_next_rings_where_the_nearest_stay_on_one():
    v, f = _uv_sphere([64, 64])
    graph = SurfaceGraph(v, f)
    lat = np.round(np.degrees(np.arccos(np.clip(v[:, 2], -1, 1))), 6)
    rows = np.flatnonzero(np.isclose(lat, np.unique(lat)[1]))[:5]  # the first ring below the north pole
    near, _ = stencil_arrays(graph, rows, 28)
    spread, dist = balanced_stencil_arrays(graph, rows, 28, pool=4)
    n = len(v)
    for i, r in enumerate(rows):
        assert len(np.unique(lat[near[i]])) == 1, "the 28 nearest of a first-ring vertex lie on its ring"
        cols = spread[i][spread[i] < n]
        assert cols.size == 28 and len(np.unique(cols)) == 28 and r in cols
        assert (np.diff(cols) > 0).all(), "sorted columns"
        assert len(np.unique(lat[cols])) >= 3, "the balanced stencil reaches the pole and the next rings"
        assert_allclose(dist[i][spread[i] < n], np.linalg.norm(v[cols] - v[r], axis=1), rtol=1e-12)


@pytest.mark.parametrize("count", [[32, 32], [64, 64]])
def test_latitude_longitude_spheres_are_accurate_at_the_poles(count):
    v, f = _uv_sphere(count)
    op = torch_lbo.LocalizedLBO(v, f, progress=False)
    err = np.abs(np.linalg.norm(op(torch.as_tensor(v)).numpy(), axis=1) / 2 - 1.0)
    cot = np.abs(np.linalg.norm(CotanLaplacian(v, f)(torch.as_tensor(v)).numpy(), axis=1) / 2 - 1.0)
    # measured: max 6.0e-5 / 4.0e-6 (cotan 1.0e-3 / 2.7e-4); before the pivot bounds 5.3 / 16
    assert err.max() < 1e-3, f"{count}: max |H - 1| {err.max():.2e} (worst row {err.argmax()})"
    assert err.max() < cot.max() and np.sqrt((err**2).mean()) < 0.2 * np.sqrt((cot**2).mean())
    assert (np.asarray(op.row_order) == 4).all()


@pytest.mark.parametrize("count", [[32, 32], [64, 64]])
def test_the_tangent_gradient_is_accurate_at_the_poles_too(count):
    v, f = _uv_sphere(count)
    grad = torch_lbo.tangent_gradient(v, f)
    comp = grad(torch.as_tensor(v[:, 2])).numpy()  # (V, 2) along basisX, basisY
    frames = grad.frames.numpy()
    got = comp[:, :1] * frames[:, 0] + comp[:, 1:2] * frames[:, 1]
    exact = np.array([0.0, 0.0, 1.0]) - v[:, 2:3] * v  # grad of z on the unit sphere
    err = np.linalg.norm(got - exact, axis=1)
    # measured: max 2.4e-5 / 7.9e-8 (median 8.6e-7 / 1.1e-8); before the pivot bounds 0.10 / 0.05,
    # at the rings next to the poles, where |grad z| ~ 0.1
    assert err.max() < 2e-4, f"{count}: max gradient error {err.max():.2e} (row {err.argmax()})"
    assert (np.asarray(grad.row_order) == 4).all()


@pytest.mark.parametrize("order", [2, 3, 5, 6])
def test_every_order_is_finite_and_accurate_on_a_uv_sphere(order):
    # order 2 kept conics lifted by one rim point (pivot ~2e-11, max |H - 1| 14) before the bounds
    # by degree, and its failed order-m weights (NaN) leaked into 2 rows; measured max 1.1e-3 (order
    # 2), 1.2e-3, 2.6e-6, 3.2e-7 (orders 3, 5, 6)
    v, f = _uv_sphere([64, 64])
    op = torch_lbo.LocalizedLBO(v, f, order=order, progress=False)
    assert torch.isfinite(op.values).all()
    err = np.abs(np.linalg.norm(op(torch.as_tensor(v)).numpy(), axis=1) / 2 - 1.0)
    assert err.max() < 5e-3, f"order {order}: max |H - 1| {err.max():.2e}"
