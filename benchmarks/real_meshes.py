"""The default operator on a real mesh and generated hostile meshes: wild values and retriangulation.

1. Wild values: per mesh, the vertices whose |H| = |Lx|/2 exceeds 10x the 99th percentile of
   cotan's |H| on the same mesh, for cotan, the default operator (local fit, GMLS order 4) and
   eq. (14) (``method="eq14", geodesic="euclidean"``), and the non-finite entries of each.
2. Retriangulation: the bunny and three smooth surfaces (an ellipsoid, a lattice torus, a sphere
   with bumps), (a) subdivided 1-to-4 with a tangential
   jitter of the new vertices and (b) decimated to half its faces (``fast_simplification``, if
   installed). The signed H = (Lx/2) . n (n: the original vertex normal) at the ORIGINAL vertices
   is compared: |dH| / median |H| per method, its median and 95th percentile (the subdivided mesh keeps the original
   vertices as its first vertices; the decimated mesh's Lx/2 is interpolated to them
   barycentrically at the closest point).

    PYTHONPATH=. OMP_NUM_THREADS=1 python benchmarks/real_meshes.py [--quick]
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from torch_lbo import LocalizedLBO, load_mesh
from torch_lbo.baselines import CotanLaplacian
from torch_lbo.experiments import lattice_torus, random_sphere

BUNNY = Path(__file__).resolve().parents[1] / "tests" / "data" / "bunny_small.ply"
METHODS = ("cotan", "default", "eq14")


def mean_curvature_vectors(method: str, v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(V, 3) Lx / 2 of the method on the mesh."""
    if method == "cotan":
        op = CotanLaplacian(v, f)
    elif method == "default":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the per-row order fallback warns; counted below
            op = LocalizedLBO(v, f, progress=False)
    elif method == "eq14":
        op = LocalizedLBO(v, f, method="eq14", geodesic="euclidean", progress=False)
    else:
        raise ValueError(method)
    return op(torch.from_numpy(v)).numpy() / 2.0


