"""The compact diffusion operator, the P2 elements, the certified eigensolver and the high-order basis."""

import numpy as np
import pytest
import scipy.sparse as sp
import torch
import trimesh
from numpy.testing import assert_allclose
from scipy.linalg import eigh

import torch_lbo
from torch_lbo.baselines import CotanLaplacian
from torch_lbo.fem.nodes import edge_nodes, height_fits
from torch_lbo.fem.p2 import _element_matrices, p2_matrices, p2_mesh, shape_functions, vertex_quadrature
from torch_lbo.fem.pencil import count_below, nested_dissection, smallest_eigenpairs
from torch_lbo.spectral import eigs


def sphere_spectrum(k):
    l = np.concatenate([[l] * (2 * l + 1) for l in range(20)])[:k]
    return l * (l + 1.0)


def icosphere(sub):
    m = trimesh.creation.icosphere(subdivisions=sub)
    return np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)


def random_sphere(n, seed=0):
    p = np.random.default_rng(seed).normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    h = trimesh.convex.convex_hull(p)
    return np.asarray(h.vertices), np.asarray(h.faces, dtype=np.int64)


def flat_square(n=9, seed=0):
    """A jittered lattice triangulation of [0, 1]^2 at z = 0."""
    g = np.linspace(0, 1, n)
    x, y = np.meshgrid(g, g)
    pts = np.stack([x.ravel(), y.ravel()], 1)
    inner = (pts > 0).all(1) & (pts < 1).all(1)
    pts[inner] += np.random.default_rng(seed).uniform(-0.3, 0.3, (inner.sum(), 2)) / (n - 1)
    from scipy.spatial import Delaunay

    f = Delaunay(pts).simplices.astype(np.int64)
    return np.c_[pts, np.zeros(len(pts))], f


def hemisphere(n=1500, ring=60, seed=0):
    """Random points on the upper unit hemisphere with a regular ring on the equator (its boundary)."""
    p = np.random.default_rng(seed).normal(size=(n, 3))
    p[:, 2] = np.abs(p[:, 2]) + 0.05
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    a = np.linspace(0, 2 * np.pi, ring, endpoint=False)
    pts = np.concatenate([p, np.c_[np.cos(a), np.sin(a), np.zeros(ring)]])
    h = trimesh.convex.convex_hull(pts)
    v, f = np.asarray(h.vertices), np.asarray(h.faces, dtype=np.int64)
    f = f[~(np.abs(v[f][..., 2]) < 1e-12).all(1)]  # drop the flat bottom
    return v, f


# --- the compact diffusion operator --------------------------------------------------------


@pytest.mark.parametrize("mesh", ["regular", "random", "needles", "nonmanifold", "two_components", "open"], ids=str)
def test_intrinsic_operator_is_a_bounded_symmetric_graph_laplacian(mesh, needle_mesh):
    if mesh == "regular":
        v, f = icosphere(2)
    elif mesh == "random":
        v, f = random_sphere(400)
    elif mesh == "needles":
        v, f = needle_mesh
        v, f = np.asarray(v), np.asarray(f)
    elif mesh == "nonmanifold":  # a fin: a third sheet on one edge of a sphere
        v, f = icosphere(2)
        a, b = f[0, 0], f[0, 1]
        tip = 0.5 * (v[a] + v[b]) * 1.6
        v = np.vstack([v, tip])
        f = np.vstack([f, [a, b, len(v) - 1]])
    elif mesh == "two_components":
        v1, f1 = icosphere(2)
        v, f = np.vstack([v1, v1 + 3.0]), np.vstack([f1, f1 + len(v1)])
    else:
        v, f = hemisphere(300, 30)
    op = torch_lbo.diffusion_operator(v, f)
    assert op.method == "intrinsic-delaunay" and op.symmetric and op.role == "diffusion"
    w = op.W.to_dense()
    assert torch.equal(w, w.T)
    off = w - torch.diag(w.diagonal())
    assert (off >= 0).all(), "intrinsic Delaunay cotan weights are non-negative"
    assert (w.sum(1).abs() <= 1e-10 * w.diagonal().abs().max()).all()
    assert (op.M > 0).all()
    lam = eigh(-w.numpy(), np.diag(op.M.numpy()), eigvals_only=True)
    assert lam.min() >= -1e-10 * lam.max(), f"negative eigenvalue {lam.min()} on {mesh}"
    assert op.nnz / op.shape[0] <= 10
    # L = M^-1 W, and it annihilates constants
    x = torch.randn(op.shape[0], 2, dtype=torch.float64)
    assert_allclose(op(x).numpy(), (w @ x / op.M[:, None]).numpy(), rtol=1e-12, atol=1e-12)
    assert op(torch.ones(op.shape[0], dtype=torch.float64)).abs().max() < 1e-8 * w.diagonal().abs().max()


