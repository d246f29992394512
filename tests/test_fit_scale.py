"""Tests of the curvature scale of the unresolved local-fit rows (torch_lbo.fit.scale)."""

from pathlib import Path

import numpy as np
import scipy.sparse as sp
import torch
import trimesh

from torch_lbo import LocalizedLBO, load_mesh
from torch_lbo.experiments import lattice_torus, torus_normals_and_curvature
from torch_lbo.fit.reasons import UNRESOLVED
from torch_lbo.fit.rows import fit_operator
from torch_lbo.fit.scale import _crossing, smooth_remainder
from torch_lbo.neighbourhoods._kernels import farthest_points

BUNNY = Path(__file__).parent / "data" / "bunny_small.ply"


def _farthest_reference(pts, inside, m):
    """Plain farthest-point sampling: start at the nearest inside point to 0, then repeatedly the
    inside point farthest from the chosen set (lowest index on ties)."""
    idx = [i for i in range(len(pts)) if inside[i]]
    if not idx:
        return [-1] * m
    chosen = [min(idx, key=lambda i: (float(pts[i] @ pts[i]), i))]
    while len(chosen) < min(m, len(idx)):
        rest = [i for i in idx if i not in chosen]
        gaps = [min(float(((pts[i] - pts[c]) ** 2).sum()) for c in chosen) for i in rest]
        best = max(gaps)
        chosen.append(rest[gaps.index(best)])
    return chosen + [-1] * (m - len(chosen))


def test_farthest_points_matches_a_naive_loop():
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(6, 40, 3))
    inside = rng.uniform(size=(6, 40)) < 0.7
    inside[5] = False  # an empty row
    inside[4, :] = False
    inside[4, :5] = True  # fewer points than asked
    out = farthest_points(pts, inside, 12, np.empty((6, 12), dtype=np.int64))
    for r in range(6):
        assert out[r].tolist() == _farthest_reference(pts[r], inside[r], 12), r


def test_crossing_interpolates_in_log_radius():
    grid = np.array([[1.0, 2.0, 4.0], [1.0, 2.0, 4.0], [1.0, 2.0, 4.0], [1.0, 2.0, 4.0]])
    curv = np.array([[0.2, 0.6, 1.0], [1.5, 2.0, 3.0], [0.1, 0.2, 0.3], [0.5, 1.5, 2.0]])
    radius = _crossing(grid, curv, 1.0)
    np.testing.assert_allclose(radius, [4.0, 1.0, 4.0, 2.0**0.5], err_msg="last / first / never / halfway")


def test_crossing_from_the_minimum_where_noise_falls_below_the_target():
    grid = np.array([[1.0, 2.0, 4.0, 8.0]] * 4)
    # noise (falls below 1, then the surface rises), a smooth peak (same curve, Taylor-like
    # residual), a feature above 1 everywhere, noise that never rises back to 1
    curv = np.array([[2.0, 0.5, 0.8, 1.6], [2.0, 0.5, 0.8, 1.6], [3.0, 2.0, 1.5, 2.5], [2.0, 0.9, 0.7, 0.6]])
    noisy = np.array([True, False, True, True])
    radius = _crossing(grid, curv, 1.0, noisy)
    halfway = 4.0 * 2.0 ** ((1.0 - 0.8) / (1.6 - 0.8))  # between 4 and 8: linear in curv, in log R
    np.testing.assert_allclose(radius, [halfway, 1.0, 1.0, 8.0], err_msg="noise / smooth / feature / no rise")
    # without the noise flags: every row from its start (the first radius, already above 1)
    np.testing.assert_allclose(_crossing(grid, curv, 1.0), [1.0, 1.0, 1.0, 1.0])


def test_noisy_sphere_has_no_wild_rows():
    """Radial noise of 0.2 edge on a 10,242-vertex sphere: the rows whose R |II(R)| is noise at their
    own radius are measured past it (1,216 rows with |H - 1| > 2 before the rule, 2 after)."""
    m = trimesh.creation.icosphere(5)
    e = float(m.edges_unique_length.mean())
    rng = np.random.default_rng(0)
    v = m.vertices * (1 + 0.2 * e * rng.standard_normal((len(m.vertices), 1)))
    lap, level, radius, _ = _operator(v, m.faces)
    err = np.abs(np.linalg.norm(lap @ v, axis=1) / 2 - 1)
    assert (err > 2).sum() <= 20, (err > 2).sum()
    assert np.percentile(err, 99) < 0.5, np.percentile(err, 99)
    assert np.median(err) < 0.1, np.median(err)


def _signed_h(lap, v, normals, n):
    return ((lap @ v)[:n] * normals).sum(1) / 2


def _operator(v, f, **kw):
    indptr, indices, values, level, radius, _ = fit_operator(v, f, stencil_info=True, **kw)
    return sp.csr_matrix((values, indices, indptr), shape=(len(v), len(v))), level, radius, np.diff(indptr)


