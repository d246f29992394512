"""torch_lbo.interop.diffusionnet: DiffusionNet's operator tuple, its conventions, and a model's use of it.

DiffusionNet is not on PyPI, so the model below makes exactly the calls its layers make on the
tuple (``to_basis``/``from_basis`` with the mass, ``torch.mm`` of the sparse gradients, the
implicit ``mass + t L`` solve); benchmarks/diffusionnet_client.py runs its own code."""

import warnings

import numpy as np
import pytest
import torch
import trimesh
from numpy.testing import assert_allclose

from torch_lbo.interop.diffusionnet import (
    OPERATOR_NAMES,
    ROLLOFF,
    cluster_cut,
    get_operators,
    resolved_modes,
    rolloff_weights,
    scaled_hks,
    taper_evecs,
)


@pytest.fixture(scope="module")
def sphere():
    return trimesh.creation.icosphere(subdivisions=2)


@pytest.fixture(scope="module")
def ops64(sphere):
    return get_operators(sphere.vertices, sphere.faces, k_eig=12, dtype=torch.float64)


def test_shapes_dtypes_layout(sphere):
    v = torch.tensor(sphere.vertices, dtype=torch.float32)
    with pytest.warns(UserWarning, match="asks for more modes than this 162-vertex mesh resolves"):
        ops = get_operators(v, torch.tensor(sphere.faces), k_eig=40)
    n = len(v)
    assert len(ops) == len(OPERATOR_NAMES) == 7
    frames, massvec, L, evals, evecs, gradX, gradY = ops
    k = evals.shape[0]
    assert k == 49  # 40 cuts the l = 6 cluster (modes 36..48): completed
    expected = {
        "frames": (n, 3, 3),
        "massvec": (n,),
        "L": (n, n),
        "evals": (k,),
        "evecs": (n, k),
        "gradX": (n, n),
        "gradY": (n, n),
    }
    for name, t in zip(OPERATOR_NAMES, ops, strict=True):
        assert tuple(t.shape) == expected[name], name
        assert t.dtype == torch.float32, name
    for t in (L, gradX, gradY):
        assert t.layout == torch.sparse_coo and t.is_coalesced()
    assert get_operators(sphere.vertices, sphere.faces, k_eig=4)[0].dtype == torch.float32  # numpy in


def test_conventions(sphere, ops64):
    frames, massvec, L, evals, evecs, gradX, gradY = ops64
    dense = L.to_dense().numpy()
    assert_allclose(dense, dense.T, atol=0, err_msg="L symmetric")
    assert np.linalg.eigvalsh(dense).min() > -1e-10 * np.abs(dense).max(), (
        "L positive semi-definite (DiffusionNet's sign)"
    )
    assert np.abs(dense.sum(1)).max() < 1e-12
    assert (np.diag(dense) > 0).all()
    # the area of the surface the quadratic elements fit (4 pi to 0.2% on 162 vertices), not that of
    # the flat triangles (1.9% short)
    assert abs(massvec.sum().item() - 4 * np.pi) < 2e-3 * 4 * np.pi, massvec.sum().item()
    assert (massvec > 0).all()
    gram = evecs.T @ (massvec[:, None] * evecs)
    assert_allclose(gram.numpy(), np.eye(evals.shape[0]), atol=1e-8, err_msg="evecs mass-orthonormal")
    ev = evals.numpy()
    assert (np.diff(ev) >= -1e-12).all() and abs(ev[0]) < 1e-8
    assert_allclose(ev[1:4], 2.0, rtol=5e-3)
    assert_allclose(ev[4:9], 6.0, rtol=1e-2)
    # frames: rows basisX, basisY, normal; right-handed, orthonormal, normal outward on the sphere
    f = frames.numpy()
    assert_allclose(np.einsum("vij,vkj->vik", f, f), np.broadcast_to(np.eye(3), f.shape), atol=1e-12)
    assert_allclose(np.linalg.det(f), 1.0, atol=1e-12)
    assert np.abs(f[:, 2] - sphere.vertices).max() < 2e-2
    # gradX, gradY: the components of grad z (the projection of e_z) along basisX, basisY
    z = torch.as_tensor(sphere.vertices[:, 2])
    e = np.array([0.0, 0.0, 1.0])
    exact = e - sphere.vertices[:, 2:3] * sphere.vertices
    got = np.stack([(gradX @ z[:, None])[:, 0].numpy(), (gradY @ z[:, None])[:, 0].numpy()], 1)
    assert np.abs(got - np.einsum("vd,vjd->vj", exact, f[:, :2])).max() < 2e-2