def test_intrinsic_spectrum_beats_or_matches_cotan_on_random_points():
    v, f = random_sphere(1000)
    exact = sphere_spectrum(25)[1:]
    ours = eigs(torch_lbo.diffusion_operator(v, f), 25).evals.numpy()[1:]
    cot = eigs(CotanLaplacian(v, f), 25).evals.numpy()[1:]
    e_ours, e_cot = np.abs(ours / exact - 1).max(), np.abs(cot / exact - 1).max()
    assert e_ours <= 1.1 * e_cot, (e_ours, e_cot)


def test_stable_time_bounds_the_spectrum():
    v, f = random_sphere(300)
    op = torch_lbo.diffusion_operator(v, f)
    lam_max = eigh(-op.W.to_dense().numpy(), np.diag(op.M.numpy()), eigvals_only=True).max()
    h = op.stable_time
    assert h * lam_max <= 2.0 + 1e-12
    assert h * lam_max > 0.5, "the bound should not be loose by more than 4x on a mesh"


def test_explicit_diffusion_is_stable_for_every_time():
    from torch_lbo.nn import LaplacianDiffusion

    v, f = random_sphere(300)
    op = torch_lbo.diffusion_operator(v, f)
    x = torch.randn(op.shape[0], 3, dtype=torch.float64)
    m = op.M[:, None]
    norm0 = (m * x * x).sum().sqrt()
    for t in (1e-5, 1e-3, 1e-1, 10.0):
        layer = LaplacianDiffusion(3, init_time=t, max_steps=8)
        if t > 8 * op.stable_time:
            with pytest.warns(RuntimeWarning, match="clamped"):
                y = layer(x, op)
        else:
            y = layer(x, op)
        assert (m * y * y).sum().sqrt() <= norm0 * (1 + 1e-12), f"explicit diffusion grew at t={t}"
    # below the stable step the layer is the plain step f + t L f
    layer = LaplacianDiffusion(3, init_time=0.5 * op.stable_time)
    assert_allclose(layer(x, op).detach().numpy(), (x + layer.time[None] * op(x)).detach().numpy(), rtol=1e-12)


# --- P2 elements ----------------------------------------------------------------------------


def _naive_element(x):
    """Element matrices by explicit loops over the rule's points (the reference for the einsums)."""
    from torch_lbo.fem.p2 import _BARY, _WEIGHTS

    k, m = np.zeros((6, 6)), np.zeros((6, 6))
    for (l0, l1, l2), wq in zip(_BARY, _WEIGHTS, strict=True):
        n = [l0 * (2 * l0 - 1), l1 * (2 * l1 - 1), l2 * (2 * l2 - 1), 4 * l0 * l1, 4 * l1 * l2, 4 * l2 * l0]
        # d/dxi1 (L1 direction) and d/dxi2 (L2 direction), L0 = 1 - L1 - L2
        dn = [
            [-(4 * l0 - 1), -(4 * l0 - 1)],
            [4 * l1 - 1, 0.0],
            [0.0, 4 * l2 - 1],
            [4 * (l0 - l1), -4 * l1],
            [4 * l2, 4 * l1],
            [-4 * l2, 4 * (l0 - l2)],
        ]
        dn = np.array(dn)
        jac = x.T @ dn  # (3, 2)
        g = jac.T @ jac
        da = np.sqrt(np.linalg.det(g)) * wq
        gi = np.linalg.inv(g)
        for a in range(6):
            for b in range(6):
                k[a, b] += dn[a] @ gi @ dn[b] * da
                m[a, b] += n[a] * n[b] * da
    return k, m


def test_element_matrices_match_a_naive_loop():
    rng = np.random.default_rng(3)
    corners = rng.normal(size=(3, 3))
    mids = 0.5 * (corners[[0, 1, 2]] + corners[[1, 2, 0]]) + 0.05 * rng.normal(size=(3, 3))  # curved
    x = np.concatenate([corners, mids])
    k, m = _element_matrices(x[None])
    kn, mn = _naive_element(x)
    assert_allclose(k[0], kn, rtol=1e-12, atol=1e-12, err_msg="stiffness")
    assert_allclose(m[0], mn, rtol=1e-12, atol=1e-12, err_msg="mass")


