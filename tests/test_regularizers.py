import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import LocalizedLBO
from torch_lbo.baselines import CotanLaplacian
from torch_lbo.regularizers import dirichlet_energy, laplacian_energy


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=4)
    return m, LocalizedLBO(m.vertices, m.faces, method="eq14")


def test_dirichlet_energy_of_spherical_harmonics(sphere):
    m, op = sphere
    z = torch.as_tensor(m.vertices[:, 2].copy())  # l = 1: int |grad z|^2 = 2 * int z^2 = 2 * 4pi/3
    e = dirichlet_energy(z, op)
    assert abs(e.item() / (8 * np.pi / 3) - 1) < 0.03
    assert dirichlet_energy(torch.ones_like(z), op).abs() < 1e-10
    cot = CotanLaplacian(m.vertices, m.faces)
    assert abs(dirichlet_energy(z, cot).item() / (8 * np.pi / 3) - 1) < 0.01
    # (Delta z)^2 = 4 z^2 -> 4 * 4pi/3
    assert abs(laplacian_energy(z, op).item() / (16 * np.pi / 3) - 1) < 0.05


def test_shapes_reduction_and_gradients(sphere):
    m, op = sphere
    f = torch.randn(2, len(m.vertices), 3, dtype=torch.float64, requires_grad=True)
    per = dirichlet_energy(f, op, reduction="none")
    assert per.shape == (2,) and torch.all(per > 0)
    total = dirichlet_energy(f, op)
    assert torch.allclose(total, per.sum())
    total.backward()
    assert f.grad.shape == f.shape and torch.isfinite(f.grad).all()
    assert torch.allclose(dirichlet_energy(f[0], op), per[0])
    with pytest.raises(ValueError, match="`reduction`"):
        dirichlet_energy(f, op, reduction="max")
    # gradient descent on the energy smooths: the energy decreases
    g = torch.randn(len(m.vertices), dtype=torch.float64, requires_grad=True)
    m_ = op.matrix.coalesce()
    i, j = m_.indices()
    stiff = (op.mass.max() * m_.values()[i == j].abs().max()).item()
    opt = torch.optim.SGD([g], lr=0.25 / stiff)  # stable explicit step for this energy
    start = dirichlet_energy(g, op).item()
    for _ in range(20):
        opt.zero_grad()
        dirichlet_energy(g, op).backward()
        opt.step()
    assert dirichlet_energy(g, op).item() < 0.5 * start
