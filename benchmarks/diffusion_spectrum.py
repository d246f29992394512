"""The diffusion role: the compact operator, the certified eigensolver, the high-order basis (issue #22).

    PYTHONPATH=. python benchmarks/diffusion_spectrum.py [--sections spectrum robust certify basis hks cost nodes]
        [--quick] [--eq14] [--big] [--out results.json]

Sections (every ratio is against a baseline measured in the same run):

- ``spectrum``: max relative error of the first 49 eigenvalues of the unit sphere (l <= 6), raw
  (no correction), on regular / jittered (tangential, up to 0.35 edge, reprojected) / random-point
  (convex hull) spheres of 2,562 and 10,242 vertices: cotan (libigl, Voronoi mass),
  robust-laplacian, ``diffusion_operator`` (intrinsic Delaunay, ours) and ``spectral.eigs(V, F)``
  (P2, ours); entries per row; build time against robust-laplacian. ``--eq14`` adds eq. (14)
  symmetric (slow: ~15 s per 10k build).
- ``robust``: the smallest eigenvalue of the compact W relative to the largest, by Sylvester's
  inertia (no eigenvalue below -1e-10 lambda_max), on hostile meshes and the shipped bunny.
- ``certify``: ``eigs(operator, k)`` for k = 1..60 against a dense generalized ``eigh`` of the same
  pencil (after the same heat correction), on the 642- and 2,562-vertex icospheres and a
  2,562-vertex random-point sphere, for cotan, the compact W and eq. (14) symmetric.
- ``basis``: the P2 basis: eigenvalues on random 2,562 / 10,242 and jittered 10,242; principal
  angles between each cluster l <= 6 and the exact spherical harmonics at 10,242 vertices; the
  error against a finer P2 solve on an ellipsoid and a torus under refinement; the Neumann
  spectrum of a hemisphere (exact: l(l+1), multiplicity l+1) and of a spherical cap (z > 0.3)
  against a fine reference.
- ``hks``: HKS at a short, a medium and a long time on the remeshing benchmark's shapes, regular
  against random-point meshing of the same shape (the random mesh's HKS against the regular mesh's
  interpolated at the same surface points by a degree-4 local fit), P2 basis against cotan's,
  k = 64 completed to the next gap; with the interpolant's own floor, each meshing's error
  against a 10k-vertex P2 solve of the shape, and the same comparison against the regular
  meshing's own P2 field at the random vertices (:func:`p2_field_at`, no interpolation).
- ``nodes``: the P2 edge nodes of cubic height fits (``edge_nodes(degree=3)``, the default until
  2026-12-24) against the default quartic ones (``degree=4``, the cubic where the quartic does not
  resolve better or is too poorly conditioned): node distance to the exact surface (rms, max) and
  the P2 surface's area error, on spheres, the remeshing benchmark's torus meshings, an elongated ellipsoid and six
  torus lattices.
- ``cost``: the compact W's build on a 163,842-vertex icosphere against robust-laplacian; P2
  ``eigs`` with k = 128 at 10,242 vertices against cotan + scipy ``eigsh``; with ``--big``, P2
  ``eigs`` k = 128 at 163,842 vertices (time, peak memory).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import torch
import trimesh

import torch_lbo
from torch_lbo.baselines import CotanLaplacian
from torch_lbo.fem.basis import p2_eigenbasis
from torch_lbo.spectral import eigs

EXACT49 = np.concatenate([[l * (l + 1.0)] * (2 * l + 1) for l in range(7)])


# --- meshes -----------------------------------------------------------------------------------


def icosphere(sub):
    m = trimesh.creation.icosphere(subdivisions=sub)
    return np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)


def jittered(sub, amount=0.35, seed=0):
    v, f = icosphere(sub)
    rng = np.random.default_rng(seed)
    edge = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1).mean()
    d = rng.normal(size=v.shape)
    d -= (d * v).sum(1, keepdims=True) * v
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    v = v + amount * edge * rng.uniform(0, 1, (len(v), 1)) * d
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def random_sphere(n, seed=0):
    p = np.random.default_rng(seed).normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    h = trimesh.convex.convex_hull(p)
    return np.asarray(h.vertices), np.asarray(h.faces, dtype=np.int64)


def sphere_meshes(sizes):
    subs = {642: 3, 2562: 4, 10242: 5}
    out = {}
    for n in sizes:
        out[f"regular {n}"] = icosphere(subs[n])
        out[f"jittered {n}"] = jittered(subs[n])
        out[f"random {n}"] = random_sphere(n)
    return out


def cap(z0, n, ring, seed=0):
    """Random points on the cap z > z0 of the unit sphere, a regular ring on its rim (the boundary)."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(4 * n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    p = p[p[:, 2] > z0 + 0.3 / np.sqrt(n)][:n]
    rho = np.sqrt(1 - z0**2)
    a = np.linspace(0, 2 * np.pi, ring, endpoint=False)
    pts = np.concatenate([p, np.c_[rho * np.cos(a), rho * np.sin(a), np.full(ring, z0)]])
    h = trimesh.convex.convex_hull(pts)
    v, f = np.asarray(h.vertices), np.asarray(h.faces, dtype=np.int64)
    return v, f[~(np.abs(v[f][..., 2] - z0) < 1e-12).all(1)]


