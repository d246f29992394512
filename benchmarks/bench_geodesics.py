"""Compiled truncated balls (DGPC, exact windows, the default mix) against exact MMP per row, same run.

    python benchmarks/bench_geodesics.py [--quick] [--radius-h 11] [--exact-rows 150]
        [--dgpc-rows 0] [--seed 0] [--no-refinement]

Meshes (about 40k vertices each):

* ``ellipsoid``: icosphere subdivision 6 (40,962 vertices) scaled by (1, 0.6, 0.3);
* ``jittered``: the same icosphere, every vertex moved tangentially by up to 0.3 h at random
  and put back on the unit sphere;
* ``random-sphere``: convex hull of 40,962 uniform random points on the unit sphere;
* ``graph``: steep height field z = 0.08 sin(6 pi x) sin(6 pi y) on a 203 x 203 grid of
  [0, 1]^2 (slopes up to 1.5).

For each mesh, with h the mean edge length and r = ``--radius-h`` h for every row:

* default: :func:`torch_lbo.geodesics.dgpc.truncated_balls` on every vertex (or ``--dgpc-rows``
  random rows), 1 thread and all threads, after a warm-up call (compilation excluded): DGPC,
  with the rows whose saddles may put it off recomputed exactly (``exact_saddle_rows``);
* DGPC alone (``exact_saddle_rows=False``) and the exact windows alone
  (:func:`torch_lbo.geodesics.windows.exact_truncated_balls`), 1 thread, same rows;
* exact: one pygeodesic MMP propagation per row on a local patch, as the ``"exact"`` backend
  does (faces whose three vertices are within Euclidean r' + max edge of the source, r' the
  evaluation radius below), on ``--exact-rows`` random rows; the time per row includes the
  patch extraction;
* error: max |d - d_exact| / h over the sampled rows and the vertices with d_exact <= r (run to
  1.1 r there, so that a vertex put slightly beyond r still counts its error), plus the mean
  error, for the default and for DGPC alone.

Refinement: the ellipsoid at subdivisions 5, 6, 7 with r = ``--radius-h`` h of each mesh (so
balls keep ~500 vertices): the error in h must not grow.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, cKDTree

from torch_lbo.geodesics.dgpc import truncated_balls
from torch_lbo.geodesics.windows import exact_truncated_balls
from torch_lbo.mesh.geometry import unique_edges


def icosphere(sub: int) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.icosphere(subdivisions=sub)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def ellipsoid(sub: int = 6) -> tuple[np.ndarray, np.ndarray]:
    v, f = icosphere(sub)
    return v * np.array([1.0, 0.6, 0.3]), f


def jittered(sub: int = 6, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    v, f = icosphere(sub)
    h = mean_edge(v, f)
    rng = np.random.default_rng(seed)
    step = rng.normal(size=v.shape)
    step -= (step * v).sum(1, keepdims=True) * v  # tangential
    step *= (rng.uniform(0, 0.3 * h, len(v)) / np.linalg.norm(step, axis=1))[:, None]
    v = v + step
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def random_sphere(n: int = 40962, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return p, np.asarray(ConvexHull(p).simplices, dtype=np.int64)


def graph(n: int = 203) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    z = 0.08 * np.sin(6 * np.pi * x) * np.sin(6 * np.pi * y)
    v = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return v, f


def mean_edge(v: np.ndarray, f: np.ndarray) -> float:
    e = unique_edges(f)
    return float(np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1).mean())


def max_edge(v: np.ndarray, f: np.ndarray) -> float:
    e = unique_edges(f)
    return float(np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1).max())


class ExactPatches:
    """pygeodesic MMP on a local patch per row (faces within Euclidean r + max edge)."""

    def __init__(self, v: np.ndarray, f: np.ndarray) -> None:
        self.v, self.f = v, f
        self.tree = cKDTree(v)
        self.margin = max_edge(v, f)
        self.vf_face = np.argsort(f.ravel(), kind="stable") // 3
        self.vf_ptr = np.zeros(len(v) + 1, dtype=np.int64)
        np.cumsum(np.bincount(f.ravel(), minlength=len(v)), out=self.vf_ptr[1:])

    def ball(self, s: int, r: float) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (k,) int64 sorted, exact distances (k,) float64) with d <= r."""
        import pygeodesic.geodesic as pg

        near = np.asarray(self.tree.query_ball_point(self.v[s], r + self.margin), dtype=np.int64)
        inside = np.zeros(len(self.v), dtype=bool)
        inside[near] = True
        cand = np.unique(np.concatenate([self.vf_face[self.vf_ptr[p] : self.vf_ptr[p + 1]] for p in near]))
        pf = cand[inside[self.f[cand]].all(1)]
        pverts, local = np.unique(self.f[pf], return_inverse=True)
        pfaces = local.reshape(-1, 3).astype(np.int32)
        src = int(np.searchsorted(pverts, s))
        try:
            d, _ = pg.PyGeodesicAlgorithmExact(self.v[pverts], pfaces).geodesicDistances(
                np.array([src], dtype=np.int32), None
            )
        except OverflowError:  # pygeodesic's unreached-vertex bug: libigl's binding instead
            import igl

            d = np.asarray(
                igl.exact_geodesic(
                    self.v[pverts],
                    pfaces.astype(np.int64),
                    np.array([src]),
                    np.zeros(0, np.int64),
                    np.arange(len(pverts)),
                    np.zeros(0, np.int64),
                )
            )
            d = np.where((d == 0) & (np.arange(len(pverts)) != src), np.inf, d)
        d = np.asarray(d, dtype=np.float64)
        keep = d <= r
        return pverts[keep], d[keep]


