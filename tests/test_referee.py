"""The coarse rows' referee (torch_lbo.fit.referee): its rows against a per-row loop, the sphere,
general functions on a coarse torus, and what it leaves alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from numpy.testing import assert_allclose
from scipy.spatial import Delaunay

from torch_lbo import LocalizedLBO
from torch_lbo.baselines import CotanLaplacian
from torch_lbo.experiments import jittered_icosphere
from torch_lbo.fem.intrinsic import intrinsic_laplacian
from torch_lbo.fit import REFEREED, fallback_summary
from torch_lbo.fit.referee import REFEREE_RESOLUTION
from torch_lbo.mesh.geometry import monomial_exponents


def _apply(op, x):
    return op(torch.as_tensor(x, dtype=torch.float64)).numpy()


def _csr(op):
    return op.crow_indices.numpy(), op.col_indices.numpy(), op.values.numpy().copy()


def _torus(nu=36, nv=18, big=1.0, small=0.45):
    """A regular (u, v) lattice on the torus, one diagonal per quad; vertices and their (u, v)."""
    u, v = np.meshgrid(np.arange(nu) * 2 * np.pi / nu, np.arange(nv) * 2 * np.pi / nv, indexing="ij")
    u, v = u.ravel(), v.ravel()
    x = np.stack([(big + small * np.cos(v)) * np.cos(u), (big + small * np.cos(v)) * np.sin(u), small * np.sin(v)], 1)
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b = idx, np.roll(idx, -1, 0)
    c, d = np.roll(b, -1, 1), np.roll(a, -1, 1)
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return x, faces, u, v


def _naive_referee(v, f, plain, order6):
    """The referee row by row with numpy's lstsq: the module docstring's formula, written plainly."""
    indptr, cols, vals = _csr(plain)
    lx, l6 = _apply(plain, v), _apply(order6, v)
    w_int, mass = intrinsic_laplacian(v, f, rescale=False)
    lint = (w_int @ v) / mass[:, None]
    boundary = np.zeros(len(v), dtype=bool)  # closed meshes only here
    expo = monomial_exponents(5)
    changed = np.zeros(len(v), dtype=bool)
    for i in range(len(v)):
        lo, hi = indptr[i], indptr[i + 1]
        s = np.linalg.norm(lx[i])
        nb = cols[lo:hi]
        d = v[nb] - v[i]
        dist = np.linalg.norm(d, axis=1)
        if plain.row_order[i] != 4 or boundary[nb].any() or dist.max() * s / 2 <= REFEREE_RESOLUTION:
            continue
        n = lx[i] / s
        b, c = l6[i] @ n, lint[i] @ n
        if order6.row_order[i] != 6 or not abs(c - b) < abs(s - b):
            continue
        helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = np.cross(n, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        eps = 1.1 * dist.max()
        pu, pv, z = d @ e1 / eps, d @ e2 / eps, d @ n
        theta = (1 - dist / eps) ** 4
        design = np.stack([pu**a * pv**q for a, q in expo], 1)
        coef = np.linalg.lstsq(design * np.sqrt(theta)[:, None], z * np.sqrt(theta), rcond=None)[0]
        r = z - design @ coef
        delta = (c - s) * theta * r / (theta * r * r).sum()
        off = nb != i
        if np.abs(delta).sum() > 4.0 * np.abs(vals[lo:hi][off]).sum():
            continue
        row = vals[lo:hi] + delta
        row[~off] = -row[off].sum()
        vals[lo:hi] = row
        changed[i] = True
    return vals, changed


def test_batched_referee_matches_a_per_row_loop():
    v, f = jittered_icosphere(2)
    op = LocalizedLBO(v, f, progress=False)
    plain = LocalizedLBO(v, f, progress=False, referee=False)
    order6 = LocalizedLBO(v, f, progress=False, referee=False, order=6)
    vals, changed = _naive_referee(v, f, plain, order6)
    flagged = (op.row_fallback.numpy() & REFEREED) != 0
    assert changed.sum() > len(v) // 4, "too few rows refereed for the comparison to mean anything"
    assert (flagged == changed).all(), "the batched referee changed other rows than the loop"
    scale = np.abs(vals).max()
    assert_allclose(op.values.numpy(), vals, rtol=0, atol=1e-9 * scale, err_msg="refereed rows differ from the loop")
    assert (op.crow_indices.numpy() == plain.crow_indices.numpy()).all()
    row_sums = np.add.reduceat(op.values.numpy(), op.crow_indices.numpy()[:-1])
    assert np.abs(row_sums).max() < 1e-12 * scale, "constants are no longer mapped to 0"


@pytest.mark.parametrize("level", [2, 3, 4])
def test_sphere_rows_take_the_intrinsic_value(level):
    """On a sphere n . (M^-1 W x) = -2/R exactly (the Voronoi area identity): every row is refereed
    to it (to the rounding of the correction), where the plain fit is 1e-5-1e-2 off."""
    m = trimesh.creation.icosphere(subdivisions=level, radius=2.0)
    op = LocalizedLBO(m.vertices, m.faces, progress=False)
    plain = LocalizedLBO(m.vertices, m.faces, progress=False, referee=False)
    h = np.linalg.norm(_apply(op, m.vertices), axis=1) / 2
    h0 = np.linalg.norm(_apply(plain, m.vertices), axis=1) / 2
    assert fallback_summary(op)["refereed"] == len(m.vertices)
    assert np.abs(2 * h - 1).max() < 1e-6, np.abs(2 * h - 1).max()
    assert np.abs(2 * h0 - 1).max() > 1e-5


def test_coarse_torus_curvature_improves_and_every_function_beats_cotan():
    """A 36 x 18 lattice on a torus (R 1, r 0.45): mean curvature and the Laplacian of smooth
    functions of (u, v) against their exact values. The referee trades: functions that vary like
    the surface itself (cos v) gain, the others lose up to 2x (measured 1.4-1.6x), and every one
    ends below cotan's error (without the referee cos v and cos u sin v were above it)."""
    big, small = 1.0, 0.45
    x, f, u, v = _torus(big=big, small=small)
    rho = big + small * np.cos(v)
    h_exact = (big + 2 * small * np.cos(v)) / (2 * small * rho)
    op = LocalizedLBO(x, f, progress=False)
    plain = LocalizedLBO(x, f, progress=False, referee=False)
    cot = CotanLaplacian(x, f)
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    h_err = [rms(np.linalg.norm(_apply(o, x), axis=1) / 2 - np.abs(h_exact)) for o in (plain, op)]
    assert fallback_summary(op)["refereed"] > len(x) // 3
    assert h_err[1] < 0.5 * h_err[0], h_err
    one, zero = np.ones_like(u), np.zeros_like(u)
    # f = A(u) B(v) with A'' = a2 A: Delta f = a2 A B / rho^2 + A (B'' / r^2 - sin v B' / (r rho))
    functions = {
        "cos 2u (sin v + cos 2v / 2)": (np.cos(2 * u), -4, np.sin(v) + 0.5 * np.cos(2 * v),
                                        np.cos(v) - np.sin(2 * v), -np.sin(v) - 2 * np.cos(2 * v)),
        "cos u sin v": (np.cos(u), -1, np.sin(v), np.cos(v), -np.sin(v)),
        "sin 2v": (one, 0, np.sin(2 * v), 2 * np.cos(2 * v), -4 * np.sin(2 * v)),
        "cos 3u": (np.cos(3 * u), -9, one, zero, zero),
        "cos v": (one, 0, np.cos(v), -np.sin(v), -np.cos(v)),
    }  # fmt: skip
    for name, (a, a2, b, b1, b2) in functions.items():
        lap = a2 * a * b / rho**2 + a * (b2 / small**2 - np.sin(v) * b1 / (small * rho))
        e_plain, e_ref, e_cot = (rms(_apply(o, a * b) - lap) for o in (plain, op, cot))
        assert e_ref < e_cot, (name, e_ref, e_cot)
        assert e_ref < 2.0 * e_plain, (name, e_ref, e_plain)
        if name == "cos v":
            assert e_ref < 0.5 * e_plain and e_plain > e_cot, (e_ref, e_plain, e_cot)