def test_shape_functions_interpolate_quadratics_with_their_derivatives():
    # at any barycentric point: a partition of unity, exact on every quadratic of the reference
    # coordinates (node values -> the function), and dN/dxi the derivative (central differences)
    rng = np.random.default_rng(0)
    bary = rng.dirichlet(np.ones(3), size=50)
    nodes = np.array([[0, 0], [1, 0], [0, 1], [0.5, 0], [0.5, 0.5], [0, 0.5]])  # [x0, x1, x2, e01, e12, e20]
    val, grad = shape_functions(bary)
    assert_allclose(val.sum(1), 1.0, atol=1e-14, err_msg="partition of unity")
    assert_allclose(grad.sum(1), 0.0, atol=1e-13, err_msg="derivatives of a partition of unity")
    xi = bary[:, 1:]
    for a, b in ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)):
        f_nodes = nodes[:, 0] ** a * nodes[:, 1] ** b
        assert_allclose(val @ f_nodes, xi[:, 0] ** a * xi[:, 1] ** b, atol=1e-14, err_msg=f"u^{a} v^{b}")
    h = 1e-6
    for d in range(2):
        step = np.zeros(2)
        step[d] = h
        plus = shape_functions(np.column_stack([1 - (xi + step).sum(1), xi + step]))[0]
        minus = shape_functions(np.column_stack([1 - (xi - step).sum(1), xi - step]))[0]
        assert_allclose(grad[:, :, d], (plus - minus) / (2 * h), atol=1e-8, err_msg=f"dN/dxi_{d}")


def test_p2_is_exact_on_quadratics_of_a_flat_mesh():
    v, f = flat_square()
    mesh = p2_mesh(v, f)  # on a plane the height fits put every edge node on the chord
    assert_allclose(mesh.nodes[:, 2], 0.0, atol=1e-12)
    assert_allclose(mesh.nodes[len(v) :], 0.5 * (v[mesh.edges.edges[:, 0]] + v[mesh.edges.edges[:, 1]]), atol=1e-12)
    k, m = p2_matrices(mesh)
    x, y = mesh.nodes[:, 0], mesh.nodes[:, 1]
    one = np.ones_like(x)
    assert_allclose(one @ m @ one, 1.0, rtol=1e-12, err_msg="area")
    assert_allclose(k @ one, 0.0, atol=1e-12, err_msg="constants are in the kernel")
    assert_allclose(x @ k @ x, 1.0, rtol=1e-12, err_msg="int |grad x|^2")
    assert_allclose(x @ k @ y, 0.0, atol=1e-12)
    q = x**2  # P2 holds x^2 exactly: int |grad x^2|^2 = int 4 x^2 = 4/3
    assert_allclose(q @ k @ q, 4.0 / 3.0, rtol=1e-12, err_msg="int |grad x^2|^2")
    assert_allclose(q @ m @ one, 1.0 / 3.0, rtol=1e-12, err_msg="int x^2")
    w = vertex_quadrature(mesh, m)
    assert (w > 0).all()
    assert_allclose(w.sum(), 1.0, rtol=1e-12)
    assert_allclose(w @ v[:, 0], 0.5, rtol=1e-12, err_msg="hat weights integrate linear functions")


def test_edge_nodes_converge_to_the_sphere_at_fourth_order_and_the_default_at_fifth():
    errs = []
    for sub in (2, 3, 4):
        v, f = icosphere(sub)
        nodes = edge_nodes(v, f, degree=3)
        assert nodes.fitted.all()
        errs.append(np.abs(np.linalg.norm(nodes.points, axis=1) - 1).max())
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert (rates > 3.5).all(), (errs, rates)
    # the default, degree 4 (nodes.py): max error 1.8e-4, 2.2e-6, 3.4e-8, rates 6.3 and 6.0
    quartic = [np.abs(np.linalg.norm(edge_nodes(*icosphere(sub)).points, axis=1) - 1).max() for sub in (2, 3)]
    assert np.log2(quartic[0] / quartic[1]) > 5 and quartic[1] < 5e-6, quartic
    assert quartic[1] < 0.1 * errs[1], "the default nodes are the quartic's, not the cubic's"
    v, f = random_sphere(2000)
    chord = np.abs(
        np.linalg.norm(0.5 * (v[edge_nodes(v, f).edges[:, 0]] + v[edge_nodes(v, f).edges[:, 1]]), axis=1) - 1
    )
    assert np.abs(np.linalg.norm(edge_nodes(v, f).points, axis=1) - 1).max() < 0.05 * chord.max()


