"""Accuracy and build time of the GMLS operator of torch_lbo.fit.rows (issue #12).

Max relative error of the mean curvature H over every vertex (H = |L x| / 2 signed by the normal,
exact 1/R) on jittered icospheres, random-point spheres and an open spherical cap, against
pycompadre's GMLS (order 4, manifold, optional import) and robust-laplacian (build time) in the
same run. Timings are ratios within this run only.

    PYTHONPATH=. python benchmarks/bench_local_fit.py [--quick]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.sparse as sp
import trimesh

from torch_lbo.experiments import jittered_icosphere, random_sphere
from torch_lbo.fit.rows import fit_operator
from torch_lbo.mesh.geometry import boundary_vertices, vertex_normals


def spherical_cap(sub, max_polar_deg=65.0, seed=0):
    """Jittered icosphere restricted to the faces whose vertices all lie within the polar angle."""
    v, f = jittered_icosphere(sub, seed=seed)
    inside = v[:, 2] > np.cos(np.radians(max_polar_deg))
    f = f[inside[f].all(1)]
    used = np.unique(f)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(used.size)
    return v[used], remap[f]


def rel_error_h(lx, v):
    """|H - 1| on the unit sphere, H = |Lx|/2 positive where Lx points inward."""
    h = -np.sign((lx * v).sum(1)) * np.linalg.norm(lx, axis=1) / 2
    return np.abs(h - 1.0)


def ours(v, f):
    t = time.perf_counter()
    indptr, indices, values, level = fit_operator(v, f)
    dt = time.perf_counter() - t
    lap = sp.csr_matrix((values, indices, indptr), shape=(len(v), len(v)))
    return rel_error_h(lap @ v, v), dt, np.diff(indptr).mean(), np.diff(indptr).max(), level


def cotan_time(v, f):
    import robust_laplacian

    t = time.perf_counter()
    robust_laplacian.mesh_laplacian(np.ascontiguousarray(v), np.ascontiguousarray(f))
    return time.perf_counter() - t


_KOKKOS = []


def compadre(v, f):
    """pycompadre GMLS(4, manifold, curvature order 2), power weight 2, KNN epsilon multiplier 1.5."""
    try:
        import pycompadre
    except ImportError:
        return None
    if not _KOKKOS:
        _KOKKOS.append(pycompadre.KokkosParser())
    t = time.perf_counter()
    gmls = pycompadre.GMLS(4, 3, "QR", "MANIFOLD", "NO_CONSTRAINT", 2)
    gmls.setWeightingParameter(2)
    gmls.setWeightingType("power")
    helper = pycompadre.ParticleHelper(gmls)
    helper.generateKDTree(v)
    helper.generateNeighborListsFromKNNSearchAndSet(v, 4, 2, 1.5)
    helper.setReferenceOutwardNormalDirection(vertex_normals(v, f), True)
    gmls.addTargets(pycompadre.TargetOperation.LaplacianOfScalarPointEvaluation)
    gmls.generateAlphas(1, False)
    lx = np.column_stack(
        [
            helper.applyStencil(
                np.ascontiguousarray(v[:, c]), pycompadre.TargetOperation.LaplacianOfScalarPointEvaluation
            )
            for c in range(3)
        ]
    )
    dt = time.perf_counter() - t
    nl = helper.getNeighborLists()
    try:
        nn = nl.getTotalNeighborsOverAllLists() / len(v)
    except AttributeError:
        nn = float("nan")
    return rel_error_h(lx, v), dt, nn


def row(name, v, f, extra=None):
    e, dt, mean_nnz, max_nnz, level = ours(v, f)
    tc = cotan_time(v, f)
    c = compadre(v, f)
    lv = ", ".join(f"{k}:{n}" for k, n in zip(*np.unique(level, return_counts=True), strict=True))
    cells = [name, f"{len(v):,}", f"{e.max():.2e}", f"{mean_nnz:.1f} / {max_nnz}", f"{dt / tc:.1f}", lv]
    if c is None:
        cells += ["-", "-", "-"]
    else:
        cells += [f"{c[0].max():.2e}", f"{c[2]:.1f}", f"{c[1] / tc:.1f}"]
    print("| " + " | ".join(cells) + " |", flush=True)
    if extra is not None:
        extra(e, c)
    return e


def _subdivided(mesh, edge):
    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=edge)
    m = trimesh.Trimesh(v, f, process=True)
    return np.asarray(m.vertices), np.asarray(m.faces)


def hostile_meshes():
    """Sharp, thin, coarse, sliver and needle meshes (generated)."""
    out = {
        "box, sharp edges (subdivided)": _subdivided(trimesh.creation.box(extents=[1, 1, 1]), 0.1),
        "cylinder with caps": _subdivided(trimesh.creation.cylinder(radius=0.5, height=1.0, sections=24), 0.1),
        "thin plate (2 x 2 x 0.08, edge 0.04)": _subdivided(trimesh.creation.box(extents=[2, 2, 0.08]), 0.04),
    }
    for sub in (1, 2):
        m = trimesh.creation.icosphere(subdivisions=sub)
        out[f"icosphere {sub} (coarse)"] = (np.asarray(m.vertices), np.asarray(m.faces))
    m = trimesh.creation.torus(1.0, 0.3, major_sections=16, minor_sections=8)
    out["torus 16 x 8 (coarse)"] = (np.asarray(m.vertices), np.asarray(m.faces))
    m = trimesh.creation.torus(1.0, 0.05, major_sections=48, minor_sections=6)
    out["thin torus r = 0.05, 48 x 6"] = (np.asarray(m.vertices), np.asarray(m.faces))
    out["random sphere 2000 (slivers)"] = random_sphere(2000, 1)
    m = trimesh.creation.icosphere(subdivisions=4)
    v = np.asarray(m.vertices).copy()
    f = np.asarray(m.faces)
    rng = np.random.default_rng(2)
    e = f[rng.choice(len(f), 40, replace=False)][:, :2]
    v[e[:, 0]] = v[e[:, 1]] + 1e-6 * rng.standard_normal((40, 3))
    out["icosphere 4 with 40 needles"] = (v, f)
    return out


def hostile_table():
    """Wild values: vertices with |H| above 10x cotan's 99th percentile, ours adaptive and fixed order 4."""
    import robust_laplacian

    print(
        "\n| hostile mesh | V | cotan p99 / max abs H | cotan wild | order 4 fixed: max, wild |"
        " adaptive: p99, max, wild | levels 4+ / 2 / 0 | non-finite |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, (v, f) in hostile_meshes().items():
        lc, mass = robust_laplacian.mesh_laplacian(np.ascontiguousarray(v), np.ascontiguousarray(f))
        hc = np.linalg.norm(lc @ v, axis=1) / mass.diagonal() / 2
        thr = 10 * np.percentile(hc, 99)
        cells = [name, str(len(v)), f"{np.percentile(hc, 99):.3g} / {hc.max():.3g}", str(int((hc > thr).sum()))]
        for adaptive in (False, True):
            indptr, indices, values, level = fit_operator(v, f, adaptive=adaptive)
            lap = sp.csr_matrix((values, indices, indptr), shape=(len(v), len(v)))
            h = np.linalg.norm(lap @ v, axis=1) / 2
            if adaptive:
                cells.append(f"{np.percentile(h, 99):.3g}, {h.max():.3g}, {int((h > thr).sum())}")
                cells.append(
                    " / ".join(str(int(c)) for c in ((level >= 4).sum(), (level == 2).sum(), (level == 0).sum()))
                )
                cells.append(str(int((~np.isfinite(values)).sum())))
            else:
                cells.append(f"{h.max():.3g}, {int((h > thr).sum())}")
        print("| " + " | ".join(cells) + " |", flush=True)


def falls(errs):
    ratios = [f"{a / b:.1f}x" for a, b in zip(errs[:-1], errs[1:], strict=True)]
    return "| error falls per 4x vertices | | " + ", ".join(ratios) + " |"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small meshes only (about a minute)")
    ap.add_argument("--hostile-only", action="store_true", help="only the hostile-mesh table")
    args = ap.parse_args()
    if args.hostile_only:
        hostile_table()
        return
    subs = [4, 5] if args.quick else [4, 5, 6]
    rands = [8000, 32000] if args.quick else [8000, 32000, 128000]
    print(
        "| mesh | V | ours max rel err H | entries/row mean / max | ours build / robust-laplacian | levels |"
        " pycompadre max rel err | pycompadre neighbours | pycompadre time / robust-laplacian |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    errs = [row(f"jittered icosphere {s}", *jittered_icosphere(s)).max() for s in subs]
    print(falls(errs))
    errs = [row(f"random sphere {n}", *random_sphere(n)).max() for n in rands]
    print(falls(errs))

    v, f = spherical_cap(5 if args.quick else 6)
    bnd = np.zeros(len(v), dtype=bool)
    bnd[boundary_vertices(f)] = True
    adj = sp.csr_matrix((np.ones(3 * f.size), (np.repeat(f, 3, axis=1).ravel(), np.tile(f, (1, 3)).ravel())))
    near = (adj @ bnd.astype(float) > 0) & ~bnd
    near2 = adj @ (bnd | near).astype(float) > 0
    interior = ~(bnd | near2)

    def cap(e, c):
        line = f"cap: boundary {e[bnd].max():.2e}, near-boundary {e[near].max():.2e}, interior {e[interior].max():.2e}"
        line += f", boundary / interior {e[bnd].max() / e[interior].max():.1f}"
        if c is not None:
            line += f"; pycompadre boundary {c[0][bnd].max():.2e}, interior {c[0][interior].max():.2e}"
        print(line)

    row("spherical cap (polar < 65 deg)", v, f, extra=cap)
    if not args.quick:
        m = trimesh.creation.icosphere(subdivisions=7)
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
        tc = min(cotan_time(v, f) for _ in range(2))
        t = time.perf_counter()
        fit_operator(v, f)
        dt = time.perf_counter() - t
        print(f"icosphere 7 ({len(v):,} vertices): build {dt:.2f} s, robust-laplacian {tc:.2f} s, ratio {dt / tc:.1f}")
    hostile_table()


if __name__ == "__main__":
    main()
