"""The module's contract: shapes, dtypes, devices, autograd, buffers, units, properties."""

import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import LocalizedLBO, localized_lbo, mean_curvature, mean_curvature_normal
from torch_lbo.experiments import regular_grid


@pytest.fixture(scope="module")
def op_and_mesh(small_sphere):
    v, f = small_sphere
    return LocalizedLBO(v, f, method="eq14"), v, f


def test_matrix_is_coalesced_coo_built_from_csr_buffers(op_and_mesh):
    op, v, _ = op_and_mesh
    assert op.matrix.layout == torch.sparse_coo
    assert op.matrix.is_coalesced()
    assert op.matrix.shape == (len(v), len(v))
    for name in ("crow_indices", "col_indices", "values"):
        assert name in dict(op.named_buffers()) and name in op.state_dict()
    # at rest: int32 indices and float64 values, 12 bytes per entry
    assert op.col_indices.dtype == torch.int32 and op.crow_indices.dtype == torch.int32
    assert op.values.dtype == torch.float64 and op.values.numel() == op.nnz
    # the COO view, the CSR view and a scipy CSR of the buffers are the same matrix
    import scipy.sparse as sp

    ref = sp.csr_matrix((op.values.numpy(), op.col_indices.numpy(), op.crow_indices.numpy()), shape=op.shape)
    assert np.array_equal(op.matrix.to_dense().numpy(), ref.toarray())
    assert torch.equal(op.csr.to_dense(), op.matrix.to_dense())
    assert op.csr.values().data_ptr() == op.values.data_ptr()  # a view, not a copy
    assert op.t.shape == (len(v),) and op.r.shape == (len(v),)
    assert torch.all(op.t > 0) and torch.all(op.r > 0)


def test_row_sums_are_zero_and_signs(op_and_mesh):
    op, _, _ = op_and_mesh
    dense = op.matrix.to_dense()
    scale = dense.diagonal().abs().max()
    assert torch.all(dense.sum(1).abs() <= 1e-12 * scale)
    off = dense - torch.diag(dense.diagonal())
    assert torch.all(off >= 0) and torch.all(dense.diagonal() < 0)


def test_constants_map_to_zero_and_linear_functions_on_a_plane(op_and_mesh):
    op, v, _ = op_and_mesh
    assert op(torch.ones(len(v), dtype=torch.float64)).abs().max() < 1e-10
    uv, faces = regular_grid(40, -1.0, 1.0)
    plane = np.column_stack([uv, np.zeros(len(uv))])
    inner = np.flatnonzero((np.abs(uv) < 0.5).all(1))  # balls do not reach the boundary
    pop = LocalizedLBO(plane, faces, preset="regular", scale=1.0, rows=inner, method="eq14")
    assert pop.r.max() < 0.5
    f = torch.as_tensor(plane[:, 0] * 3.0 - plane[:, 1] + 2.0)
    out = pop(f)
    assert out.abs().max() < 1e-9 * pop.matrix.values().abs().max()
    # while a quadratic gets its Laplacian: Delta (u^2 + v^2) = 4
    q = torch.as_tensor((uv**2).sum(1))
    assert (pop(q) - 4.0).abs().max() < 0.05


@pytest.mark.parametrize("shape", [(None,), (None, 4), (2, None, 3)])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_shapes_and_dtypes(op_and_mesh, shape, dtype):
    op, v, _ = op_and_mesh
    n = len(v)
    full = tuple(n if s is None else s for s in shape)
    f = torch.randn(full, dtype=torch.float64)
    out = op(f.to(dtype))
    assert out.shape == full and out.dtype == dtype
    dense = op.matrix.to_dense()
    if f.dim() == 1 or f.dim() == 2:
        ref = dense @ f
    else:
        ref = torch.einsum("rv,bvc->brc", dense, f)
    tol = 1e-10 if dtype == torch.float64 else 1e-4
    assert torch.allclose(out.double(), ref, rtol=tol, atol=tol * ref.abs().max())