def test_height_fits_fall_back_to_the_cubic_on_small_stencils():
    """A stencil that cannot carry the quartic (14 coefficients on fewer than 17 points) fits the
    cubic on the same points: its coefficients lead, the quartic ones are 0."""
    v, f = icosphere(3)
    quartic_or_cubic = height_fits(v, f, 4, 14, fallback=3)
    cubic = height_fits(v, f, 3, 14)
    assert quartic_or_cubic.ok.all() and cubic.ok.all()
    # the same fit to rounding: the cubic's normal matrix is the leading block of the quartic's
    # (one batched product for both degrees), whose sums BLAS may order differently
    assert_allclose(
        quartic_or_cubic.coef[:, :9], cubic.coef, rtol=1e-10, atol=1e-13, err_msg="the cubic fit, unchanged"
    )
    assert (quartic_or_cubic.coef[:, 9:] == 0).all()
    assert not height_fits(v, f, 4, 14, fallback=None).ok.any(), "without a fallback no fit is usable"
    full = height_fits(v, f, 4, fallback=3)  # the default 20-point stencil carries the quartic
    assert full.ok.all() and (np.abs(full.coef[:, 9:]).max(axis=1) > 0).all()


def test_height_fits_do_not_depend_on_the_block_size(monkeypatch):
    import torch_lbo.fem.nodes as nodes

    v, f = random_sphere(700)
    whole = height_fits(v, f, 4, fallback=3)
    monkeypatch.setattr(nodes, "_BLOCK", 97)
    blocked = height_fits(v, f, 4, fallback=3)
    assert_allclose(blocked.coef, whole.coef, rtol=0, atol=0, err_msg="blocked fits")
    assert (blocked.ok == whole.ok).all()


def test_height_fits_keep_the_cubic_where_the_quartic_fits_noise():
    """A noisy sphere: the quartic's residual is not clearly below the cubic's, so most vertices
    keep the cubic; on the clean sphere the quartic everywhere but at a few sliver stencils whose
    quartic is too poorly conditioned (measured 5 of 900)."""
    v, f = random_sphere(900)
    clean = height_fits(v, f, 4, fallback=3)
    assert (np.abs(clean.coef[:, 9:]).max(axis=1) > 0).mean() > 0.98, "clean: the quartic nearly everywhere"
    edge = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1).mean()
    noisy = v + 0.05 * edge * np.random.default_rng(1).normal(size=v.shape)
    fits = height_fits(noisy, f, 4, fallback=3)
    cubic_only = (fits.coef[:, 9:] == 0).all(axis=1)
    assert fits.ok.all() and cubic_only.mean() > 0.6, cubic_only.mean()  # measured 0.84 (1% noise: 0.85)


@pytest.mark.parametrize(("nu", "nv", "minor"), [(36, 18, 0.4), (48, 24, 0.4), (20, 20, 0.5), (30, 30, 0.3)])
def test_edge_nodes_on_anisotropic_lattices_keep_the_area(nu, nv, minor, monkeypatch):
    """Torus lattices: the default (cubic) nodes give the P2 area to 1.5e-3 (36 x 18: -7.8e-4).
    Unguarded quartic fits, nearly singular on stencils along four grid lines, were wild at the
    chord midpoints (36 x 18: +1.3e-2, 20 x 20: +2.1e-1); the quartic's condition bound sends
    those vertices to the cubic, and the quartic nodes are then no worse than the cubic's."""
    from torch_lbo.experiments import lattice_torus
    from torch_lbo.fem import nodes as nodes_module

    v, f = lattice_torus(nu, nv, 1.0, minor)
    exact = 4 * np.pi**2 * minor

    def off_surface(nodes):
        return np.abs(np.hypot(np.hypot(nodes.points[:, 0], nodes.points[:, 1]) - 1.0, nodes.points[:, 2]) - minor)

    cubic = edge_nodes(v, f)
    area = p2_matrices(p2_mesh(v, f, cubic))[1].sum()
    assert abs(area / exact - 1) < 1.5e-3, area
    quartic = edge_nodes(v, f, degree=4)
    q_area = p2_matrices(p2_mesh(v, f, quartic))[1].sum()
    assert abs(q_area / exact - 1) <= max(abs(area / exact - 1), 1e-4), (q_area / exact - 1, area / exact - 1)
    assert off_surface(quartic).max() <= 1.01 * off_surface(cubic).max()
    # the guard is what does it: without it the quartic is wild on this lattice
    monkeypatch.setattr(nodes_module, "_MAX_CONDITION_QUARTIC", nodes_module._MAX_CONDITION)
    wild = edge_nodes(v, f, degree=4)
    assert off_surface(wild).max() > 5 * off_surface(cubic).max(), "the unguarded quartic's failure (docs/spectral.md)"


# --- the certified eigensolver --------------------------------------------------------------


def test_nested_dissection_is_a_permutation():
    v, f = icosphere(3)
    mesh = p2_mesh(v, f)
    k, m = p2_matrices(mesh)
    perm = nested_dissection(k + m, mesh.nodes, leaf=16)
    assert np.array_equal(np.sort(perm), np.arange(k.shape[0]))