def default_levels(v: np.ndarray, f: np.ndarray) -> str:
    """Rows of the default operator at order 4 or more (6 on boundary rows) / 2 / 0 (fallback)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lev = LocalizedLBO(v, f, progress=False).row_order.numpy()
    return " / ".join(str(int(c)) for c in ((lev >= 4).sum(), (lev == 2).sum(), (lev == 0).sum()))


# ---------------------------------------------------------------- meshes


def _clean(v, f):
    m = trimesh.Trimesh(v, f, process=True)
    m.remove_unreferenced_vertices()
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def _subdivided(mesh, edge):
    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=edge)
    return _clean(v, f)


def bunny():
    m = load_mesh(BUNNY)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def scan_sphere(sub=4, holes=0.03, noise=0.004, seed=0):
    """Icosphere with a fraction of its faces removed (holes) and Gaussian noise on the vertices."""
    rng = np.random.default_rng(seed)
    m = trimesh.creation.icosphere(subdivisions=sub)
    f = np.asarray(m.faces)
    f = f[rng.random(len(f)) >= holes]
    v = np.asarray(m.vertices) + noise * rng.standard_normal(m.vertices.shape)
    return _clean(v, f)


def folded_sheet(h=0.025, gap=0.06, length=1.0, width=0.75):
    """A hairpin: two flat sheets ``gap`` apart joined by a half cylinder of diameter ``gap``."""
    r = gap / 2
    total = 2 * length + np.pi * r
    s = np.linspace(0.0, total, round(total / h) + 1)
    y = np.linspace(0.0, width, round(width / h) + 1)
    x = np.where(s < length, length - s, 0.0)
    z = np.full_like(s, -r)
    arc = (s >= length) & (s <= length + np.pi * r)
    th = (s[arc] - length) / r
    x[arc], z[arc] = -r * np.sin(th), -r * np.cos(th)
    top = s > length + np.pi * r
    x[top], z[top] = s[top] - length - np.pi * r, r
    ns, ny = len(s), len(y)
    v = np.column_stack([np.repeat(x, ny), np.tile(y, ns), np.repeat(z, ny)])
    i, j = np.meshgrid(np.arange(ns - 1), np.arange(ny - 1), indexing="ij")
    a = (i * ny + j).ravel()
    f = np.concatenate([np.stack([a, a + ny, a + ny + 1], 1), np.stack([a, a + ny + 1, a + 1], 1)])
    return v, f.astype(np.int64)


def ellipsoid(sub=4):
    m = trimesh.creation.icosphere(subdivisions=sub)
    return np.asarray(m.vertices) * np.array([1.0, 0.8, 0.6]), np.asarray(m.faces, dtype=np.int64)


def onto_torus(p, big=1.0, small=0.4):
    """Closest point on the torus (R, r) = (big, small)."""
    rho = np.maximum(np.hypot(p[:, 0], p[:, 1]), 1e-300)
    centre = np.stack([big * p[:, 0] / rho, big * p[:, 1] / rho, np.zeros(len(p))], 1)
    d = p - centre
    return centre + small * d / np.linalg.norm(d, axis=1, keepdims=True)


#: a sphere with bumps, r(d) = 1 + 0.08 mean_j cos(5 d . a_j) (the remeshing benchmark's bumps5)
_BUMP_DIRS = np.array([[1.0, 0.0, 0.0], [0.0, 0.6, 0.8], [0.48, -0.64, 0.6]])


def _bump_radius(d):
    return 1.0 + 0.08 * np.cos(5.0 * d @ _BUMP_DIRS.T).mean(1)


def bumpy_sphere(sub=4):
    m = trimesh.creation.icosphere(subdivisions=sub)
    d = np.asarray(m.vertices)
    return d * _bump_radius(d)[:, None], np.asarray(m.faces, dtype=np.int64)


def onto_bumps(p):
    """Radial projection onto the bumpy sphere."""
    d = p / np.linalg.norm(p, axis=1, keepdims=True)
    return d * _bump_radius(d)[:, None]


def hostile_meshes(quick: bool) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    torus = trimesh.creation.torus(1.0, 0.3, major_sections=16, minor_sections=8)
    out = {
        "bunny_small.ply (real scan, decimated)": bunny(),
        "scan-like: icosphere 4, 3% faces removed, noise 0.004": scan_sphere(),
        "CAD: box, sharp edges (subdivided, edge 0.1)": _subdivided(trimesh.creation.box(extents=[1, 1, 1]), 0.1),
        "CAD: capped cylinder (edge 0.1)": _subdivided(
            trimesh.creation.cylinder(radius=0.5, height=1.0, sections=24), 0.1
        ),
        "thin plate 2 x 2 x 0.08 (edge 0.05)": _subdivided(
            trimesh.creation.box(extents=[2, 2, 0.08]), 0.1 if quick else 0.05
        ),
        "folded sheet: gap 0.06, edge 0.025": folded_sheet(h=0.05 if quick else 0.025),
        "coarse torus 16 x 8": (np.asarray(torus.vertices), np.asarray(torus.faces, dtype=np.int64)),
        "random-point sphere 2000 (slivers)": random_sphere(2000, seed=1),
    }
    return out


# ---------------------------------------------------------------- tables


def wild_table(quick: bool) -> str:
    lines = [
        "| mesh | V | cotan p99 / max abs H | wild: cotan / default / eq. (14) | "
        "max abs H: default / eq. (14) | non-finite: default / eq. (14) | default levels 4+ / 2 / 0 | seconds |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, (v, f) in hostile_meshes(quick).items():
        t0 = time.perf_counter()
        hn = {m: mean_curvature_vectors(m, v, f) for m in METHODS}
        ab = {m: np.linalg.norm(hn[m], axis=1) for m in METHODS}
        finite_c = ab["cotan"][np.isfinite(ab["cotan"])]
        p99 = float(np.percentile(finite_c, 99))
        wild = {m: int((~np.isfinite(ab[m]) | (ab[m] > 10 * p99)).sum()) for m in METHODS}
        bad = {m: int((~np.isfinite(hn[m])).any(axis=1).sum()) for m in METHODS}
        lines.append(
            f"| {name} | {len(v)} | {p99:.3g} / {finite_c.max():.3g} | "
            f"{wild['cotan']} / {wild['default']} / {wild['eq14']} | "
            f"{np.nanmax(ab['default']):.3g} / {np.nanmax(ab['eq14']):.3g} | {bad['default']} / {bad['eq14']} | "
            f"{default_levels(v, f)} | {time.perf_counter() - t0:.1f} |"
        )
        print(lines[-1], flush=True)
    return "\n".join(lines)


def subdivide_jitter(v, f, amount=0.2, seed=0, place="chord"):
    """1-to-4 subdivision; new (midpoint) vertices moved tangentially by up to ``amount`` x their edge.

    ``place``: where a new vertex starts before the jitter: "chord" (the edge midpoint, as
    ``trimesh.remesh.subdivide``: the new mesh is the old polyhedron), "hermite" (the midpoint of
    the cubic Hermite curve along the edge whose tangents are normal to the end vertex normals,
    ``(a+b)/2 + (t_a - t_b)/8``, an estimate of the smooth surface) or a callable
    projecting points onto a known surface (applied after the jitter).
    """
    rng = np.random.default_rng(seed)
    n = len(v)
    nv, nf = trimesh.remesh.subdivide(v, f)
    nv = np.array(nv, dtype=np.float64)
    if place == "hermite":
        normals0 = np.asarray(trimesh.Trimesh(v, f, process=False).vertex_normals)
        # subdivide appends one midpoint per unique edge: recover the edge of each from positions
        edges = trimesh.Trimesh(v, f, process=False).edges_unique
        mids = v[edges].mean(1)
        _, which = cKDTree(mids).query(nv[n:])
        a, b = edges[which, 0], edges[which, 1]
        e, na, nb = v[b] - v[a], normals0[a], normals0[b]
        # P(1/2) = (a+b)/2 + (t_a - t_b)/8 with t_x = e - (e . n_x) n_x
        nv[n:] += ((e * nb).sum(1, keepdims=True) * nb - (e * na).sum(1, keepdims=True) * na) / 8
    m = trimesh.Trimesh(nv, nf, process=False)
    normals = np.asarray(m.vertex_normals)
    edge = np.asarray(m.edges_unique_length).mean()
    d = rng.uniform(-1, 1, (len(nv) - n, 3)) * amount * edge
    nn = normals[n:]
    d -= (d * nn).sum(1, keepdims=True) * nn
    nv[n:] += d
    if callable(place):
        nv[n:] = place(nv[n:])
    return nv, np.asarray(nf, dtype=np.int64)


def onto_ellipsoid(p, axes=(1.0, 0.8, 0.6)):
    """Radial projection onto the ellipsoid (x/a)^2 + (y/b)^2 + (z/c)^2 = 1."""
    return p / np.sqrt(((p / np.asarray(axes)) ** 2).sum(1))[:, None]


def decimate(v, f, reduction=0.5):
    import fast_simplification

    dv, df = fast_simplification.simplify(v.astype(np.float32), f.astype(np.int32), target_reduction=reduction)
    return _clean(np.asarray(dv, dtype=np.float64), np.asarray(df, dtype=np.int64))


def at_original(v0, vr, fr, hn_r, n_orig):
    """(n_orig, 3) the retriangulated mesh's Lx/2 at the original vertices."""
    if len(vr) >= n_orig and np.allclose(vr[:n_orig], v0[:n_orig], atol=0):
        return hn_r[:n_orig]
    # closest point among the faces around the 4 nearest retriangulated vertices (no rtree needed)
    _, near = cKDTree(vr).query(v0, k=4)
    incident = [[] for _ in range(len(vr))]
    for t, face in enumerate(fr):
        for i in face:
            incident[i].append(t)
    width = max(len(x) for x in incident)
    table = np.array([x + [x[0]] * (width - len(x)) for x in incident], dtype=np.int64)
    cand = table[near].reshape(len(v0), -1)  # (P, 4 * width)
    pts = np.repeat(v0, cand.shape[1], axis=0)
    tris = vr[fr[cand.ravel()]]
    closest = trimesh.triangles.closest_point(tris, pts).reshape(len(v0), -1, 3)
    best = np.argmin(((closest - v0[:, None]) ** 2).sum(-1), axis=1)
    tri = cand[np.arange(len(v0)), best]
    point = closest[np.arange(len(v0)), best]
    bary = trimesh.triangles.points_to_barycentric(vr[fr[tri]], point)
    return np.einsum("pk,pkd->pd", bary, hn_r[fr[tri]])