def test_rows_shape_in_place_of_v(small_sphere):
    v, f = small_sphere
    op = LocalizedLBO(v, f, rows=[0, 5, 7], method="eq14")
    assert op.shape == (3, len(v))
    assert op(torch.randn(2, len(v), 3, dtype=torch.float64)).shape == (2, 3, 3)
    assert mean_curvature(v, f, rows=[0, 5, 7]).shape == (3,)
    assert mean_curvature_normal(v, f, operator=op).shape == (3, 3)


def test_gradcheck(small_sphere):
    v, f = small_sphere
    op = LocalizedLBO(v, f, rows=np.arange(0, len(v), 7), method="eq14")
    x = torch.randn(2, len(v), 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(op, (x,))
    y = torch.randn(len(v), dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(op, (y,))


def test_to_dtype_and_state_dict(op_and_mesh):
    op, v, f = op_and_mesh
    op32 = LocalizedLBO(v, f, dtype=torch.float32, method="eq14")
    assert op32.matrix.dtype == torch.float32
    f64 = torch.randn(len(v), 3, dtype=torch.float64)
    assert torch.allclose(op32(f64), op(f64), rtol=1e-5, atol=1e-5)
    op32.double()
    assert op32.matrix.dtype == torch.float64
    state = op.state_dict()
    assert torch.equal(state["values"], op.values) and torch.equal(state["col_indices"], op.col_indices)
    assert torch.equal(localized_lbo(v, f, method="eq14").to_dense(), op.matrix.to_dense())


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda(op_and_mesh):
    op, v, _ = op_and_mesh
    f = torch.randn(2, len(v), 3, dtype=torch.float32, device="cuda", requires_grad=True)
    out = op(f)
    assert out.device.type == "cuda" and out.dtype == torch.float32
    out.square().sum().backward()
    ref = op(f.detach().cpu().double())
    assert torch.allclose(out.detach().cpu().double(), ref, rtol=1e-4, atol=1e-4)
    opc = op.to("cuda")
    assert opc.matrix.device.type == "cuda"
    op.to("cpu")


@pytest.mark.parametrize("preset", ["unstructured", "regular"])
def test_auto_scale_makes_lx_scale_covariant(preset):
    m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    v = np.asarray(m.vertices) * np.array([1.0, 0.8, 1.3])  # an ellipsoid: not a symmetric case
    base = mean_curvature_normal(v, m.faces, method="eq14", preset=preset).numpy()
    for s in (1e-3, 7.0, 2500.0):
        scaled = mean_curvature_normal(v * s, m.faces, method="eq14", preset=preset).numpy()
        np.testing.assert_allclose(scaled * s, base, rtol=1e-9, atol=1e-12 * np.abs(base).max())
    # translation does not change the operator either (T of eq. (22) is measured from the centroid)
    moved = mean_curvature_normal(v + np.array([10.0, -3.0, 5.0]), m.faces, method="eq14", preset=preset).numpy()
    np.testing.assert_allclose(moved, base, rtol=1e-9, atol=1e-12 * np.abs(base).max())


def test_paper_units_are_not_scale_covariant():
    # scale=1.0 keeps the paper's units: a sphere in "millimetres" gets a kernel inside one ring.
    m = trimesh.creation.icosphere(subdivisions=3, radius=2000.0)
    h = mean_curvature(m.vertices, m.faces, method="eq14", scale=1.0, rows=[0, 1, 2]).numpy()
    assert np.all(np.abs(h * 2000.0 - 1) > 0.5)


def test_given_t_and_r(small_sphere):
    v, f = small_sphere
    op = LocalizedLBO(v, f, t=0.01, r=0.3, method="eq14")
    assert torch.allclose(op.t, torch.full((len(v),), 0.01, dtype=torch.float64))
    assert torch.allclose(op.r, torch.full((len(v),), 0.3, dtype=torch.float64))
    per_vertex = np.linspace(0.005, 0.02, len(v))
    op2 = LocalizedLBO(v, f, t=per_vertex, method="eq14")
    assert np.allclose(op2.t.numpy(), per_vertex)
    op3 = LocalizedLBO(v, f, beta=0.0568, gamma=0.9215, method="eq14")
    assert torch.equal(op3.matrix.to_dense(), LocalizedLBO(v, f, method="eq14").matrix.to_dense())
    # a wider kernel sees more of the sphere
    assert (
        LocalizedLBO(v, f, t=0.02, method="eq14").ball_sizes.mean()
        > LocalizedLBO(v, f, t=0.005, method="eq14").ball_sizes.mean()
    )


def test_backends_agree_roughly_on_a_sphere(small_sphere):
    v, f = small_sphere
    ex = mean_curvature(v, f, method="eq14", geodesic="exact").numpy()
    eu = mean_curvature(v, f, method="eq14", geodesic="euclidean").numpy()
    he = mean_curvature(v, f, method="eq14", geodesic="heat").numpy()
    assert np.abs(ex - 1).max() < 0.05
    assert np.abs(eu - 1).max() < 0.1
    # the heat method's distances are short near the source: its operator overshoots (documented)
    assert np.abs(he - 1).max() > 5 * np.abs(ex - 1).max()
    assert not np.allclose(ex, eu)


def test_components_never_mix():
    a = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    b = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    b.apply_translation([2.05, 0, 0])  # 0.05 apart: inside each other's Euclidean balls
    v = np.vstack([a.vertices, b.vertices])
    f = np.vstack([a.faces, b.faces + len(a.vertices)])
    n = len(a.vertices)
    for backend in ("exact", "heat", "euclidean"):
        m = LocalizedLBO(v, f, geodesic=backend, method="eq14").matrix.coalesce()
        i, j = m.indices()
        assert torch.all((i < n) == (j < n)), backend


@pytest.mark.parametrize("backend", ["exact", "heat", "euclidean"])
def test_bitwise_identical_for_any_number_of_workers(backend):
    m = trimesh.creation.icosphere(subdivisions=3)  # 642 rows: above the parallel threshold
    ops = [LocalizedLBO(m.vertices, m.faces, geodesic=backend, workers=w, method="eq14") for w in (1, 2, 3)]
    for op in ops[1:]:
        assert torch.equal(op.matrix.indices(), ops[0].matrix.indices())
        assert torch.equal(op.matrix.values(), ops[0].matrix.values())
    with pytest.raises(ValueError, match="`workers` must be an integer >= 1"):
        LocalizedLBO(m.vertices, m.faces, workers=0, method="eq14")


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32, torch.float16, torch.bfloat16])
@pytest.mark.parametrize("shape", [(0, None, 3), (2, None, 0), (0, None, 0), (None, 0)])
def test_empty_batches_and_channels(op_and_mesh, shape, dtype):
    """Like torch's own ops: an empty (0, V, C) batch or (V, 0) channels give an empty result and a backward."""
    op, v, _ = op_and_mesh
    full = tuple(len(v) if s is None else s for s in shape)
    f = torch.ones(full, dtype=dtype, requires_grad=True)
    out = op(f)
    assert out.shape == full and out.dtype == dtype
    out.sum().backward()
    assert f.grad.shape == full and f.grad.dtype == dtype
    # a non-empty apply through the same cached pair still gives the operator's values
    ones = torch.ones(len(v), 2, dtype=torch.float64)
    assert op(ones).abs().max() < 1e-10  # zero row sums: L 1 = 0


def test_empty_batch_on_the_compile_path(op_and_mesh):
    op, v, _ = op_and_mesh
    ready = LocalizedLBO.from_state_dict(op.state_dict()).compile_ready()
    x = torch.randn(len(v), 0, dtype=torch.float64, requires_grad=True)
    out = ready._gather_apply(x)
    assert out.shape == (len(v), 0)
    out.sum().backward()
    assert x.grad.shape == (len(v), 0)
