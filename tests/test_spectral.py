"""Symmetrizable operator, eigenbasis, HKS/WKS and spectral filters."""

import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import LocalizedLBO, mean_curvature_normal
from torch_lbo.baselines import CotanLaplacian
from torch_lbo.spectral import eigs, heat_diffusion, hks, lowpass, wks


def sphere_spectrum(k):
    l = np.concatenate([[l] * (2 * l + 1) for l in range(20)])[:k]
    return l * (l + 1.0)


@pytest.fixture(scope="module")
def sym_sphere():
    m = trimesh.creation.icosphere(subdivisions=3)  # 642 vertices
    return m, LocalizedLBO(m.vertices, m.faces, method="eq14-symmetric")


def test_symmetric_variant_structure(sym_sphere):
    m, op = sym_sphere
    w = op.W.to_dense()
    assert torch.equal(w, w.T)
    assert (w.sum(1).abs() <= 1e-12 * w.diagonal().abs().max()).all()
    assert ((w - torch.diag(w.diagonal())) >= 0).all()
    assert torch.all(op.M > 0)
    # matrix = M^-1 W, applied like any operator
    assert torch.allclose(op.matrix.to_dense(), w / op.M[:, None], rtol=1e-12)
    # and it is eq. (14) with t_xp = sqrt(t_x t_p): a dense loop on a few rows
    v = np.asarray(m.vertices)
    plain = LocalizedLBO(v, m.faces, method="eq14")
    hn = mean_curvature_normal(v, m.faces, operator=op)
    assert (hn.norm(dim=1) - 1).abs().max() < 0.05
    assert (mean_curvature_normal(v, m.faces, operator=plain).norm(dim=1) - 1).abs().max() < 0.05
    with pytest.raises(ValueError, match="needs every row"):
        LocalizedLBO(v, m.faces, method="eq14-symmetric", rows=[0, 1])


def test_symmetric_matches_a_dense_loop():
    m = trimesh.creation.icosphere(subdivisions=1)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    op = LocalizedLBO(v, f, method="eq14-symmetric", geodesic="euclidean")
    t, r = op.t.numpy(), op.r.numpy()
    a = op.M.numpy()
    n = len(v)
    ref = np.zeros((n, n))
    for x in range(n):
        for p in range(n):
            d = np.linalg.norm(v[x] - v[p])
            if p != x and (d <= r[x] or d <= r[p]):
                txp = np.sqrt(t[x] * t[p])
                ref[x, p] = a[x] * a[p] * np.exp(-d * d / (4 * txp)) / (4 * np.pi * txp**2)
        ref[x, x] = -ref[x].sum()
    np.testing.assert_allclose(op.W.to_dense().numpy(), ref, rtol=1e-10, atol=1e-14 * np.abs(ref).max())


@pytest.mark.slow  # ~60 s on 2 cores: a 10,242-vertex eq. (14) build and its eigenbasis
def test_eigs_unit_sphere_10k():
    m = trimesh.creation.icosphere(subdivisions=5)  # 10,242 vertices
    op = LocalizedLBO(m.vertices, m.faces, method="eq14-symmetric")
    basis = eigs(op, 26)
    exact = sphere_spectrum(26)
    assert abs(basis.evals[0]) < 1e-6
    rel = np.abs(basis.evals.numpy()[1:] - exact[1:]) / exact[1:]
    assert rel.max() < 0.01, rel.max()
    raw = np.abs(basis.raw_evals.numpy()[1:] - exact[1:]) / exact[1:]
    assert raw.max() > 0.02  # the uncorrected difference quotient is biased by ~t lambda / 2
    gram = basis.evecs.T @ (basis.mass[:, None] * basis.evecs)
    assert (gram - torch.eye(26, dtype=gram.dtype)).abs().max() < 1e-8


def test_eigs_cotan_and_errors(sym_sphere):
    m, op = sym_sphere
    c = eigs(CotanLaplacian(m.vertices, m.faces), 10)
    assert np.abs(c.evals.numpy()[1:4] - 2).max() < 0.05
    with pytest.raises(TypeError, match="needs a symmetric operator"):
        eigs(LocalizedLBO(m.vertices, m.faces, rows=[0, 1], method="eq14"), 3)
    with pytest.raises(ValueError, match="`k` must be"):
        eigs(op, 0)


def test_hks_wks_match_dense_computation(sym_sphere):
    m, op = sym_sphere
    b = eigs(op, 12)
    w = op.W.to_dense().numpy()
    mass = op.M.numpy()
    # dense reference: the generalised problem through M^-1/2 (-W) M^-1/2
    s = 1 / np.sqrt(mass)
    vals, u = np.linalg.eigh(-(s[:, None] * w * s[None, :]))
    vecs = s[:, None] * u[:, :12]
    raw = vals[:12]
    np.testing.assert_allclose(b.raw_evals.numpy(), np.maximum(raw, 0), rtol=1e-7, atol=1e-8)
    times = torch.tensor([0.01, 0.1, 1.0], dtype=torch.float64)
    ours = hks(b.raw_evals, b.evecs, times).numpy()
    ref = (vecs[:, :, None] ** 2 * np.exp(-raw[None, :, None] * times.numpy())).sum(1)
    np.testing.assert_allclose(ours, ref, rtol=1e-6, atol=1e-10)
    energies = torch.linspace(0.5, 2.5, 5, dtype=torch.float64)
    ours_w = wks(b.raw_evals, b.evecs, energies, 0.5).numpy()
    g = np.exp(-((energies.numpy()[None, :] - np.log(raw[1:, None])) ** 2) / (2 * 0.25))
    ref_w = (vecs[:, 1:, None] ** 2 * g[None]).sum(1) / g.sum(0)
    np.testing.assert_allclose(ours_w, ref_w, rtol=1e-6, atol=1e-10)
    # batched: (B, k) and (B, V, k)
    bh = hks(b.raw_evals.expand(2, -1), b.evecs.expand(2, -1, -1), times)
    assert bh.shape == (2, len(m.vertices), 3)


def test_filters(sym_sphere):
    m, op = sym_sphere
    b = eigs(op, 16)
    f = torch.randn(len(m.vertices), 3, dtype=torch.float64, requires_grad=True)
    low = lowpass(f, b.evecs, b.mass, 4)
    again = lowpass(low, b.evecs, b.mass, 4)
    assert torch.allclose(again, low, atol=1e-10)  # a projection
    heat = heat_diffusion(f, b.evals, b.evecs, b.mass, 0.0)
    assert torch.allclose(heat, lowpass(f, b.evecs, b.mass), atol=1e-10)
    smooth = heat_diffusion(f, b.evals, b.evecs, b.mass, torch.tensor([0.01, 0.1, 1.0], dtype=torch.float64))
    assert smooth.shape == f.shape
    smooth.sum().backward()
    assert f.grad is not None and torch.isfinite(f.grad).all()
    # constants are kept by diffusion
    one = torch.ones(len(m.vertices), 1, dtype=torch.float64)
    assert torch.allclose(heat_diffusion(one, b.evals, b.evecs, b.mass, 1.0), one, atol=1e-8)