def test_count_below_is_the_inertia():
    v, f = random_sphere(500)
    op = torch_lbo.diffusion_operator(v, f)
    a = sp.csr_matrix(-op.W.to_dense().numpy())
    b = sp.diags(op.M.numpy())
    lam = eigh(a.toarray(), b.toarray(), eigvals_only=True)
    for tau in (0.5 * (lam[3] + lam[4]), 0.5 * (lam[30] + lam[31]), 57.3):
        assert count_below(a, b, tau) == int((lam < tau).sum())
        mesh_perm = nested_dissection(a + b, v)
        assert count_below(a, b, tau, mesh_perm) == int((lam < tau).sum())


@pytest.fixture(scope="module")
def pencils():
    """(name, operator) of the acceptance: cotan, the compact W and eq. (14) on two icospheres and
    a random-point sphere (eq. (14) on the 642-vertex icosphere only: its build is the slow part)."""
    out = []
    for name, (v, f) in {"ico642": icosphere(3), "random700": random_sphere(700)}.items():
        out.append((f"{name}-cotan", CotanLaplacian(v, f)))
        out.append((f"{name}-intrinsic", torch_lbo.diffusion_operator(v, f)))
    v, f = icosphere(3)
    out.append(("ico642-eq14", torch_lbo.diffusion_operator(v, f, method="eq14-symmetric")))
    return out


def _check_k_smallest(pencils, ks):
    from torch_lbo.spectral import _stiffness_and_mass

    for name, op in pencils:
        a, mass, _ = _stiffness_and_mass(op)
        dense = eigh(a.toarray(), np.diag(mass), eigvals_only=True)
        for k in ks:
            basis = eigs(op, k, heat_correction=False)
            assert basis.certified
            assert_allclose(
                basis.evals.numpy(), np.maximum(dense[:k], 0), rtol=1e-8, atol=1e-8 * dense[k], err_msg=f"{name}, k={k}"
            )


#: the k that cut an icosphere's degenerate clusters (l^2 + 2l + 1 = 4, 9, 16, 25, 36, 49 and one
#: either side), where ARPACK without the certificate returned a wrong spectrum (issue #22: cotan
#: at 24, 25, 31, 32, 41; eq. (14) at 23, 48, 49, 57, 58), and the ends
_CUTTING_K = (1, 2, 3, 4, 5, 8, 9, 10, 15, 16, 17, 23, 24, 25, 26, 31, 32, 35, 36, 37, 41, 48, 49, 50, 57, 58, 60)


def test_eigs_returns_the_k_smallest_where_k_cuts_a_cluster(pencils):
    _check_k_smallest(pencils, _CUTTING_K)


@pytest.mark.slow
def test_eigs_returns_the_k_smallest_for_every_k(pencils):
    _check_k_smallest(pencils, range(1, 61))


@pytest.mark.slow
def test_eigs_returns_the_k_smallest_for_every_k_2562():
    from torch_lbo.spectral import _stiffness_and_mass

    v, f = icosphere(4)
    for op in (CotanLaplacian(v, f), torch_lbo.diffusion_operator(v, f)):
        a, mass, _ = _stiffness_and_mass(op)
        dense = eigh(a.toarray(), np.diag(mass), eigvals_only=True)
        for k in range(1, 61):
            assert_allclose(
                eigs(op, k).evals.numpy(), np.maximum(dense[:k], 0), rtol=1e-8, atol=1e-8 * dense[k], err_msg=f"k={k}"
            )


def test_pencil_solver_against_dense_with_a_consistent_mass():
    v, f = icosphere(2)
    mesh = p2_mesh(v, f)
    k, m = p2_matrices(mesh)
    dense = eigh(k.toarray(), m.toarray(), eigvals_only=True)
    for kk in (1, 4, 9, 16, 24, 25, 31, 36, 48, 60):
        sol = smallest_eigenpairs(k, m, kk, coords=mesh.nodes)
        assert sol.certified and sol.solver == "lanczos"
        assert_allclose(sol.values, dense[:kk], rtol=1e-8, atol=1e-8 * dense[kk], err_msg=f"k={kk}")
        gram = sol.vectors.T @ (m @ sol.vectors)
        assert_allclose(gram, np.eye(kk), atol=1e-10)


def _p2_pencil(level=2):
    v, f = icosphere(level)
    mesh = p2_mesh(v, f)
    k, m = p2_matrices(mesh)
    return mesh, k, m, eigh(k.toarray(), m.toarray(), eigvals_only=True)


