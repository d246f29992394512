import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import LocalizedLBO
from torch_lbo.nn import DiffusionBlock, LaplacianDiffusion, pack_features, pack_operators, unpack_features
from torch_lbo.regularizers import dirichlet_energy
from torch_lbo.spectral import eigs


@pytest.fixture(scope="module")
def two_meshes():
    a = trimesh.creation.icosphere(subdivisions=2)
    b = trimesh.creation.torus(major_radius=1.0, minor_radius=0.4, major_sections=16, minor_sections=8)
    return [(np.asarray(m.vertices), np.asarray(m.faces)) for m in (a, b)]


def test_packed_operator_equals_the_blocks(two_meshes):
    ops = [LocalizedLBO(v, f, method="eq14") for v, f in two_meshes]
    packed = pack_operators(ops)
    feats = [torch.randn(len(v), 4, dtype=torch.float64) for v, _ in two_meshes]
    x, offsets = pack_features(feats)
    assert x.shape[0] == sum(len(v) for v, _ in two_meshes) and offsets.tolist()[0] == 0
    out = unpack_features(packed(x), packed.row_offsets)
    for op, f, o in zip(ops, feats, out, strict=True):
        assert torch.allclose(o, op(f), rtol=1e-12, atol=1e-12)
    # a loss over the packed batch is the sum of the per-mesh losses
    e = dirichlet_energy(x, packed)
    assert torch.allclose(e, sum(dirichlet_energy(f, op) for f, op in zip(feats, ops, strict=True)))
    with pytest.raises(ValueError, match="`operators` is empty"):
        pack_operators([])


def test_diffusion_layer_explicit_and_spectral(two_meshes):
    v, f = two_meshes[0]
    op = LocalizedLBO(v, f, method="eq14-symmetric")
    basis = eigs(op, 20)
    layer = LaplacianDiffusion(3, init_time=0.01)
    assert torch.allclose(layer.time, torch.full((3,), 0.01))
    x = torch.randn(2, len(v), 3, dtype=torch.float64)
    explicit = layer(x, operator=op)
    spectral = layer(x, basis=basis)
    assert explicit.shape == spectral.shape == x.shape
    # both smooth: less Dirichlet energy than the input
    for y in (explicit, spectral):
        assert (dirichlet_energy(y, op, reduction="none") < dirichlet_energy(x, op, reduction="none")).all()
    explicit.sum().backward()
    assert layer.raw_time.grad is not None and torch.isfinite(layer.raw_time.grad).all()
    with pytest.raises(ValueError, match="pass an `operator`"):
        layer(x)


def test_diffusion_block_trains(two_meshes):
    torch.manual_seed(0)
    v, f = two_meshes[0]
    op = LocalizedLBO(v, f, method="eq14")
    block = DiffusionBlock(4, hidden=16).double()
    x = torch.randn(len(v), 4, dtype=torch.float64)
    target = torch.as_tensor(v[:, :1].repeat(4, 1))  # a smooth field to regress
    opt = torch.optim.Adam(block.parameters(), lr=1e-2)
    first = None
    for _ in range(60):
        opt.zero_grad()
        loss = ((block(x, operator=op) - target) ** 2).mean()
        loss.backward()
        opt.step()
        first = loss.item() if first is None else first
    assert loss.item() < 0.5 * first


def test_torch_compile_path(two_meshes):
    v, f = two_meshes[0]
    op = LocalizedLBO(v, f, method="eq14").compile_ready()
    x = torch.randn(len(v), 3, dtype=torch.float64, requires_grad=True)
    ref = op(x)
    compiled = torch.compile(op, backend="aot_eager", fullgraph=True)
    out = compiled(x)
    assert torch.allclose(out, ref, rtol=1e-12, atol=1e-12)
    out.sum().backward()
    g = torch.autograd.grad(ref.sum(), x)[0]
    assert torch.allclose(x.grad, g, rtol=1e-12, atol=1e-12)
    with pytest.raises(Exception, match="compile_ready"):
        torch.compile(LocalizedLBO(v, f, method="eq14"), backend="aot_eager", fullgraph=True)(x)