def test_plane_and_boundary_rows_are_left_alone():
    """H = 0 on a plane: nothing to referee (the rows stay exact on polynomials); a cap's boundary
    rows and the rows whose stencil reaches the boundary are never refereed."""
    g = np.linspace(-1, 1, 15)
    xx, yy = np.meshgrid(g, g, indexing="ij")
    rng = np.random.default_rng(0)
    pts = np.stack([xx.ravel(), yy.ravel()], 1) + rng.uniform(-0.02, 0.02, (g.size**2, 2))
    faces = Delaunay(pts).simplices
    plane = np.c_[pts, np.zeros(len(pts))]
    op = LocalizedLBO(plane, faces, progress=False)
    assert fallback_summary(op)["refereed"] == 0
    quad = pts[:, 0] ** 2 - 3 * pts[:, 0] * pts[:, 1] + pts[:, 1] ** 2
    interior = ~op.reaches_boundary.numpy()
    assert_allclose(_apply(op, quad)[interior], 4.0, atol=1e-9, err_msg="exactness on quadratics lost")
    m = trimesh.creation.icosphere(subdivisions=3)
    keep = m.vertices[:, 2] > 0.3
    cap = m.submesh([np.flatnonzero(keep[m.faces].all(1))], append=True)
    op = LocalizedLBO(cap.vertices, cap.faces, progress=False)
    flagged = (op.row_fallback.numpy() & REFEREED) != 0
    assert flagged.any(), "the cap's interior rows should be refereed"
    assert not (flagged & op.reaches_boundary.numpy()).any()