def test_block_lanczos_against_dense():
    """The block Lanczos path (k >= 50 with an estimate of lambda_k) on a 642-unknown P2 pencil
    (consistent mass, icosahedral multiplicities up to 5): the k smallest, M-orthonormal."""
    mesh, k, m, dense = _p2_pencil()
    area = float(m.sum())
    for kk in (50, 60, 64, 81, 120):
        sol = smallest_eigenpairs(k, m, kk, coords=mesh.nodes, lambda_k_estimate=4 * np.pi * kk / area)
        assert sol.certified and sol.solver == "block-lanczos", (kk, sol.solver)
        assert_allclose(sol.values, dense[:kk], rtol=1e-9, atol=1e-9 * dense[kk], err_msg=f"k={kk}")
        assert_allclose(sol.vectors.T @ (m @ sol.vectors), np.eye(kk), atol=1e-10, err_msg=f"k={kk}")
        residual = k @ sol.vectors - (m @ sol.vectors) * sol.values
        assert np.abs(residual).max() < 1e-7 * dense[kk]


def test_lanczos_row_store_matches_a_dense_basis():
    """The chunked basis of the block Lanczos against one dense array, across chunk boundaries."""
    from torch_lbo.fem.lanczos import _Rows

    rng = np.random.default_rng(3)
    n, block = 37, 3
    store, dense = _Rows(n, 4 * block), np.zeros((0, n))
    for _ in range(9):  # 27 rows: two full chunks and a partial third
        x = rng.standard_normal((n, block))
        store.append(x)
        dense = np.vstack([dense, x.T])
    v, c = rng.standard_normal((n, 2)), rng.standard_normal((27, 2))
    for lo, hi in ((0, 27), (9, 15), (12, 24), (0, 3), (21, 27)):
        assert_allclose(store.dot(v, lo, hi), dense[lo:hi] @ v, rtol=1e-13, err_msg=f"dot {lo}:{hi}")
        assert_allclose(store.combine(c[lo:hi], lo, hi), dense[lo:hi].T @ c[lo:hi], rtol=1e-12, atol=1e-13)
    assert_allclose(store.stack(20), dense[:20], rtol=0)
    assert store.stack(0).shape == (0, n) and len(store.parts) == 3


def test_block_lanczos_misses_are_caught_by_the_certificate():
    """Eigenvalues of multiplicity 8 (eight copies of one graph Laplacian), more than the block of
    6 holds: whatever the block Lanczos returns, the inertia count makes the answer the dense one;
    and a wrong estimate of lambda_k (far too low, far too high) only costs time."""
    import scipy.sparse as sp

    path = sp.diags([-np.ones(59), np.r_[1.0, 2 * np.ones(58), 1.0], -np.ones(59)], [-1, 0, 1])
    a = sp.kron(sp.eye(8), path).tocsr()
    b = sp.kron(sp.eye(8), sp.diags(np.linspace(1.0, 2.0, 60))).tocsr()
    dense = eigh(a.toarray(), b.toarray(), eigvals_only=True)
    for estimate in (dense[56], 1e-3, 1e3):
        sol = smallest_eigenpairs(a, b, 56, lambda_k_estimate=estimate)
        assert sol.certified
        assert_allclose(sol.values, dense[:56], rtol=1e-8, atol=1e-10, err_msg=f"estimate {estimate}")


def test_cluster_gap_never_cuts_a_cluster():
    """``cluster_gap``: the first gap of 0.2 mean spacings from k on ends the basis (the sphere's
    l-clusters, split by the icosahedral mesh far less than that), on the ARPACK path (k < 50)
    and the block Lanczos one, through ``eigs`` too."""
    mesh, k, m, dense = _p2_pencil()
    area = float(m.sum())
    for kk, end in ((30, 36), (36, 36), (60, 64)):
        sol = smallest_eigenpairs(k, m, kk, coords=mesh.nodes, lambda_k_estimate=4 * np.pi * kk / area, cluster_gap=0.2)
        assert sol.values.size == end, (kk, sol.values.size)
        assert_allclose(sol.values, dense[:end], rtol=1e-8, atol=1e-8 * dense[end], err_msg=f"k={kk}")
    v, f = icosphere(2)
    assert eigs(v, f, k=60, cluster_gap=0.2).evals.shape == (64,)
    assert eigs(v, f, k=60).evals.shape == (60,)


# --- the high-order basis -------------------------------------------------------------------


def test_p2_basis_on_the_sphere():
    v, f = random_sphere(1200)
    basis = eigs(v, f, k=49)
    assert basis.element == "p2" and basis.certified
    evals, evecs = basis  # unpacks as before
    exact = sphere_spectrum(49)
    err = np.abs(evals.numpy()[1:] / exact[1:] - 1).max()
    assert err < 3e-3, err
    cot = eigs(CotanLaplacian(v, f), 49).evals.numpy()
    assert err < np.abs(cot[1:] / exact[1:] - 1).max() / 20, "P2 should be >20x more accurate than cotan"
    gram = evecs.T @ (basis.mass[:, None] * evecs)
    assert_allclose(gram.numpy(), np.eye(49), atol=1e-10, err_msg="M-orthonormal in basis.mass")
    assert_allclose(basis.mass.sum().item(), 4 * np.pi, rtol=1e-3)
    # each cluster l spans the degree-l spherical harmonics: project the linear ones (l = 1)
    x = torch.from_numpy(v)
    coef = evecs[:, :4].T @ (basis.mass[:, None] * x)
    residual = x - evecs[:, :4] @ coef
    assert (residual.norm(dim=0) / x.norm(dim=0)).max() < 2.5e-2  # O(h^2): 1.1e-3 rad at 10k (benchmark)