def time_balls(v, f, rows, r, threads, fn=truncated_balls, **kw):
    t = time.perf_counter()
    ip, _, _ = fn(v, f, rows, r, threads=threads, **kw)
    return (time.perf_counter() - t) / len(rows), float(np.diff(ip).mean())


def errors(ref, csr, r):
    """(max, mean) |d - d_exact| over the reference rows' vertices with d_exact <= r; missed count."""
    ip, ix, dd = csr
    worst, total, count, missing = 0.0, 0.0, 0, 0
    for i, (cols, de) in enumerate(ref):
        got_c, got_d = ix[ip[i] : ip[i + 1]], dd[ip[i] : ip[i + 1]]
        sel = de <= r
        cols, de = cols[sel], de[sel]
        pos = np.searchsorted(got_c, cols)
        found = (pos < len(got_c)) & (got_c[np.minimum(pos, len(got_c) - 1)] == cols)
        missing += int((~found).sum())
        err = np.abs(got_d[pos[found]] - de[found])
        worst = max(worst, float(err.max()))
        total += float(err.sum())
        count += len(err)
    return worst, total / max(count, 1), missing


def evaluate(name, v, f, args, rng, timing=True):
    h = mean_edge(v, f)
    r = args.radius_h * h
    n = len(v)
    out = {"mesh": name, "V": n, "h": h}
    if timing:
        rows = np.arange(n) if args.dgpc_rows <= 0 else np.sort(rng.choice(n, min(n, args.dgpc_rows), replace=False))
        truncated_balls(v, f, rows[:64], r)  # warm-up (loads or compiles the kernels)
        exact_truncated_balls(v, f, rows[:8], r)
        out["dgpc_1t"], out["ball"] = time_balls(v, f, rows, r, 1)
        out["dgpc_nt"], _ = time_balls(v, f, rows, r, None)
        out["alone_1t"], _ = time_balls(v, f, rows, r, 1, exact_saddle_rows=False)
        out["windows_1t"], _ = time_balls(v, f, rows, r, 1, fn=exact_truncated_balls)
    sample = np.sort(rng.choice(n, args.exact_rows, replace=False))
    exact = ExactPatches(v, f)
    r_eval = 1.1 * r
    t = time.perf_counter()
    ref = [exact.ball(int(s), r_eval) for s in sample]
    out["exact"] = (time.perf_counter() - t) / len(sample)
    worst, mean, out["missing"] = errors(ref, truncated_balls(v, f, sample, r_eval), r)
    out["max_err_h"], out["mean_err_h"] = worst / h, mean / h
    worst, _, _ = errors(ref, truncated_balls(v, f, sample, r_eval, exact_saddle_rows=False), r)
    out["alone_err_h"] = worst / h
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="2000 DGPC rows, 30 exact rows, no subdivision 7")
    p.add_argument("--radius-h", type=float, default=11.0, help="r in mean edge lengths (default 11: ~500 vertices)")
    p.add_argument("--exact-rows", type=int, default=150)
    p.add_argument("--dgpc-rows", type=int, default=0, help="DGPC timed rows (0: every vertex)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-refinement", action="store_true")
    args = p.parse_args(argv)
    if args.quick:
        args.exact_rows, args.dgpc_rows = 30, 2000
    rng = np.random.default_rng(args.seed)
    import numba

    print(f"command: python benchmarks/bench_geodesics.py {' '.join(sys.argv[1:] if argv is None else argv)}")
    print(f"numba {numba.__version__}, {numba.get_num_threads()} threads; r = {args.radius_h} h\n")
    meshes = {"ellipsoid": ellipsoid, "jittered": jittered, "random-sphere": random_sphere, "graph": graph}
    print(
        "| mesh | V | ball | default 1 thread (ms/row) | default all threads | DGPC alone 1 thread "
        "| windows alone 1 thread | exact patch (ms/row) | speed-up default (1 thread) | speed-up windows "
        "| max err / h default | max err / h DGPC alone | mean err / h default | missed |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, make in meshes.items():
        o = evaluate(name, *make(), args, rng)
        print(
            f"| {name} | {o['V']} | {o['ball']:.0f} | {1e3 * o['dgpc_1t']:.4f} | {1e3 * o['dgpc_nt']:.4f} "
            f"| {1e3 * o['alone_1t']:.4f} | {1e3 * o['windows_1t']:.4f} | {1e3 * o['exact']:.2f} "
            f"| {o['exact'] / o['dgpc_1t']:.0f}x | {o['exact'] / o['windows_1t']:.1f}x | {o['max_err_h']:.2e} "
            f"| {o['alone_err_h']:.4f} | {o['mean_err_h']:.2e} | {o['missing']} |",
            flush=True,
        )
    if not args.no_refinement:
        print(f"\nRefinement (ellipsoid, r = {args.radius_h:g} h of each mesh)\n")
        print("| subdivision | V | h | max err / h | mean err / h | missed |")
        print("|---|---|---|---|---|---|")
        for sub in (5, 6) if args.quick else (5, 6, 7):
            v, f = ellipsoid(sub)
            o = evaluate(f"ellipsoid-{sub}", v, f, args, rng, timing=False)
            print(
                f"| {sub} | {o['V']} | {o['h']:.5f} | {o['max_err_h']:.4f} | {o['mean_err_h']:.5f} | {o['missing']} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
