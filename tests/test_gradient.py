"""The local fit's tangent gradient (torch_lbo.TangentGradient, torch_lbo.fit.gradient): exactness on
planes, convergence on spheres, a naive per-row reference, shapes, autograd and bad input."""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.spatial
import torch
import trimesh
from numpy.testing import assert_allclose

import torch_lbo
from torch_lbo.experiments import lattice_torus, torus_normals_and_curvature
from torch_lbo.fit.gradient import fit_gradient
from torch_lbo.mesh.geometry import monomial_exponents
from torch_lbo.neighbourhoods.surface import surface_neighbours


def tilted_plane(n=21, seed=0):
    rng = np.random.default_rng(seed)
    g = np.linspace(0.0, 1.0, n)
    x, y = np.meshgrid(g, g)
    p = np.c_[x.ravel(), y.ravel()] + rng.uniform(-0.3, 0.3, (n * n, 2)) / n
    faces = scipy.spatial.Delaunay(p).simplices
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    return np.c_[p, np.zeros(len(p))] @ rot.T, faces, rot[:, 2]


def jittered_sphere(subdivisions, seed=0):
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = m.vertices.copy()
    rng = np.random.default_rng(seed)
    d = rng.uniform(-0.35, 0.35, v.shape) * m.edges_unique_length.mean()
    v += d - np.einsum("ij,ij->i", d, v)[:, None] * v
    return v / np.linalg.norm(v, axis=1, keepdims=True), np.asarray(m.faces)


def random_sphere(n, seed=0):
    p = np.random.default_rng(seed).normal(size=(n, 3))
    v = p / np.linalg.norm(p, axis=1, keepdims=True)
    f = scipy.spatial.ConvexHull(v).simplices
    flip = np.einsum("ij,ij->i", np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), v[f].mean(1)) < 0
    f[flip] = f[flip][:, ::-1]
    return v, f


def ambient_matrices(v, f, **kw):
    indptr, cols, values, normals, level = fit_gradient(v, f, **kw)
    mats = [sp.csr_matrix((values[:, d], cols, indptr), shape=(len(indptr) - 1, len(v))) for d in range(3)]
    return mats, normals, level


def apply(mats, fv):
    return np.stack([m @ fv for m in mats], axis=1)


def xyz_gradient_error(v, f):
    """Max error of the gradient of the degree-3 harmonic xyz on the unit sphere."""
    mats, _, level = ambient_matrices(v, f)
    gp = np.c_[v[:, 1] * v[:, 2], v[:, 0] * v[:, 2], v[:, 0] * v[:, 1]]
    exact = gp - np.einsum("ij,ij->i", gp, v)[:, None] * v
    return np.abs(apply(mats, v[:, 0] * v[:, 1] * v[:, 2]) - exact).max(), level


@pytest.mark.parametrize("order", [2, 3, 4])
def test_exact_on_a_tilted_plane(order):
    v, f, normal = tilted_plane()
    mats, normals, level = ambient_matrices(v, f, order=order)
    assert (level == order).all(), np.bincount(level + 1)
    assert_allclose(np.abs(np.einsum("ij,j->i", normals, normal)), 1.0, atol=1e-12)
    proj = np.eye(3) - np.outer(normal, normal)
    rng = np.random.default_rng(1)
    for degree in range(1, order + 1):
        # a random polynomial of this degree in the ambient coordinates (a sum of products of
        # linear forms), exact on a plane; its gradient by autograd, projected on the plane
        coef = torch.as_tensor(rng.normal(size=(3, degree)))
        x = torch.as_tensor(v).requires_grad_(True)
        value = sum(torch.prod(x @ coef[:, :i], dim=1) for i in range(1, degree + 1))
        (ambient,) = torch.autograd.grad(value.sum(), x)
        fv, grad = value.detach().numpy(), ambient.numpy() @ proj
        got = apply(mats, fv)
        assert_allclose(got, grad, atol=1e-10 * np.abs(grad).max(), err_msg=f"order {order}, degree {degree}")