def test_p2_convergence_on_an_ellipsoid():
    """No closed form: the error against a finer P2 solve falls >= 8x per 4x vertices (measured
    17.1x from 642 to 2,562 vertices, 15.1x from 162 to 642)."""
    scale = np.array([1.5, 1.0, 0.6])
    vals = []
    for sub in (3, 4, 5):
        v, f = icosphere(sub)
        vals.append(eigs(v * scale, f, k=16).evals.numpy()[1:])
    ref = vals[-1]
    e1, e2 = (np.abs(x / ref - 1).max() for x in vals[:2])
    assert e1 / e2 >= 8, (e1, e2)
    assert e1 < 6e-4 and e2 < 3.5e-5, (e1, e2)  # measured 5.2e-4, 3.0e-5


def test_p2_neumann_on_a_hemisphere():
    """Neumann eigenvalues of the hemisphere: l(l+1) with multiplicity l + 1."""
    v, f = hemisphere()
    basis = eigs(v, f, k=10)
    exact = np.array([0, 2, 2, 6, 6, 6, 12, 12, 12, 12.0])
    assert_allclose(basis.evals.numpy(), exact, atol=3e-3 * 12)
    cot = eigs(CotanLaplacian(v, f), 10).evals.numpy()
    assert np.abs(basis.evals.numpy() - exact).max() < np.abs(cot - exact).max() / 5


def test_eigs_call_forms_and_errors():
    v, f = icosphere(2)
    m = trimesh.Trimesh(v, f, process=False)
    assert_allclose(eigs(m, k=5).evals.numpy(), eigs(v, f, k=5).evals.numpy())
    p1 = eigs(v, f, k=5, element="p1")
    assert p1.element == "operator"
    assert_allclose(p1.evals.numpy(), eigs(torch_lbo.diffusion_operator(v, f), 5).evals.numpy())
    op = torch_lbo.diffusion_operator(v, f)
    assert_allclose(eigs(op, k=5).evals.numpy(), eigs(op, 5).evals.numpy())
    with pytest.raises(TypeError, match="`k` is required"):
        eigs(v, f)
    with pytest.raises(ValueError, match="`element`"):
        eigs(v, f, k=3, element="p3")
    with pytest.raises(ValueError, match=r"`k` must be an integer in \[1, 161\]"):
        eigs(v, f, k=162)
    with pytest.raises(TypeError, match="symmetric operator"):
        eigs(torch_lbo.LocalizedLBO(v, f), 5)
    basis = eigs(v, f, k=5).to(torch.float32)
    assert basis.evecs.dtype == torch.float32 and basis.element == "p2"


def test_eigs_refuses_more_modes_than_the_vertices_carry():
    # a tube with two rings of vertices: its vertices cannot tell the high-order modes apart. At
    # k = 20 the Gram matrix still factored, and the basis came back with a Gram error of 1.0
    # (not orthonormal, silently); every such k must now raise, naming k and the vertex count
    m = trimesh.creation.cylinder(radius=0.05, height=2, sections=16)
    v, f = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    basis = eigs(v, f, k=4)
    gram = basis.evecs.T @ (basis.mass[:, None] * basis.evecs)
    assert_allclose(gram.numpy(), np.eye(4), atol=1e-8, err_msg="a k the vertices carry stays orthonormal")
    for k in (8, 20, 30):
        with pytest.raises(np.linalg.LinAlgError, match=rf"`k`={k} eigenvectors .* 34 vertices.*smaller k"):
            eigs(v, f, k=k)
    from torch_lbo.interop.diffusionnet import get_operators

    with pytest.raises(ValueError, match="`k_eig`=20 is more eigenvectors than this 34-vertex mesh"):
        get_operators(torch.as_tensor(v), torch.as_tensor(f), k_eig=20)