class TinyDiffusionNetBlock(torch.nn.Module):
    """DiffusionNet's calls on the tuple: spectral diffusion (to_basis with the mass, from_basis),
    gradient features (torch.mm of the sparse COO gradients), the implicit solve (mass + t L)."""

    def __init__(self, c):
        super().__init__()
        self.time = torch.nn.Parameter(torch.full((c,), 0.05))
        self.lin = torch.nn.Linear(3 * c, c)

    def forward(self, x, mass, L, evals, evecs, gradX, gradY):
        spec = evecs.transpose(-2, -1) @ (x * mass.unsqueeze(-1))
        diffused = evecs @ (torch.exp(-evals.unsqueeze(-1) * self.time.unsqueeze(0)) * spec)
        gx, gy = torch.mm(gradX, diffused), torch.mm(gradY, diffused)
        implicit = torch.linalg.solve(torch.diag(mass) + self.time.mean() * L.to_dense(), x * mass.unsqueeze(-1))
        return self.lin(torch.cat([diffused, torch.sqrt(gx * gx + gy * gy + 1e-8), implicit], -1))


def test_a_diffusionnet_style_model_runs_forward_and_backward(sphere):
    v = torch.tensor(sphere.vertices, dtype=torch.float32)
    frames, mass, L, evals, evecs, gradX, gradY = get_operators(v, torch.tensor(sphere.faces), k_eig=12)
    model = TinyDiffusionNetBlock(4)
    x = torch.randn(len(v), 4)
    out = model(x, mass, L, evals, evecs, gradX, gradY)
    assert out.shape == (len(v), 4) and torch.isfinite(out).all()
    out.square().mean().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters())


def test_cache_round_trip_and_corrupt_file(sphere, tmp_path):
    first = get_operators(sphere.vertices, sphere.faces, k_eig=8, cache_dir=tmp_path, dtype=torch.float64)
    files = list(tmp_path.glob("diffusionnet-*.pt"))
    assert len(files) == 1
    again = get_operators(sphere.vertices, sphere.faces, k_eig=8, cache_dir=tmp_path, dtype=torch.float64)
    for a, b in zip(first, again, strict=True):
        assert_allclose(
            (a.to_dense() if a.is_sparse else a).numpy(), (b.to_dense() if b.is_sparse else b).numpy(), atol=0
        )
    files[0].write_bytes(b"not a torch file")
    rebuilt = get_operators(sphere.vertices, sphere.faces, k_eig=8, cache_dir=tmp_path, dtype=torch.float64)
    assert_allclose(rebuilt[3].numpy(), first[3].numpy(), atol=0)
    normals = np.asarray(sphere.vertex_normals)
    get_operators(sphere.vertices, sphere.faces, k_eig=8, cache_dir=tmp_path, normals=normals)
    assert len(list(tmp_path.glob("diffusionnet-*.pt"))) == 2  # the normals are part of the key


def test_cluster_cut():
    lam = np.array([0, 2, 2, 2, 6, 6, 6, 6, 6, 12, 12, 12, 12, 12, 12, 12, 20.0])
    assert cluster_cut(lam, 4) == 4
    assert cluster_cut(lam, 3) == 4  # completes the l = 1 triple
    assert cluster_cut(lam, 6) == 9
    assert cluster_cut(lam[:12], 10) == 9  # no gap computed above: the cluster is left out
    # an irregular spectrum: consecutive modes a mean spacing apart are cut anywhere
    rng = np.random.default_rng(0)
    spread = np.cumsum(rng.uniform(0.5, 1.5, 200))
    assert cluster_cut(spread, 128) == 128


def test_scaled_hks_is_one_on_the_sphere(ops64):
    _, massvec, _, evals, evecs, _, _ = ops64
    for tapered in (False, True):
        vec = taper_evecs(evals, evecs, massvec) if tapered else evecs
        h = scaled_hks(evals, vec, massvec, count=8)
        assert h.shape == (massvec.shape[0], 8)
        # complete clusters on the sphere: sum of psi^2 over each is (2l+1) / area at every vertex,
        # so any weights equal within a cluster leave every channel at 1
        assert_allclose(h.numpy(), 1.0, atol=2e-2, err_msg=f"tapered={tapered}")


def test_rolloff_weights_follow_weyls_law():
    area, n = 4 * np.pi, 642
    lo, hi = (4 * np.pi * (n / d) / area for d in ROLLOFF)  # Weyl: lambda_j ~ 4 pi j / area
    lam = torch.tensor([0.0, 0.5 * lo, lo, 0.5 * (lo + hi), hi, 2 * hi], dtype=torch.float64)
    w = rolloff_weights(lam, n, area)
    assert_allclose(w.numpy(), [1, 1, 1, 0.5, 0, 0], atol=1e-12, err_msg="cos^2 roll-off over [lo, hi]")
    fine = rolloff_weights(torch.linspace(0, 2 * hi, 200, dtype=torch.float64), n, area)
    assert (fine.diff() <= 0).all() and fine.min() >= 0 and fine.max() <= 1
    # the window scales with the vertex count: twice the vertices, twice the eigenvalues kept
    assert_allclose(rolloff_weights(2 * lam, 2 * n, area).numpy(), w.numpy(), atol=1e-12)
    with pytest.raises(ValueError, match="`window` must be two divisors"):
        rolloff_weights(lam, n, area, window=(8, 24))
    with pytest.raises(ValueError, match="positive area"):
        rolloff_weights(lam, n, 0.0)