def test_constants_map_to_zero_and_the_gradient_is_tangent():
    v, f = jittered_sphere(2)
    mats, normals, _ = ambient_matrices(v, f)
    assert np.abs(apply(mats, np.full(len(v), 3.0))).max() < 1e-12
    g = apply(mats, v[:, 0] ** 2 - v[:, 1])
    assert np.abs(np.einsum("ij,ij->i", g, normals)).max() < 1e-12 * np.abs(g).max()
    assert np.abs(np.einsum("ij,ij->i", normals, v) - 1).max() < 1e-4  # the fitted normal


@pytest.mark.parametrize("mesh", ["jittered", "random"])
def test_converges_on_the_sphere_at_least_like_h2(mesh):
    coarse, fine = (
        (jittered_sphere(2), jittered_sphere(3)) if mesh == "jittered" else (random_sphere(640), random_sphere(2560))
    )
    e0, lev0 = xyz_gradient_error(*coarse)
    e1, lev1 = xyz_gradient_error(*fine)
    rate = np.log2(e0 / e1)  # the vertex count quadruples: h halves
    assert rate >= 2.0, (e0, e1, rate)
    assert (lev1 == 4).all()
    assert e1 < {"jittered": 2e-4, "random": 1e-4}[mesh], e1


def naive_gradient_row(v, stencil, dist, row, normal0, order, support=1.1):
    """The same row by plain loops and lstsq: frame, fit, chart metric (module docstring's formula)."""
    eps = support * dist.max()
    pts = (v[stencil] - v[row]) / eps
    w = (1 - np.minimum(dist / eps, 1.0)) ** 4
    centre = (w[:, None] * pts).sum(0) / w.sum()
    cov = sum(wi * np.outer(p - centre, p - centre) for wi, p in zip(w, pts, strict=True))
    vec = np.linalg.eigh(cov)[1]
    n = vec[:, 0] if vec[:, 0] @ normal0 >= 0 else -vec[:, 0]
    a = vec[:, 2]
    b = np.cross(n, a)
    u, vv, z = pts @ a, pts @ b, pts @ n
    expo = monomial_exponents(order)
    P = np.stack([u**i * vv**j for i, j in expo], axis=1)
    sw = np.sqrt(w)
    pinv = np.linalg.pinv(P * sw[:, None]) * sw[None, :]  # coefficients = pinv @ data
    ch = pinv @ z
    xu, xv = a + ch[1] * n, b + ch[2] * n
    g = np.array([[xu @ xu, xu @ xv], [xu @ xv, xv @ xv]])
    ginv = np.linalg.inv(g)
    wu, wv = pinv[1], pinv[2]
    weights = np.zeros((len(stencil), 3))
    for p in range(len(stencil)):
        cu = ginv[0, 0] * wu[p] + ginv[0, 1] * wv[p]
        cv = ginv[1, 0] * wu[p] + ginv[1, 1] * wv[p]
        weights[p] = (cu * xu + cv * xv) / eps
    own = list(stencil).index(row)
    weights[own] = 0.0
    weights[own] = -weights.sum(0)
    return weights


def test_vectorized_rows_equal_a_naive_reference():
    v, f = jittered_sphere(3, seed=3)
    from torch_lbo.mesh.geometry import vertex_normals

    rows = np.array([0, 17, 200, 641])
    indptr, cols, values, _, level = fit_gradient(v, f, rows=rows)
    stencils = surface_neighbours(v, f, rows, 28)
    normals = vertex_normals(v, f)
    for i, row in enumerate(rows):
        assert level[i] == 4
        s = stencils.indices[stencils.indptr[i] : stencils.indptr[i + 1]]
        d = stencils.data[stencils.indptr[i] : stencils.indptr[i + 1]]
        ref = naive_gradient_row(v, s, d, row, normals[row], 4)
        assert_allclose(cols[indptr[i] : indptr[i + 1]], s)
        got = values[indptr[i] : indptr[i + 1]]
        assert_allclose(got, ref, atol=1e-8 * np.abs(ref).max(), err_msg=f"row {row}")