def test_referee_option_is_checked():
    v, f = jittered_icosphere(1)
    with pytest.raises(TypeError, match="`referee` must be True, False or None"):
        LocalizedLBO(v, f, referee="yes")
    with pytest.raises(ValueError, match="`referee` does not apply to method='intrinsic-delaunay'"):
        LocalizedLBO(v, f, method="intrinsic-delaunay", referee=True)


def test_blocks_give_the_same_rows(monkeypatch):
    """The correction runs in blocks of rows (bounded memory): any block size gives the same operator."""
    import torch_lbo.fit.referee as referee

    v, f = jittered_icosphere(3)
    whole = LocalizedLBO(v, f, progress=False).values.numpy()
    monkeypatch.setattr(referee, "_BLOCK", 37)
    assert (LocalizedLBO(v, f, progress=False).values.numpy() == whole).all()


def test_least_squares_residuals_match_a_per_row_lstsq():
    # the correction's compiled Householder residual against numpy's lstsq row by row: full rank,
    # padded slots (weight 0: zero rows of the design), a nearly polynomial y (the fine rows' case:
    # the residual is 1e-9 of y and must keep its digits), and an exactly rank-deficient design (NaN)
    from torch_lbo.fit._qr import least_squares_residuals

    rng = np.random.default_rng(5)
    p, k, m = 40, 28, 21
    design = rng.normal(size=(p, k, m))
    design[:, -4:, :] = 0.0
    y = rng.normal(size=(p, k))
    y[:, -4:] = 0.0
    coef = rng.normal(size=(p, m))
    noise = y[1].copy()
    y[1] = design[1] @ coef[1] + 1e-9 * noise
    design[2, :, 5] = design[2, :, 4]  # two equal columns
    got = least_squares_residuals(design, y)
    # per-row counts (the referee's stencils of different sizes): the same residuals, zeros beyond
    counts = np.full(p, k - 4)
    counts[7] = 25
    short = least_squares_residuals(design, y, counts)
    assert_allclose(np.delete(short, [2, 7], 0), np.delete(got, [2, 7], 0), rtol=0, atol=1e-13)
    ref7 = y[7, :25] - design[7, :25] @ np.linalg.lstsq(design[7, :25], y[7, :25], rcond=None)[0]
    assert_allclose(short[7, :25], ref7, rtol=0, atol=1e-12)
    assert (short[:, 24:] == 0).all() and (short[7, 25:] == 0).all()
    assert np.isnan(least_squares_residuals(design[:1], y[:1], [m - 1])[0, : m - 1]).all()  # fewer points than M
    for r in range(p):
        if r == 2:
            continue
        # row 1: the exact residual is 1e-9 x its noise's (lstsq on y itself rounds at 1e-14); measured
        # 3e-7 relative, projecting y in one step (q q^T y) 5e-6
        data = noise if r == 1 else y[r]
        ref = data - design[r] @ np.linalg.lstsq(design[r], data, rcond=None)[0]
        ref = 1e-9 * ref if r == 1 else ref
        scale = np.abs(ref).max()
        assert_allclose(got[r], ref, rtol=0, atol=2e-6 * scale if r == 1 else 1e-12, err_msg=f"row {r}")
    # orthogonal to the design's columns
    assert np.abs(np.einsum("pkm,pk->pm", np.delete(design, 2, 0), np.delete(got, 2, 0))).max() < 1e-12
    assert not np.isfinite(got[2]).all() or np.abs(design[2].T @ got[2]).max() < 1e-10