def test_a_retriangulated_scan_agrees_at_the_curvature_scale():
    # the bunny of tests/data is not resolved at its own spacing; a 1-to-4 chord-midpoint
    # refinement is the same polyhedron. Fitted at the mesh's spacing its H at the old vertices
    # moves by ~45% (median); at the curvature scale by ~15%
    m = load_mesh(BUNNY)
    v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    vc, fc = trimesh.remesh.subdivide(v, f)
    vc, fc = np.asarray(vc), np.asarray(fc)
    normals = np.asarray(trimesh.Trimesh(v, f, process=False).vertex_normals)
    spread = {}
    for scale in (0.0, 1.0):
        lap0, lev0, rad0, width0 = _operator(v, f, curvature_scale=scale)
        lapc, _, radc, widthc = _operator(vc, fc, curvature_scale=scale)
        h0 = _signed_h(lap0, v, normals, len(v))
        hc = _signed_h(lapc, vc, normals, len(v))
        spread[scale] = np.median(np.abs(hc - h0)) / np.median(np.abs(h0))
        assert width0.max() <= 48 and widthc.max() <= 48  # the rows keep their width
        assert np.abs(lapc @ np.ones(len(vc))).max() <= 1e-9 * np.abs(lapc.data).max()
        if scale:
            # the old vertices' radius is a length of the surface: the same on both meshes
            ratio = np.median(radc[: len(v)] / rad0)
            assert 0.8 < ratio < 1.25, ratio
    assert spread[0.0] > 0.35 and spread[1.0] < 0.2, spread


def test_resolved_meshes_do_not_change():
    # a smooth, resolved mesh has no unresolved row: the curvature scale changes nothing
    m = trimesh.creation.icosphere(3)
    v = np.asarray(m.vertices) * np.array([1.0, 0.8, 0.6])
    a = fit_operator(v, np.asarray(m.faces))
    b = fit_operator(v, np.asarray(m.faces), curvature_scale=0.0)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_rescaled_rows_do_not_depend_on_their_batch():
    # bitwise: the same rows from the whole mesh, in batches of 7 rows, and as a row subset
    m = load_mesh(BUNNY)
    v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    full = fit_operator(v, f)
    assert (full[3] == 2).sum() > 500  # most of the scan's rows are at the curvature scale
    small = fit_operator(v, f, block=7)
    for x, y in zip(full, small, strict=True):
        np.testing.assert_array_equal(x, y)
    rows = np.arange(3, len(v), 5)
    ip, ix, val, _ = fit_operator(v, f, rows=rows)
    sub = sp.csr_matrix((val, ix, ip), shape=(len(rows), len(v)))
    ref = sp.csr_matrix((full[2], full[1], full[0]), shape=(len(v), len(v)))[rows]
    np.testing.assert_array_equal(sub.toarray(), ref.toarray())


def test_rescaled_rows_bitwise_identical_for_any_number_of_workers():
    m = load_mesh(BUNNY)
    v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    a = LocalizedLBO(v, f, workers=1, progress=False)
    b = LocalizedLBO(v, f, workers=2, progress=False)
    assert torch.equal(a.values, b.values) and torch.equal(a.row_order, b.row_order)


def test_smooth_remainder_is_the_taylor_remainder_not_noise():
    # (eps |II|)^3 scaling: a residual of 0.001 (eps |II|)^3 is smooth, 10x that is not
    curv = np.array([0.5, 1.0, 1.8, 1.8])
    info = np.zeros((4, 4))
    info[:, 0] = info[:, 2] = curv / np.sqrt(2.0)  # umbilic Hessian of Frobenius norm curv
    info[:, 3] = [0.001 * 0.5**3, 0.001, 0.001 * 1.8**3, 0.01 * 1.8**3]
    np.testing.assert_array_equal(smooth_remainder(info), [True, True, True, False])


def test_coarse_thin_tube_is_not_called_unresolved():
    # 14 vertices around a tube of radius 0.3 (the remeshing benchmark's thin tori at ~640
    # vertices): each 28-point stencil spans about a radian of the tube, so order 4 fits the height
    # only ~3x better than order 2 (the resolution test's bound), but what order 2 misses is the
    # Taylor remainder; before this rule 230 of the 644 rows fell to order 2 (rms 0.16 of max |H|)
    v, f = lattice_torus(46, 14, 1.0, 0.3)
    n, exact = torus_normals_and_curvature(v, 1.0, 0.3)
    reason = fit_operator(v, f, reasons=True)[-1]
    assert ((reason & 31) == UNRESOLVED).sum() == 0
    for referee, bound in ((False, 0.05), (True, 0.02)):  # measured 0.034, 0.013
        op = LocalizedLBO(v, f, referee=referee, progress=False)
        h = -(op(torch.from_numpy(v)).numpy() * n).sum(1) / 2
        rms = np.sqrt(np.mean((h - exact) ** 2)) / np.abs(exact).max()
        assert rms < bound, (referee, rms)
    # the same tube with normal noise of 5% of an edge: noise is still told from the remainder
    edge = 2 * np.pi * 0.3 / 14
    noisy = v + 0.05 * edge * np.random.default_rng(0).standard_normal(len(v))[:, None] * n
    reason = fit_operator(noisy, f, reasons=True)[-1]
    assert ((reason & 31) == UNRESOLVED).sum() > len(v) // 2  # measured 419 of 644