def test_module_shapes_autograd_frames_and_empty_batches():
    m = trimesh.creation.icosphere(subdivisions=2)
    grad = torch_lbo.tangent_gradient(m)
    n = len(m.vertices)
    frames = grad.frames
    assert frames.shape == (n, 3, 3)
    assert_allclose((frames @ frames.transpose(1, 2)).numpy(), np.broadcast_to(np.eye(3), (n, 3, 3)), atol=1e-12)
    assert_allclose(torch.linalg.det(frames).numpy(), 1.0, atol=1e-12)  # right-handed: X x Y = N
    v = torch.as_tensor(m.vertices)
    assert grad(v[:, 0]).shape == (n, 2)
    x = torch.randn(3, n, 4, dtype=torch.float64, requires_grad=True)
    out = grad(x)
    assert out.shape == (3, n, 4, 2)
    assert grad.ambient(x).shape == (3, n, 4, 3)
    assert_allclose(out[1, :, 2].detach().numpy(), grad(x[1, :, 2]).detach().numpy(), atol=1e-14)
    weights = torch.randn_like(out)
    (out * weights).sum().backward()
    # the backward is the transpose: <G x, w> = <x, G^T w>
    gx, gy = grad.grad_x.matrix.to_dense(), grad.grad_y.matrix.to_dense()
    expect = torch.einsum("vu,bvc->buc", gx, weights[..., 0]) + torch.einsum("vu,bvc->buc", gy, weights[..., 1])
    assert_allclose(x.grad.numpy(), expect.numpy(), atol=1e-10)
    empty = torch.zeros(0, n, 3, dtype=torch.float64, requires_grad=True)
    out = grad(empty)
    assert out.shape == (0, n, 3, 2)
    out.sum().backward()
    assert empty.grad.shape == empty.shape
    # the ambient gradient of x . e on the unit sphere is the projection of e on the tangent plane
    amb = grad.ambient(v[:, 2]).numpy()
    nz = m.vertices[:, 2:3] * m.vertices
    assert np.abs(amb - (np.array([0.0, 0.0, 1.0]) - nz)).max() < 2e-3
    assert "order=4" in repr(grad)


def test_normals_argument_and_bad_input():
    m = trimesh.creation.icosphere(subdivisions=1)
    normals = np.asarray(m.vertex_normals)
    grad = torch_lbo.TangentGradient(m, normals=normals, dtype=torch.float32)
    assert grad.frames.dtype == torch.float32
    assert_allclose(grad.frames[:, 2].numpy(), normals, atol=1e-6)
    with pytest.raises(ValueError, match=r"`normals` must be finite and of shape \(42, 3\)"):
        torch_lbo.TangentGradient(m, normals=normals[:5])
    with pytest.raises(ValueError, match="order must be an integer in 2..6"):
        torch_lbo.TangentGradient(m, order=9)
    with pytest.raises(ValueError, match="faces"):
        torch_lbo.TangentGradient(m.vertices, np.array([[0, 1, 99]]))


def test_coarse_thin_tube_keeps_the_fits_order():
    # 14 vertices around a tube of radius 0.3: the Laplacian's resolution test (fit.scale.
    # fails_resolution) keeps order 4 where what order 2 misses is the Taylor remainder; before,
    # 230 of the 644 rows fell to order 2 and the gradient of z + x^2 had rms 2.7e-2 (now 8.9e-3)
    v, f = lattice_torus(46, 14, 1.0, 0.3)
    n, _ = torus_normals_and_curvature(v, 1.0, 0.3)
    indptr, indices, values, _, level = fit_gradient(v, f)
    assert (level == 4).all(), np.bincount(level + 1)
    fn = v[:, 2] + v[:, 0] ** 2
    grad = np.stack([sp.csr_matrix((values[:, i], indices, indptr), shape=(len(v), len(v))) @ fn for i in range(3)], 1)
    ambient = np.stack([2 * v[:, 0], np.zeros(len(v)), np.ones(len(v))], 1)
    exact = ambient - (ambient * n).sum(1, keepdims=True) * n
    rms = np.sqrt((np.linalg.norm(grad - exact, axis=1) ** 2).mean())
    assert rms < 1.5e-2, rms