def test_taper_against_a_loop(sphere, tmp_path):
    # a shape without complete clusters (a stretched sphere), the tapered HKS summed mode by mode
    v = sphere.vertices * np.array([1.4, 1.0, 0.7])
    with pytest.warns(UserWarning, match=r"resolves .* taper=True"):
        ops = get_operators(v, sphere.faces, k_eig=40, dtype=torch.float64, cache_dir=tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the tapered tuple does not warn about the modes it rolls off
        tapered_ops = get_operators(v, sphere.faces, k_eig=40, dtype=torch.float64, cache_dir=tmp_path, taper=True)
    with pytest.warns(UserWarning, match="resolves"):
        again = get_operators(v, sphere.faces, k_eig=40, dtype=torch.float64, cache_dir=tmp_path)
    _, massvec, _, evals, evecs, _, _ = ops
    area = float(massvec.sum())
    w = rolloff_weights(evals, v.shape[0], area)
    assert 0 < int((w > 0).sum()) < evals.shape[0], "the 40 modes of a 162-vertex mesh reach past the window"
    tapered = tapered_ops[4]
    assert_allclose(tapered.numpy(), (evecs * w.sqrt()).numpy(), rtol=1e-12, err_msg="taper=True is taper_evecs")
    gram = tapered.T @ (massvec[:, None] * tapered)
    assert_allclose(gram.numpy(), torch.diag(w).numpy(), atol=1e-8, err_msg="tapered evecs: M-Gram = diag(w)")
    # the cache holds the orthonormal basis whatever the option
    assert_allclose(again[4].numpy(), evecs.numpy(), rtol=0, atol=0)
    assert all(
        torch.equal(a.to_dense(), b.to_dense())
        for a, b in zip(ops[2:3] + ops[5:], tapered_ops[2:3] + tapered_ops[5:], strict=True)
    )
    times = torch.logspace(-2, 0, 5, dtype=torch.float64)
    want = torch.zeros(v.shape[0], 5, dtype=torch.float64)
    trace = torch.zeros(5, dtype=torch.float64)
    for i in range(evals.shape[0]):
        for j, t in enumerate(times):
            want[:, j] += w[i] * torch.exp(-evals[i] * t) * evecs[:, i] ** 2
            trace[j] += w[i] * torch.exp(-evals[i] * t)
    want /= trace / area
    got = scaled_hks(evals, tapered, massvec, count=5)
    assert_allclose(got.numpy(), want.numpy(), rtol=1e-10, err_msg="tapered HKS against the loop")
    plain = scaled_hks(evals, evecs, massvec, count=5)
    assert (got - plain).abs().max() > 1e-4  # the taper does change it on this shape (2.8e-4)


def test_scaled_hks_over_the_resolved_modes(sphere):
    # a 162-vertex icosphere asked for 40 modes resolves fewer; the tuple itself gives the count
    with pytest.warns(UserWarning, match="resolves"):
        _, massvec, L, evals, evecs, _, _ = get_operators(sphere.vertices, sphere.faces, k_eig=40, dtype=torch.float64)
    r = resolved_modes(evals, evecs, L, massvec)
    r_np = resolved_modes(evals.numpy(), evecs.numpy(), L.to_dense().numpy(), massvec.numpy())
    assert r == r_np and 4 <= r < evals.shape[0], (r, r_np, evals.shape)
    times = torch.logspace(-2, 0, 6, dtype=torch.float64)
    # the reference: the plain sum over the first r modes, divided by its own trace over the area
    e = torch.exp(-evals[:r, None] * times[None, :])  # (r, T)
    want = (evecs[:, :r, None] ** 2 * e[None]).sum(1) / (e.sum(0) / massvec.sum())
    got = scaled_hks(evals, evecs, massvec, count=6, resolved=r)
    assert_allclose(got.numpy(), want.numpy(), rtol=1e-12, err_msg="HKS over the resolved modes")
    full = scaled_hks(evals, evecs, massvec, count=6)
    assert (got - full).abs().max() > 1e-3  # the unresolved modes do change it
    with pytest.raises(ValueError, match="`resolved` must be a positive integer"):
        scaled_hks(evals, evecs, massvec, resolved=0)
    with pytest.raises(ValueError, match=r"evecs \(162, 3\) must be \(V, k\)"):
        resolved_modes(evals, evecs[:, :3], L, massvec)


def test_bad_arguments(sphere):
    with pytest.raises(ValueError, match="`taper` must be True or False, got 'yes'"):
        get_operators(sphere.vertices, sphere.faces, k_eig=4, taper="yes")
    with pytest.raises(ValueError, match=r"`k_eig` must be an integer in \[0, V\) = \[0, 162\)"):
        get_operators(sphere.vertices, sphere.faces, k_eig=500)
    with pytest.raises(ValueError, match="normals"):
        get_operators(sphere.vertices, sphere.faces, k_eig=4, normals=np.ones((3, 3)))
