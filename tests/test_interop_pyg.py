"""torch_lbo.interop.pyg: the transform in a dataset's pre_transform, PyG's batching of its keys, and the
batched applies against every graph's own operator and basis (the ``pyg`` extra)."""

import numpy as np
import pytest
import scipy.sparse as sp
import torch
import trimesh

pytest.importorskip("torch_geometric")

from torch_geometric.data import Data, InMemoryDataset  # noqa: E402
from torch_geometric.loader import DataLoader  # noqa: E402
from torch_geometric.transforms import Compose  # noqa: E402

from torch_lbo import LocalizedLBO, TangentGradient, diffusion_operator  # noqa: E402
from torch_lbo.interop.pyg import (  # noqa: E402
    BatchDiffusion,
    LaplacianTransform,
    _add_sparse,
    apply_operator,
    batch_operator,
    from_basis,
    heat_diffusion,
    to_basis,
)
from torch_lbo.nn import LaplacianDiffusion  # noqa: E402
from torch_lbo.spectral import Eigenbasis  # noqa: E402
from torch_lbo.spectral import heat_diffusion as mesh_heat_diffusion  # noqa: E402
from torch_lbo.storage.operator import SparseOperator  # noqa: E402

K = 8


def meshes():
    """Four small closed meshes of three sizes: a sphere, an ellipsoid, a perturbed sphere, a torus."""
    rng = np.random.default_rng(0)
    sphere = trimesh.creation.icosphere(subdivisions=1)
    ellipsoid = trimesh.creation.icosphere(subdivisions=2)
    ellipsoid.vertices = ellipsoid.vertices * [1.0, 0.7, 0.5]
    bumpy = trimesh.creation.icosphere(subdivisions=2)
    bumpy.vertices = bumpy.vertices * (1 + 0.05 * rng.uniform(-1, 1, (len(bumpy.vertices), 1)))
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.4, major_sections=16, minor_sections=8)
    return [(np.asarray(m.vertices), np.asarray(m.faces)) for m in (sphere, ellipsoid, bumpy, torus)]


def to_data(v, f, dtype=torch.float64):
    return Data(pos=torch.as_tensor(v, dtype=dtype), face=torch.as_tensor(f.T.copy(), dtype=torch.long))


class MeshDataset(InMemoryDataset):
    """A dataset made in code: the meshes above as Data(pos, face), processed once by pre_transform."""

    def __init__(self, root, pre_transform=None):
        super().__init__(str(root), pre_transform=pre_transform, log=False)
        self.load(self.processed_paths[0])

    @property
    def raw_file_names(self):
        return []

    @property
    def processed_file_names(self):
        return ["meshes.pt"]

    def process(self):
        data_list = [to_data(v, f) for v, f in meshes()]
        if self.pre_transform is not None:
            data_list = [self.pre_transform(d) for d in data_list]
        self.save(data_list, self.processed_paths[0])


def pre_transform():
    # the diffusion operator and the P2 basis, plus the pointwise "fit" operator under its own keys
    return Compose(
        [LaplacianTransform(k_eig=K), LaplacianTransform("fit", k_eig=0, name="fit", order=2, gradient=False)]
    )


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return MeshDataset(tmp_path_factory.mktemp("pyg"), pre_transform())


def dense(data, name):
    n = data.num_nodes
    i, j = data[f"{name}_index"]
    return torch.zeros(n, n, dtype=torch.float64).index_put_((i, j), data[f"{name}_weight"], accumulate=True)


def test_pre_transform_stores_each_meshs_own_operator_and_basis(dataset, tmp_path):
    assert len(dataset) == 4
    for (v, f), data in zip(meshes(), dataset, strict=True):
        n = len(v)
        assert data.num_nodes == n and data.face.shape == (3, len(f))
        assert data.lbo_index.dtype == torch.long and data.lbo_index.shape[0] == 2
        assert data.evals.shape == (1, K) and data.evecs.shape == (n, K) and data.basis_mass.shape == (n,)
        assert data.lbo_mass.shape == (n,) and data.fit_mass.shape == (n,)
        for name, op in (("lbo", diffusion_operator(v, f)), ("fit", LocalizedLBO(v, f, order=2))):
            np.testing.assert_allclose(
                dense(data, name).numpy(), op.matrix.to_dense().numpy(), rtol=0, atol=1e-12, err_msg=name
            )
            assert data[f"{name}_bounded"].tolist() == [op.spectrum_bounded], name
        np.testing.assert_allclose(data.lbo_mass.numpy(), diffusion_operator(v, f).mass.numpy(), rtol=1e-14)
    # a second dataset on the same root reads the processed file (the transform is not run again)
    again = MeshDataset(dataset.root, pre_transform())
    assert torch.equal(again[3].evecs, dataset[3].evecs)