def test_eigenbasis_cache_and_dataset_precompute(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    from torch_lbo.cache import cached_eigenbasis, eigenbasis_path, load_eigenbasis
    from torch_lbo.datasets import precompute_eigenbases

    v, f = icosphere(2)
    basis = cached_eigenbasis(v, f, 6, cache_dir=tmp_path)
    path = eigenbasis_path(v, f, 6, tmp_path)
    assert path.is_file() and basis.element == "p2"
    again = load_eigenbasis(path)
    assert torch.equal(again.evecs, basis.evecs) and again.certified
    path.write_bytes(b"not a basis")
    with pytest.raises(ValueError, match="not an eigenbasis file"):
        load_eigenbasis(path)
    assert torch.equal(cached_eigenbasis(v, f, 6, cache_dir=tmp_path).evals, basis.evals)  # rewritten
    v2, f2 = random_sphere(200)
    with ThreadPoolExecutor(2) as pool:
        paths = precompute_eigenbases([(v, f), (v2, f2)], tmp_path, 6, executor=pool, progress=False)
    assert paths[0] == path and load_eigenbasis(paths[1]).evecs.shape == (len(v2), 6)


def test_cached_p2_results_are_keyed_by_the_edge_nodes(tmp_path, monkeypatch):
    """A basis or DiffusionNet tuple cached with other edge nodes (an older default) is not read
    back: the nodes' revision is part of both keys; the linear element's key does not carry it."""
    import torch_lbo.cache as cache
    from torch_lbo.interop import diffusionnet

    v, f = icosphere(2)
    p2, p1 = cache.eigenbasis_path(v, f, 6, tmp_path), cache.eigenbasis_path(v, f, 6, tmp_path, "p1")
    diffusionnet.get_operators(v, f, k_eig=6, cache_dir=tmp_path)
    tuples = set(tmp_path.glob("diffusionnet-*.pt"))
    monkeypatch.setattr(cache, "NODES_REVISION", cache.NODES_REVISION + 1)
    monkeypatch.setattr(diffusionnet, "NODES_REVISION", diffusionnet.NODES_REVISION + 1)
    assert cache.eigenbasis_path(v, f, 6, tmp_path) != p2
    assert cache.eigenbasis_path(v, f, 6, tmp_path, "p1") == p1
    diffusionnet.get_operators(v, f, k_eig=6, cache_dir=tmp_path)
    assert len(set(tmp_path.glob("diffusionnet-*.pt")) - tuples) == 1, "built again under a new key"


def test_boundary_edge_nodes_lie_on_the_rim():
    """On a cap z > 0.3 the rim is a small circle: its edge nodes follow it (O(h^4)), not the lift."""
    rng = np.random.default_rng(0)
    p = rng.normal(size=(4000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    p = p[p[:, 2] > 0.32][:800]
    a = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    rho = np.sqrt(1 - 0.3**2)
    pts = np.concatenate([p, np.c_[rho * np.cos(a), rho * np.sin(a), np.full(40, 0.3)]])
    h = trimesh.convex.convex_hull(pts)
    v, f = np.asarray(h.vertices), np.asarray(h.faces, dtype=np.int64)
    f = f[~(np.abs(v[f][..., 2] - 0.3) < 1e-12).all(1)]
    nodes = edge_nodes(v, f)
    on_rim = (np.abs(v[nodes.edges][..., 2] - 0.3) < 1e-12).all(1)
    rim = nodes.points[on_rim]
    off = np.abs(np.hypot(rim[:, 0], rim[:, 1]) - rho) + np.abs(rim[:, 2] - 0.3)
    chord = 0.5 * (v[nodes.edges[on_rim, 0]] + v[nodes.edges[on_rim, 1]])
    chord_off = np.abs(np.hypot(chord[:, 0], chord[:, 1]) - rho)
    assert off.max() < 1e-2 * chord_off.max(), (off.max(), chord_off.max())  # 4.6e-3 measured


def test_compact_operator_takes_zero_area_faces_the_others_refuse():
    v, f = icosphere(2)
    a, b = f[0, 0], f[0, 1]
    v = np.vstack([v, 0.5 * (v[a] + v[b])])  # a collinear triangle (a, mid, b) hanging on edge (a, b)
    f = np.vstack([f, [a, len(v) - 1, b]])
    with pytest.raises(ValueError, match="zero-area"):
        torch_lbo.LocalizedLBO(v, f)
    op = torch_lbo.diffusion_operator(v, f)
    assert (op.M > 0).all() and torch.isfinite(op.W.to_dense()).all()
    lam = eigh(-op.W.to_dense().numpy(), np.diag(op.M.numpy()), eigvals_only=True)
    assert lam.min() >= -1e-10 * lam.max()
    assert eigs(op, 10).certified


def test_eigenbasis_repr_is_short():
    v, f = icosphere(2)
    text = repr(eigs(v, f, k=4))
    assert text.startswith("Eigenbasis(k=4, vertices=162") and "element='p2'" in text and "certified=True" in text
    assert len(text) < 200