def retriangulation_table(quick: bool) -> str:
    try:
        import fast_simplification  # noqa: F401

        have_decimator = True
    except ImportError:
        have_decimator = False
    lines = [
        "| mesh | retriangulation | V before / after | abs dH / median abs H, median (95th percentile): cotan "
        "| default | eq. (14) |",
        "|---|---|---|---|---|---|",
    ]
    for name, ((v, f), smooth) in retriangulated_surfaces(quick).items():
        normals = np.asarray(trimesh.Trimesh(v, f, process=False).vertex_normals)
        base = {m: (mean_curvature_vectors(m, v, f) * normals).sum(1) for m in METHODS}
        smooth_label = "Hermite edge midpoints" if smooth == "hermite" else "new vertices on the surface"
        variants = {
            "1-to-4 (chord midpoints) + tangential jitter 0.2": subdivide_jitter(v, f),
            f"1-to-4 ({smooth_label}) + tangential jitter 0.2": subdivide_jitter(v, f, place=smooth),
        }
        if have_decimator:
            variants["decimated to 50% (fast_simplification)"] = decimate(v, f)
        for label, (vr, fr) in variants.items():
            cells = []
            for m in METHODS:
                hn = at_original(v, vr, fr, mean_curvature_vectors(m, vr, fr), len(v))
                h = (hn * normals).sum(1)
                rel = np.abs(h - base[m]) / np.median(np.abs(base[m]))
                cells.append(f"{np.median(rel):.3g} ({np.percentile(rel, 95):.3g})")
            lines.append(f"| {name} | {label} | {len(v)} / {len(vr)} | " + " | ".join(cells) + " |")
            print(lines[-1], flush=True)
    if not have_decimator:
        lines.append("")
        lines.append("(decimation skipped: `fast_simplification` not installed)")
    return "\n".join(lines)