def test_pyg_batches_the_keys_by_name(dataset):
    """What the transform relies on: 'index' keys offset by num_nodes along their last dim, others cat on dim 0."""
    d = dataset[0]
    assert d.__cat_dim__("lbo_index", d.lbo_index) == -1 and d.__inc__("lbo_index", d.lbo_index) == d.num_nodes
    for key in ("lbo_weight", "lbo_mass", "lbo_bounded", "evals", "evecs", "basis_mass"):
        assert d.__cat_dim__(key, d[key]) == 0 and d.__inc__(key, d[key]) == 0, key
    batch = next(iter(DataLoader(dataset, batch_size=3)))
    parts = [dataset[i] for i in range(3)]
    assert batch.num_graphs == 3 and batch.ptr.tolist() == [0, *np.cumsum([p.num_nodes for p in parts]).tolist()]
    for key in ("lbo_index", "fit_index", "face"):
        expected = torch.cat([p[key] + off for p, off in zip(parts, batch.ptr[:-1].tolist(), strict=True)], dim=1)
        assert torch.equal(batch[key], expected), key
    assert batch.evals.shape == (3, K) and torch.equal(batch.evals, torch.cat([p.evals for p in parts]))
    assert batch.evecs.shape == (batch.num_nodes, K)
    assert torch.equal(batch.lbo_weight, torch.cat([p.lbo_weight for p in parts]))
    assert batch.lbo_bounded.tolist() == [True] * 3 and batch.fit_bounded.shape == (3,)


@pytest.mark.parametrize("name", ["lbo", "fit"])
def test_batched_apply_equals_each_graphs_own_apply_and_gradient(dataset, name):
    gen = torch.Generator().manual_seed(1)
    for batch in DataLoader(dataset, batch_size=3):
        x = torch.randn(batch.num_nodes, 4, dtype=torch.float64, generator=gen, requires_grad=True)
        y = apply_operator(batch, x, name)
        weight = torch.randn(y.shape, dtype=torch.float64, generator=gen)
        ((y**2) * weight).sum().backward()
        sizes = batch.ptr.diff().tolist()
        pieces = zip(batch.to_data_list(), x.detach().split(sizes), y.split(sizes), weight.split(sizes), strict=True)
        for i, (data, xi, yi, wi) in enumerate(pieces):
            xi = xi.clone().requires_grad_()
            ref = apply_operator(data, xi, name)
            np.testing.assert_allclose(yi.detach(), ref.detach(), rtol=0, atol=1e-12, err_msg=f"{name} graph {i}")
            ((ref**2) * wi).sum().backward()
            np.testing.assert_allclose(
                x.grad.split(sizes)[i], xi.grad, rtol=0, atol=1e-12, err_msg=f"{name} gradient, graph {i}"
            )
    one = dataset[1]
    np.testing.assert_allclose(
        apply_operator(one, one.pos[:, 0]), apply_operator(one, one.pos)[:, 0], rtol=0, atol=1e-14
    )