def torus(nu, nv, R=1.0, r=0.4, seed=0):
    """A uv-grid torus with a small tangential jitter (no lattice symmetry), vertices on the surface."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    uu = 2 * np.pi * (u + rng.uniform(-0.2, 0.2, u.shape)) / nu
    vv = 2 * np.pi * (v + rng.uniform(-0.2, 0.2, v.shape)) / nv
    x = np.stack([(R + r * np.cos(vv)) * np.cos(uu), (R + r * np.cos(vv)) * np.sin(uu), r * np.sin(vv)], -1).reshape(
        -1, 3
    )
    idx = lambda i, j: (i % nu) * nv + (j % nv)  # noqa: E731
    faces = []
    for i in range(nu):
        for j in range(nv):
            faces += [[idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)], [idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]]
    return x, np.asarray(faces, dtype=np.int64)


# --- solvers ------------------------------------------------------------------------------------


def timed(fn, *args, **kwargs):
    t = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t


def spectrum_error(vals):
    vals = np.sort(np.asarray(vals))[: len(EXACT49)]
    return float(np.abs(vals[1:] / EXACT49[1:] - 1).max())


def igl_cotan(v, f):
    import igl

    return -igl.cotmatrix(v, f), igl.massmatrix(v, f, igl.MASSMATRIX_TYPE_VORONOI).diagonal()


def robust(v, f):
    import robust_laplacian

    stiff, mass = robust_laplacian.mesh_laplacian(v, f)
    return stiff, mass.diagonal()


def eigsh_vals(stiff, mass, k=49):
    """The k smallest eigenvalues of (stiff, diag(mass)) by scipy's shift-invert ARPACK, asked for
    k + 16 pairs from a fixed start vector: with exactly k, ARPACK (random start) sometimes skips
    a member of a near-degenerate cluster at the cut (seen 2026-12-24 on cotan's regular 2,562
    icosphere, l = 6 ends at k = 49: an l = 7 value came back, error 0.31 instead of 0.015)."""
    from scipy.sparse.linalg import eigsh

    n = stiff.shape[0]
    v0 = np.random.default_rng(0).standard_normal(n)
    vals = eigsh(sp.csc_matrix(stiff), k=min(k + 16, n - 2), M=sp.diags(mass).tocsc(), sigma=-1e-8, v0=v0)[0]
    return np.sort(vals)[:k]


def section_spectrum(args):
    sizes = [642, 2562] if args.quick else [2562, 10242]
    rows = []
    for name, (v, f) in sphere_meshes(sizes).items():
        (cs, cm), t_cot = timed(igl_cotan, v, f)
        (rs, rm), t_rob = timed(robust, v, f)
        op, t_ours = timed(torch_lbo.diffusion_operator, v, f)
        basis, t_p2 = timed(eigs, v, f, k=49)
        row = {
            "mesh": name,
            "cotan": spectrum_error(eigsh_vals(cs, cm)),
            "robust": spectrum_error(eigsh_vals(rs, rm)),
            "ours": spectrum_error(eigs(op, 49).evals.numpy()),
            "p2": spectrum_error(basis.evals.numpy()),
            "ours_per_row": op.nnz / op.shape[0],
            "cotan_per_row": cs.nnz / cs.shape[0],
            "build_ours_over_robust": t_ours / t_rob,
            "p2_seconds": t_p2,
        }
        if args.eq14:
            sym, t_sym = timed(torch_lbo.diffusion_operator, v, f, method="eq14-symmetric", progress=False)
            b = eigs(sym, 49)
            row.update(
                eq14_raw=spectrum_error(b.raw_evals.numpy()),
                eq14_corrected=spectrum_error(b.evals.numpy()),
                eq14_per_row=sym.nnz / sym.shape[0],
                eq14_build_s=t_sym,
            )
        row["ours_over_cotan"] = row["ours"] / row["cotan"]
        row["cotan_over_p2"] = row["cotan"] / row["p2"]
        rows.append(row)
        print(
            f"{name:14s} cotan {row['cotan']:.2e}  robust {row['robust']:.2e}  ours {row['ours']:.2e} "
            f"({row['ours_over_cotan']:.3f}x cotan, {row['ours_per_row']:.2f}/row, build {row['build_ours_over_robust']:.2f}x robust)  "
            f"P2 {row['p2']:.2e} ({row['cotan_over_p2']:.0f}x below cotan, {t_p2:.1f} s)"
            + (f"  eq14 raw {row['eq14_raw']:.2e} corrected {row['eq14_corrected']:.2e}" if args.eq14 else ""),
            flush=True,
        )
    return rows


def hostile_meshes():
    out = {}
    v, f = icosphere(3)
    out["icosphere 642"] = (v, f)
    out["random 2562 (slivers)"] = random_sphere(2562, 1)
    # a latitude-longitude sphere: needles at the poles, valence-40 vertices
    m = trimesh.creation.uv_sphere(count=[40, 40])
    m.merge_vertices()
    m.update_faces(m.nondegenerate_faces())
    m.remove_unreferenced_vertices()
    out["lat-long 40x40"] = (np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64))
    # squashed: a flattened random sphere (obtuse triangles everywhere)
    rv, rf = random_sphere(1500, 2)
    out["squashed random 1500"] = (rv * np.array([1, 1, 0.05]), rf)
    # non-manifold edge: a fin on a sphere
    a, b = f[0, 0], f[0, 1]
    out["fin (non-manifold edge)"] = (np.vstack([v, 0.8 * (v[a] + v[b])]), np.vstack([f, [a, b, len(v)]]))
    # non-manifold vertex: two spheres touching at one shared vertex
    v2 = 2 * v[0] - v  # the point reflection through vertex 0: vertex 0 is shared
    keep = np.arange(1, len(v))
    remap = np.concatenate([[0], len(v) + np.arange(len(v) - 1)])
    out["bowtie (non-manifold vertex)"] = (np.vstack([v, v2[keep]]), np.vstack([f, remap[f][:, ::-1]]))
    v3, f3 = icosphere(2)
    out["two components"] = (np.vstack([v, v3 + 3.0]), np.vstack([f, f3 + len(v)]))
    out["cap z > 0.3"] = cap(0.3, 800, 60)
    bunny = Path(__file__).resolve().parents[1] / "tests" / "data" / "bunny_small.ply"
    if bunny.is_file():
        b = torch_lbo.load_mesh(bunny)
        out["bunny (shipped)"] = (b.vertices.numpy().astype(np.float64), b.faces.numpy().astype(np.int64))
    return out


def section_robust(args):
    from scipy.sparse.linalg import eigsh

    from torch_lbo.fem.pencil import count_below

    rows = []
    for name, (v, f) in hostile_meshes().items():
        try:
            op = torch_lbo.diffusion_operator(v, f)
        except ValueError as exc:
            rows.append({"mesh": name, "error": str(exc)})
            print(f"{name:28s} refused: {exc}")
            continue
        a = -sp.csr_matrix(torch_lbo.spectral._to_scipy(op.W))
        b = sp.diags(op.M.numpy())
        lam_max = float(eigsh(a, k=1, M=b.tocsc(), which="LA", return_eigenvectors=False)[0])
        below = count_below(a, b, -1e-10 * lam_max)
        offdiag_min = float(sp.triu(-a, 1).min()) if a.nnz else 0.0
        rows.append(
            {
                "mesh": name,
                "vertices": len(v),
                "lambda_max": lam_max,
                "eigenvalues_below": below,
                "min_offdiag": offdiag_min,
                "per_row": op.nnz / op.shape[0],
            }
        )
        print(
            f"{name:28s} V {len(v):6d}  eigenvalues below -1e-10 lambda_max: {below}  "
            f"min off-diagonal W {offdiag_min:.2e}  {op.nnz / op.shape[0]:.2f}/row",
            flush=True,
        )
    return rows


def section_certify(args):
    from scipy.linalg import eigh

    from torch_lbo.spectral import _stiffness_and_mass

    meshes = {"icosphere 642": icosphere(3)}
    if not args.quick:
        meshes["icosphere 2562"] = icosphere(4)
        meshes["random 2562"] = random_sphere(2562)
    rows = []
    for mname, (v, f) in meshes.items():
        ops = {
            "cotan": CotanLaplacian(v, f),
            "compact W": torch_lbo.diffusion_operator(v, f),
            "eq14 symmetric": torch_lbo.diffusion_operator(v, f, method="eq14-symmetric", progress=False),
        }
        for oname, op in ops.items():
            a, mass, t_eff = _stiffness_and_mass(op)
            dense = np.maximum(eigh(a.toarray(), np.diag(mass), eigvals_only=True), 0)
            if t_eff is not None:
                dense = np.where(t_eff * dense < 0.99, -np.log1p(-np.minimum(t_eff * dense, 0.99)) / t_eff, dense)
            bad, worst = [], 0.0
            for k in range(1, 61):
                got = eigs(op, k).evals.numpy()
                # relative to each value, the zero one relative to the first nonzero (the dense
                # solver's zero is itself ~1e-13, not 0)
                err = np.abs(got - dense[:k]) / np.maximum(np.abs(dense[:k]), dense[1])
                worst = max(worst, float(err.max()))
                if err.max() > 1e-8:
                    bad.append(k)
            rows.append({"mesh": mname, "operator": oname, "wrong_k": bad, "worst_rel": worst})
            print(
                f"{mname:15s} {oname:15s} k = 1..60: wrong at {bad or 'none'} (worst relative {worst:.1e})", flush=True
            )
    return rows


def real_harmonics(l, x):
    from scipy.special import sph_harm_y

    theta = np.arccos(np.clip(x[:, 2], -1, 1))
    phi = np.arctan2(x[:, 1], x[:, 0])
    cols = []
    for m in range(-l, l + 1):
        y = sph_harm_y(l, abs(m), theta, phi)
        cols.append(np.sqrt(2) * (y.imag if m < 0 else y.real) if m != 0 else y.real)
    return np.stack(cols, 1)


def principal_angle(a, b, mass):
    def orth(x):
        g = x.T @ (mass[:, None] * x)
        return x @ np.linalg.inv(np.linalg.cholesky(g)).T

    s = np.linalg.svd(orth(a).T @ (mass[:, None] * orth(b)), compute_uv=False)
    return float(np.arccos(np.clip(s.min(), -1, 1)))


def section_basis(args):
    out = {"sphere": [], "angles": [], "convergence": [], "open": []}
    meshes = {"random 2562": random_sphere(2562)}
    if not args.quick:
        meshes.update({"random 10242": random_sphere(10242), "jittered 10242": jittered(5)})
    for name, (v, f) in meshes.items():
        basis, secs = timed(eigs, v, f, k=49)
        err = spectrum_error(basis.evals.numpy())
        row = {"mesh": name, "p2": err, "seconds": secs, "certified": basis.certified}
        if name.endswith("10242"):
            start, angles = 0, []
            for l in range(7):
                cols = slice(start, start + 2 * l + 1)
                angles.append(principal_angle(real_harmonics(l, v), basis.evecs.numpy()[:, cols], basis.mass.numpy()))
                start += 2 * l + 1
            row["max_angle_rad"] = max(angles)
            row["angles"] = angles
        out["sphere"].append(row)
        print(
            f"P2 sphere {name:15s} max rel error (49) {err:.2e}  {secs:.1f} s"
            + (f"  worst cluster angle {row['max_angle_rad']:.1e} rad" if "angles" in row else ""),
            flush=True,
        )
    # non-spherical surfaces: error against a finer P2 solve, per 4x vertices
    levels = (2, 3, 4) if args.quick else (2, 3, 4, 5)
    ref_level = levels[-1] + 1
    scale = np.array([1.5, 1.0, 0.6])
    surfaces = {
        "ellipsoid": lambda s: (icosphere(s)[0] * scale, icosphere(s)[1]),
        "torus": lambda s: torus(12 * 2 ** (s - 1), 6 * 2 ** (s - 1)),
    }
    for sname, make in surfaces.items():
        rv, rf = make(ref_level)
        ref = eigs(rv, rf, k=25).evals.numpy()[1:]
        errs = []
        for s in levels:
            v, f = make(s)
            errs.append(float(np.abs(eigs(v, f, k=25).evals.numpy()[1:] / ref - 1).max()))
        rates = [errs[i] / errs[i + 1] for i in range(len(errs) - 1)]
        out["convergence"].append(
            {
                "surface": sname,
                "vertices": [len(make(s)[0]) for s in levels],
                "reference_vertices": len(rv),
                "errors": errs,
                "ratios_per_4x": rates,
            }
        )
        print(
            f"P2 {sname:9s} error vs {len(rv)}-vertex reference: "
            + ", ".join(f"{e:.1e}" for e in errs)
            + "  ratios per 4x: "
            + ", ".join(f"{r:.1f}" for r in rates),
            flush=True,
        )
    # open surfaces: Neumann
    hemi_exact = np.concatenate([[l * (l + 1.0)] * (l + 1) for l in range(6)])[:16]
    sizes = (400, 1600) if args.quick else (400, 1600, 6400)
    for label, z0 in (("hemisphere", 0.0), ("cap z > 0.3", 0.3)):
        ref = None
        if z0 != 0.0:
            rv, rf = cap(z0, 4 * sizes[-1], int(8 * np.sqrt(4 * sizes[-1]) / 3))
            ref = eigs(rv, rf, k=16).evals.numpy()
        errs, cot = [], []
        for n in sizes:
            v, f = cap(z0, n, int(8 * np.sqrt(n) / 3)) if z0 else cap(0.0, n, int(8 * np.sqrt(n) / 3))
            target = hemi_exact if ref is None else ref
            errs.append(float(np.abs(eigs(v, f, k=16).evals.numpy()[1:] / target[1:] - 1).max()))
            cot.append(float(np.abs(eigs(CotanLaplacian(v, f), 16).evals.numpy()[1:] / target[1:] - 1).max()))
        rates = [errs[i] / errs[i + 1] for i in range(len(errs) - 1)]
        out["open"].append({"surface": label, "sizes": list(sizes), "p2": errs, "cotan": cot, "ratios_per_4x": rates})
        print(
            f"P2 Neumann {label:12s} ({'exact' if ref is None else 'fine reference'}): "
            + ", ".join(f"{e:.1e}" for e in errs)
            + "  ratios per 4x: "
            + ", ".join(f"{r:.1f}" for r in rates)
            + "  cotan: "
            + ", ".join(f"{e:.1e}" for e in cot),
            flush=True,
        )
    return out


def local_interpolant(points, values, normals, queries, degree=4, neighbours=None):
    """values (V, C) at ``points`` (V, 3) evaluated at ``queries`` (Q, 3) by a local polynomial fit
    of ``degree`` over the query's nearest points (default about 2.2x the number of monomials), in
    the tangent plane of the nearest point's normal, weights (1 - d/eps)^4: O(h^(degree+1)), the
    same for every method, so that the comparison is not limited by the interpolation. Degree 4,
    not 2: the quadratic fit's own error on the benchmark's tori at t = 0.5 (6.4e-4-6.8e-4,
    measured by interpolating a 10k-vertex reference) was as large as the P2 differences it was
    measuring; degree 4 brings it to 0.8e-4 (printed as ``floor`` by section_hks)."""
    from scipy.spatial import cKDTree

    from torch_lbo.mesh.geometry import monomial_exponents, monomials, tangent_basis

    expo = monomial_exponents(degree)
    k = neighbours or int(np.ceil(2.2 * len(expo)))
    dist, idx = cKDTree(points).query(queries, k=k)
    e1, e2 = tangent_basis(normals[idx[:, 0]])
    rel = points[idx] - queries[:, None]
    eps = 1.1 * dist.max(1, keepdims=True)
    u, v = np.einsum("qki,qi->qk", rel, e1) / eps, np.einsum("qki,qi->qk", rel, e2) / eps
    root = (1 - dist / eps) ** 2  # square root of the weights
    design = monomials(u, v, expo) * root[..., None]  # (Q, k, M)
    rhs = values[idx] * root[..., None]  # (Q, k, C)
    q, r = np.linalg.qr(design)  # least squares by QR: the degree-4 normal equations lose digits
    sol = np.linalg.solve(r, np.einsum("qkm,qkc->qmc", q, rhs))  # (Q, M, C)
    return sol[:, 0]  # the fit's value at the query (u = v = 0)


def p2_field_at(mesh, vectors, queries, newton=8):
    """(Q, k) the P2 fields with node values ``vectors`` (V + E, k) on ``mesh`` (a
    :class:`torch_lbo.fem.p2.P2Mesh`) at the points of its curved surface nearest ``queries``
    (Q, 3): the element is the flat triangle, among those at the query's 3 nearest vertices, whose
    barycentric coordinates of the query are the most inside; then Gauss-Newton on the element's
    quadratic map x(xi). No interpolation of vertex values: the discrete solution itself, where
    :func:`local_interpolant` carries vertex values (the HKS section's check of its floor)."""
    from scipy.spatial import cKDTree

    from torch_lbo.fem.p2 import shape_functions

    n = mesh.n_vertices
    faces = mesh.elements[:, :3]
    verts = mesh.nodes[:n]
    _, near = cKDTree(verts).query(queries, k=3)
    order = np.argsort(faces.ravel(), kind="stable")
    start = np.searchsorted(faces.ravel()[order], np.arange(n + 1))
    best = np.empty(len(queries), dtype=np.int64)
    for q, around in enumerate(near):
        cand = np.unique(np.concatenate([order[start[a] : start[a + 1]] // 3 for a in around]))
        bary = trimesh.triangles.points_to_barycentric(verts[faces[cand]], np.repeat(queries[q : q + 1], len(cand), 0))
        best[q] = cand[np.argmax(bary.min(axis=1))]
    nodes = mesh.nodes[mesh.elements[best]]  # (Q, 6, 3)
    xi = trimesh.triangles.points_to_barycentric(verts[faces[best]], queries)[:, 1:]
    for _ in range(newton):
        val, grad = shape_functions(np.column_stack([1 - xi.sum(1), xi]))  # (Q, 6), (Q, 6, 2)
        x = np.einsum("qa,qai->qi", val, nodes)
        jac = np.einsum("qad,qai->qid", grad, nodes)
        step = np.linalg.solve(
            np.einsum("qid,qie->qde", jac, jac), np.einsum("qid,qi->qd", jac, queries - x)[..., None]
        )[..., 0]
        xi = xi + step
    val = shape_functions(np.column_stack([1 - xi.sum(1), xi]))[0]
    return np.einsum("qa,qak->qk", val, vectors[mesh.elements[best]])


def section_hks(args):
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import remeshing

    from torch_lbo.mesh.geometry import vertex_normals

    rng = np.random.default_rng(args.shape_seed)
    k = 64
    gap = 0.2  # both bases end at a gap (eigs' cluster_gap): a cut through a cluster is no property of the surface
    times = np.array([0.02, 0.1, 0.5])  # short, medium, long, on shapes scaled to area 4 pi
    per_family = 1 if args.quick else 2
    rows = []

    def rel(a, b):
        return (np.sqrt(((a - b) ** 2).mean(0)) / np.sqrt((b**2).mean(0))).tolist()

    def fmt(x):
        return ", ".join(f"{y:.1e}" for y in x)

    for kind in range(5):
        for s in range(per_family):
            shape = remeshing.random_shape(kind, rng)
            meshes = {m: remeshing.mesh_shape(shape, m, 3, np.random.default_rng(s)) for m in ("regular", "random")}
            meshes["fine"] = remeshing.mesh_shape(shape, "regular", 5, np.random.default_rng(s))
            scale = np.sqrt(4 * np.pi / trimesh.Trimesh(*meshes["regular"], process=False).area)
            (vr, fr), (vx, fx), (vf, ff) = ((v * scale, f) for v, f in meshes.values())
            nr, nf = vertex_normals(vr, fr), vertex_normals(vf, ff)
            row = {"kind": int(kind), "vertices": [len(vr), len(vx), len(vf)]}
            # a 10k-vertex P2 reference: what the interpolant itself loses (its floor) and each
            # meshing's own error
            href = torch_lbo.spectral.hks(*eigs(vf, ff, k=k, cluster_gap=gap), torch.as_tensor(times)).numpy()
            ref_r, ref_x = local_interpolant(vf, href, nf, vr), local_interpolant(vf, href, nf, vx)
            row["floor"] = rel(local_interpolant(vr, ref_r, nr, vx), ref_x)
            # the regular meshing's P2 basis as eigs builds it, with its edge-node values kept
            basis = p2_eigenbasis(vr, fr, k, cluster_gap=gap)
            bases = {
                "p2": (
                    (torch.from_numpy(basis.values), torch.from_numpy(basis.vectors)),
                    eigs(vx, fx, k=k, cluster_gap=gap),
                ),
                "cotan": tuple(eigs(CotanLaplacian(v, f), k, cluster_gap=gap) for v, f in ((vr, fr), (vx, fx))),
            }
            for name, (on_regular, on_random) in bases.items():
                hr = torch_lbo.spectral.hks(*on_regular, torch.as_tensor(times)).numpy()
                hx = torch_lbo.spectral.hks(*on_random, torch.as_tensor(times)).numpy()
                row[name] = rel(hx, local_interpolant(vr, hr, nr, vx))
                row[name + "_vs_reference"] = [rel(hr, ref_r), rel(hx, ref_x)]
                if name == "p2":
                    # against the regular meshing's own P2 field at the random vertices (no interpolation)
                    phi = torch.from_numpy(p2_field_at(basis.mesh, basis.full, vx))
                    field = torch_lbo.spectral.hks(torch.from_numpy(basis.values), phi, torch.as_tensor(times))
                    row["p2_field"] = rel(hx, field.numpy())
            row["ratio"] = (np.array(row["p2"]) / np.array(row["cotan"])).tolist()
            row["ratio_p2_field"] = (np.array(row["p2_field"]) / np.array(row["cotan"])).tolist()
            rows.append(row)
            print(
                f"HKS kind {kind}: regular vs random, relative rms at t = {times.tolist()}: P2 {fmt(row['p2'])}"
                f"  cotan {fmt(row['cotan'])}  ratio "
                + ", ".join(f"{x:.3f}" for x in row["ratio"])
                + "  (the regular meshing's P2 field at the random vertices instead of the interpolant: "
                + ", ".join(f"{x:.3f}" for x in row["ratio_p2_field"])
                + f"; interpolant floor {fmt(row['floor'])}; P2 against the reference, regular "
                f"{fmt(row['p2_vs_reference'][0])}, random {fmt(row['p2_vs_reference'][1])})",
                flush=True,
            )
    ratios = np.array([r["ratio"] for r in rows])
    per_time = np.median(ratios, axis=0)
    print(
        "HKS P2 / cotan difference, median per time: "
        + ", ".join(f"{x:.3f}" for x in per_time)
        + f"; worst {ratios.max():.3f}; cells <= 0.1: {(ratios <= 0.1).sum()} of {ratios.size}"
    )
    return {
        "rows": rows,
        "median_ratio_per_time": per_time.tolist(),
        "worst_ratio": float(ratios.max()),
        "cells_within_tenth": int((ratios <= 0.1).sum()),
        "cells_within_tenth_p2_field": int((np.array([r["ratio_p2_field"] for r in rows]) <= 0.1).sum()),
    }


def section_nodes(args):
    """P2 edge nodes from cubic and (the default) quartic height fits: node error and P2 area."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import remeshing

    from torch_lbo.experiments import lattice_torus
    from torch_lbo.fem.nodes import edge_nodes
    from torch_lbo.fem.p2 import p2_matrices, p2_mesh

    def sphere_dist(x):
        return np.linalg.norm(x, axis=1) - 1.0

    def torus_dist(R, r):
        return lambda x: np.hypot(np.hypot(x[:, 0], x[:, 1]) - R, x[:, 2]) - r

    tor = {"kind": "torus", "R": 1.0, "r": 0.35}
    sphere_area, torus_area = 4 * np.pi, 4 * np.pi**2 * 1.0 * 0.35
    cases = [
        ("sphere, icosphere 642", icosphere(3), sphere_dist, sphere_area),
        ("sphere, random 642", random_sphere(642), sphere_dist, sphere_area),
        ("sphere, random 2,562", random_sphere(2562), sphere_dist, sphere_area),
    ]
    for meshing in ("regular", "random", "anisotropic"):
        for size in (3,) if args.quick else (3, 4):
            v, f = remeshing.mesh_shape(tor, meshing, size, np.random.default_rng(0))
            cases.append(
                (f"torus R 1 r 0.35, remeshing {meshing} {len(v):,}", (v, f), torus_dist(1.0, 0.35), torus_area)
            )
    # the elongated ellipsoid of the HKS section's hardest cell (sharp tips, sparse there in the
    # radial regular meshing): radial distance |x| - r(x / |x|) (>= the distance), area against a
    # 10,242-vertex P2 surface of the default nodes
    ell = {"kind": "radial", "axes": np.array([1.68, 0.71, 0.75]), "bumps": None}

    def ell_dist(x):
        n = np.linalg.norm(x, axis=1)
        return n - remeshing.radius(ell, x / n[:, None])

    vf, ff = remeshing.mesh_shape(ell, "regular", 5, np.random.default_rng(0))
    ell_area = float(p2_matrices(p2_mesh(vf, ff))[1].sum())
    for meshing in ("regular", "random"):
        for size in (3,) if args.quick else (3, 4):
            v, f = remeshing.mesh_shape(ell, meshing, size, np.random.default_rng(0))
            cases.append((f"ellipsoid 1.68/0.71/0.75, {meshing} {len(v):,}", (v, f), ell_dist, ell_area))
    for nu, nv, r in ((36, 18, 0.4), (48, 24, 0.4), (20, 20, 0.5), (30, 30, 0.3), (36, 9, 0.4), (100, 10, 0.2)):
        cases.append(
            (
                f"torus lattice {nu} x {nv}, R 1 r {r}",
                lattice_torus(nu, nv, 1.0, r),
                torus_dist(1.0, r),
                4 * np.pi**2 * r,
            )
        )
    rows = []
    print(f"{'mesh':44s} {'deg':>3s} {'node rms':>9s} {'node max':>9s} {'area err':>10s}", flush=True)
    for name, (v, f), dist, area in cases:
        for degree in (3, 4):
            nodes = edge_nodes(v, f, degree=degree)
            d = np.abs(dist(nodes.points))
            _, mass = p2_matrices(p2_mesh(v, f, nodes))
            err = float(mass.sum()) / area - 1.0
            rows.append(
                {
                    "mesh": name,
                    "degree": degree,
                    "node_rms": float(np.sqrt((d**2).mean())),
                    "node_max": float(d.max()),
                    "area_error": err,
                }
            )
            r = rows[-1]
            print(f"{name:44s} {degree:3d} {r['node_rms']:9.1e} {r['node_max']:9.1e} {err:+10.1e}", flush=True)
    return rows


def section_cost(args):
    from scipy.sparse.linalg import eigsh

    out = {}
    big = icosphere(5 if args.quick else 7)
    (_, _), t_rob = timed(robust, *big)
    _, t_ours = timed(torch_lbo.diffusion_operator, *big)
    (_, _), t_rob2 = timed(robust, *big)
    out["compact_build_over_robust"] = t_ours / min(t_rob, t_rob2)
    print(
        f"compact W build, {len(big[0])} vertices: {out['compact_build_over_robust']:.2f}x robust-laplacian "
        f"({t_ours:.2f} s vs {min(t_rob, t_rob2):.2f} s)",
        flush=True,
    )
    v, f = icosphere(4 if args.quick else 5)
    k = 128

    def cotan_eigs():
        stiff, mass = igl_cotan(v, f)
        return eigsh(sp.csc_matrix(stiff), k=k, M=sp.diags(mass).tocsc(), sigma=-1e-8)

    _, t_cot = timed(cotan_eigs)
    _, t_p2 = timed(eigs, v, f, k=k)
    _, t_cot2 = timed(cotan_eigs)
    out["p2_eigs_over_cotan_eigsh"] = t_p2 / min(t_cot, t_cot2)
    print(
        f"P2 eigs k={k}, {len(v)} vertices: {out['p2_eigs_over_cotan_eigsh']:.2f}x cotan + eigsh "
        f"({t_p2:.1f} s vs {min(t_cot, t_cot2):.1f} s)",
        flush=True,
    )
    if args.big:
        v, f = icosphere(7)
        basis, t = timed(eigs, v, f, k=k, progress=True)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        out["p2_163842"] = {
            "seconds": t,
            "peak_gib": peak,
            "error49": spectrum_error(basis.evals.numpy()[:49]),
            "certified": basis.certified,
        }
        print(
            f"P2 eigs k={k}, {len(v)} vertices: {t:.0f} s, peak RSS {peak:.1f} GiB, "
            f"first-49 error {out['p2_163842']['error49']:.1e}, certified {basis.certified}",
            flush=True,
        )
    return out


SECTIONS = {
    "spectrum": section_spectrum,
    "robust": section_robust,
    "certify": section_certify,
    "basis": section_basis,
    "hks": section_hks,
    "cost": section_cost,
    "nodes": section_nodes,
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sections", nargs="+", default=list(SECTIONS), choices=list(SECTIONS))
    ap.add_argument("--quick", action="store_true", help="smaller meshes (a few minutes in all)")
    ap.add_argument("--eq14", action="store_true", help="add eq. (14) symmetric to the spectrum table (slow)")
    ap.add_argument("--big", action="store_true", help="P2 eigs k=128 on 163,842 vertices in the cost section")
    ap.add_argument(
        "--shape-seed", type=int, default=1, help="the hks section's draw of shapes (other shapes of the same families)"
    )
    ap.add_argument("--out", help="write the results as JSON here")
    args = ap.parse_args(argv)
    torch.set_num_threads(max(1, torch.get_num_threads()))
    results = {}
    for name in args.sections:
        print(f"== {name}", flush=True)
        results[name] = SECTIONS[name](args)
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main()