def retriangulated_surfaces(quick: bool) -> dict:
    """name -> ((v, f), where a refinement's new vertices go: "hermite" or a projection)."""
    sub = 3 if quick else 4
    return {
        "bunny_small.ply": (bunny(), "hermite"),
        f"ellipsoid 1 x 0.8 x 0.6 (icosphere {sub})": (ellipsoid(sub), onto_ellipsoid),
        "torus R 1, r 0.4 (64 x 24 lattice)": (lattice_torus(64, 24, 1.0, 0.4), onto_torus),
        f"sphere with bumps of frequency 5 (icosphere {sub})": (bumpy_sphere(sub), onto_bumps),
    }


def min_radius_table(multiples: list[float], quick: bool = False) -> str:
    """The retriangulation table's meshes with ``LocalizedLBO(min_radius=rho)``, rho in mean edge
    lengths of the original (0: the default): median (95th percentile) of |dH| / median |H| for the
    chord refinement, the refinement onto the surface (bunny: Hermite) and the decimation
    (docs/local-fit.md)."""
    lines = ["| mesh | rho (edges) | chord | onto the surface | decimated |", "|---|---|---|---|---|"]
    for name, ((v, f), smooth) in retriangulated_surfaces(quick).items():
        n0 = len(v)
        normals = np.asarray(trimesh.Trimesh(v, f, process=False).vertex_normals)
        edge = float(np.asarray(trimesh.Trimesh(v, f, process=False).edges_unique_length).mean())
        retri = [subdivide_jitter(v, f), subdivide_jitter(v, f, place=smooth), decimate(v, f)]
        for mult in multiples:
            kw = {"min_radius": mult * edge} if mult > 0 else {}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                h0 = (LocalizedLBO(v, f, progress=False, **kw)(torch.from_numpy(v)).numpy() / 2 * normals).sum(1)
                med, cells = np.median(np.abs(h0)), []
                for vr, fr in retri:
                    hr = LocalizedLBO(vr, fr, progress=False, **kw)(torch.from_numpy(vr)).numpy() / 2
                    rel = np.abs((at_original(v, vr, fr, hr, n0) * normals).sum(1) - h0) / med
                    cells.append(f"{np.median(rel):.3g} ({np.percentile(rel, 95):.3g})")
            lines.append(f"| {name} | {mult:g} | " + " | ".join(cells) + " |")
            print(lines[-1], flush=True)
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller thin plate, folded sheet and ellipsoid")
    ap.add_argument("--skip-wild", action="store_true")
    ap.add_argument("--skip-retriangulation", action="store_true")
    ap.add_argument(
        "--min-radius-edges",
        type=float,
        nargs="+",
        default=None,
        help="only the retriangulations with min_radius at these multiples of each mesh's mean edge (0: default)",
    )
    args = ap.parse_args(argv)
    if args.min_radius_edges:
        print("\n" + min_radius_table(args.min_radius_edges, args.quick))
        return
    torch.set_num_threads(1)
    if not args.skip_wild:
        print("Wild values: |H| above 10x cotan's 99th percentile of |H| on the same mesh\n")
        table = wild_table(args.quick)
        print("\n" + table + "\n")
    if not args.skip_retriangulation:
        print("Retriangulation: signed H at the original vertices, original vs retriangulated mesh\n")
        table = retriangulation_table(args.quick)
        print("\n" + table + "\n")


if __name__ == "__main__":
    main()