def test_spectral_batch_ops_equal_each_graphs_basis(dataset):
    batch = next(iter(DataLoader(dataset, batch_size=4)))
    x = torch.randn(batch.num_nodes, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    coef = to_basis(batch, x)
    assert coef.shape == (4, K, 3) and to_basis(batch, x[:, 0]).shape == (4, K)
    back = from_basis(batch, coef)
    times = torch.tensor([0.01, 0.1, 1.0], dtype=torch.float64)
    heat = heat_diffusion(batch, x, times)
    sizes = batch.ptr.diff().tolist()
    for i, (data, xi) in enumerate(zip(batch.to_data_list(), x.split(sizes), strict=True)):
        e, m = data.evecs, data.basis_mass
        gram = e.T @ (m[:, None] * e)
        np.testing.assert_allclose(gram, torch.eye(K, dtype=torch.float64), atol=1e-9, err_msg=f"graph {i}")
        np.testing.assert_allclose(coef[i], e.T @ (m[:, None] * xi), rtol=0, atol=1e-12, err_msg=f"graph {i}")
        np.testing.assert_allclose(back.split(sizes)[i], e @ coef[i], rtol=0, atol=1e-12, err_msg=f"graph {i}")
        ref = mesh_heat_diffusion(xi, data.evals[0], e, m, times)
        np.testing.assert_allclose(heat.split(sizes)[i], ref, rtol=0, atol=1e-12, err_msg=f"heat, graph {i}")
    np.testing.assert_allclose(to_basis(batch, from_basis(batch, coef)), coef, rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match=r"`coef` must have shape \(B, k\) or \(B, k, C\) with B=4, k=8"):
        from_basis(batch, coef[:2])


def test_fit_laplacian_of_the_coordinates_on_the_unit_sphere_is_minus_two_x():
    m = trimesh.creation.icosphere(subdivisions=3)
    data = LaplacianTransform("fit", k_eig=0)(to_data(m.vertices, m.faces))
    lx = apply_operator(data, data.pos)
    np.testing.assert_allclose(lx.norm(dim=1), 2.0, atol=2e-3, err_msg="|L x| = |2 H n| = 2 on the unit sphere")
    np.testing.assert_allclose(lx, -2.0 * data.pos, atol=3e-3, err_msg="L x = 2 H n = -2 x")


def test_dtype_follows_pos_unless_given_and_the_basis_cache(tmp_path):
    v, f = meshes()[0]
    single = LaplacianTransform(k_eig=4)(to_data(v, f, torch.float32))
    assert single.lbo_weight.dtype == single.evecs.dtype == single.evals.dtype == torch.float32
    assert single.lbo_index.dtype == torch.long and single.pos.dtype == torch.float32
    double = LaplacianTransform(k_eig=4, dtype=torch.float64, cache_dir=tmp_path)(to_data(v, f, torch.float32))
    assert double.evecs.dtype == double.lbo_mass.dtype == torch.float64
    assert len(list(tmp_path.glob("basis-*.pt"))) == 1
    cached = LaplacianTransform(k_eig=4, dtype=torch.float64, cache_dir=tmp_path)(to_data(v, f, torch.float32))
    assert torch.equal(cached.evecs, double.evecs)
    assert "k_eig=4" in repr(LaplacianTransform(k_eig=4)) and "order=2" in repr(LaplacianTransform("fit", order=2))


def test_batch_operator_and_the_diffusion_layer(dataset):
    batch = next(iter(DataLoader(dataset, batch_size=4)))
    op = batch_operator(batch)
    assert op.shape == (batch.num_nodes, batch.num_nodes) and op.spectrum_bounded and op.mass.shape == (op.shape[0],)
    x = torch.randn(batch.num_nodes, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    np.testing.assert_allclose(op(x), apply_operator(batch, x), rtol=0, atol=1e-12)
    # the torus's intrinsic Delaunay matrix has a weight that rounds to -5e-15: the flag, not the values, decides
    assert not SparseOperator.spectrum_bounded.fget(batch_operator(batch.get_example(3)))
    sphere = batch.get_example(0)
    del sphere.lbo_bounded  # without the flag, the values decide
    assert batch_operator(sphere).spectrum_bounded
    m = trimesh.creation.icosphere(subdivisions=3)  # fine enough for order 4 everywhere: weights of both signs
    fit = LaplacianTransform("fit", k_eig=0)(to_data(m.vertices, m.faces))
    assert fit.lbo_bounded.tolist() == [False]
    with pytest.raises(ValueError, match="diffusion_operator"):
        LaplacianDiffusion(3)(fit.pos, operator=batch_operator(fit))
    sizes = batch.ptr.diff().tolist()
    for spectral in (True, False):
        # a time under every graph's stable step: the explicit path is then one step on each graph
        layer = BatchDiffusion(2, init_time=1e-4, spectral=spectral).double()
        y = layer(x, batch)
        for i, (data, xi) in enumerate(zip(batch.to_data_list(), x.split(sizes), strict=True)):
            if spectral:
                basis = Eigenbasis(data.evals[0], data.evecs, data.basis_mass, data.evals[0])
                ref = layer.diffusion(xi, basis=basis)
            else:
                ref = layer.diffusion(xi, operator=batch_operator(data))
            np.testing.assert_allclose(y.split(sizes)[i].detach(), ref.detach(), rtol=0, atol=1e-12, err_msg=str(i))
        y.sum().backward()
        assert layer.diffusion.raw_time.grad is not None


def test_a_vector_valued_operator_is_one_more_index_weight_pair(dataset):
    """The hook for the gradient: c (V, V) matrices on their union pattern, applied as (N, c, C)."""
    data = dataset[0].clone()
    n = data.num_nodes
    a = sp.random(n, n, density=0.1, random_state=1, format="csr")
    b = sp.random(n, n, density=0.1, random_state=2, format="csr")
    _add_sparse(data, "grad", [a, b], torch.float64)
    assert data.grad_weight.shape == (data.grad_index.shape[1], 2)
    x = torch.randn(n, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    out = apply_operator(data, x, "grad")
    assert out.shape == (n, 2, 3)
    for c, m in enumerate((a, b)):
        np.testing.assert_allclose(out[:, c], m @ x.numpy(), rtol=0, atol=1e-12, err_msg=f"component {c}")
    batch = next(iter(DataLoader([data, data], batch_size=2)))
    np.testing.assert_allclose(apply_operator(batch, torch.cat([x, x]), "grad"), torch.cat([out, out]), atol=1e-12)


def test_clear_errors_on_bad_input():
    v, f = meshes()[0]
    transform = LaplacianTransform(k_eig=4)
    with pytest.raises(ValueError, match=r"needs `data.face`, the \(3, F\) triangles"):
        transform(Data(pos=torch.as_tensor(v)))
    with pytest.raises(
        ValueError, match=r"shape \(3, F\).*got \(80, 3\), which is \(F, 3\).*face.t\(\).contiguous\(\)"
    ):
        transform(Data(pos=torch.as_tensor(v), face=torch.as_tensor(f)))
    with pytest.raises(ValueError, match=r"needs `data.pos`"):
        transform(Data(face=torch.as_tensor(f.T.copy())))
    with pytest.raises(ValueError, match=r"`data.pos` must be a \(V, 3\) floating tensor"):
        transform(Data(pos=torch.as_tensor(v[:, :2]), face=torch.as_tensor(f.T.copy())))
    with pytest.raises(TypeError, match="integer tensor"):
        transform(Data(pos=torch.as_tensor(v), face=torch.as_tensor(f.T.copy()).double()))
    with pytest.raises(ValueError, match=r"`k_eig` must be an integer >= 0"):
        LaplacianTransform(k_eig=-1)
    with pytest.raises(ValueError, match="`name` must be an identifier without 'index'"):
        LaplacianTransform(name="lbo_index")
    with pytest.raises(ValueError, match="`rows=` is not an option"):
        LaplacianTransform(rows=[0, 1])
    with pytest.raises(ValueError, match="method"):
        LaplacianTransform("no-such-method")
    bare = to_data(v, f)
    with pytest.raises(ValueError, match=r"no `lbo_index`: apply torch_lbo.interop.pyg.LaplacianTransform"):
        apply_operator(bare, bare.pos)
    done = LaplacianTransform(k_eig=0)(bare)
    with pytest.raises(ValueError, match=r"no `evecs`: apply .*LaplacianTransform \(k_eig > 0\)"):
        to_basis(done, done.pos)
    with pytest.raises(ValueError, match=r"\(N,\) or \(N, C\) with N=42"):
        apply_operator(done, done.pos[:10])


def test_the_batched_gradient_equals_each_graphs_tangent_gradient(dataset):
    batch = next(iter(DataLoader(dataset, batch_size=4)))
    x = torch.randn(batch.num_nodes, 2, dtype=torch.float64, requires_grad=True)
    got = apply_operator(batch, x, "grad")
    assert got.shape == (batch.num_nodes, 3, 2)
    assert batch.surface_normal.shape == (batch.num_nodes, 3)
    for g, (v, f) in enumerate(meshes()):
        lo, hi = int(batch.ptr[g]), int(batch.ptr[g + 1])
        own = TangentGradient(v, f).ambient(x[lo:hi].detach())  # (V, C, 3)
        np.testing.assert_allclose(
            got[lo:hi].detach().numpy(), own.permute(0, 2, 1).numpy(), atol=1e-12, err_msg=f"graph {g}"
        )
    got.square().sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all()
    # tangent: no component along the fitted normal
    normal_part = torch.einsum("nd,ndc->nc", batch.surface_normal, got.detach())
    assert normal_part.abs().max() < 1e-10 * got.abs().max()
