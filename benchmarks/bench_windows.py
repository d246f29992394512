"""The exact window geodesics (issue #15): accuracy, the saddle bound, and what they cost.

    python benchmarks/bench_windows.py [--sections seeds bound bunny table1 sweep ratio count first big]
        [--table1-levels 1 2 3]

Sections (each prints a markdown table; figures in docs/geodesics-dgpc.md, "Update (windows)"):

* ``seeds``: steep graph of ``bench_geodesics.py``, rows of seeds 0 / 1 / 2 (30 / 200 / 100
  rows): signed error in h of the default ``truncated_balls`` and of DGPC alone
  (``exact_saddle_rows=False``) against pygeodesic on patches, at 1.1 r, vertices with d <= r;
* ``bound``: DGPC alone against the windows on 45 x 45 and 90 x 90 corners of the steep graph
  (every 2nd / 3rd vertex), max error per row binned by r * (sum of positive angle excesses in
  the ball) / h: what ``SADDLE_BOUND`` is set from;
* ``bunny``: the 1,241-vertex bunny of ``shared/data`` (1,000 rows, r = 4 and 11 h): DGPC alone
  against the windows, rows kept by DGPC, ms per row of DGPC alone / default / windows;
* ``table1``: eq. (14) on Table 1 with ``geodesic="windows"`` and ``"exact"``: time and the largest
  relative difference of the 6 x levels cells;
* ``sweep``: the windows against pygeodesic on grids with height noise, Gaussian bumps, a torus,
  an open tube, the bunny, a noisy sphere;
* ``ratio``: ellipsoid and random-point sphere, the default (DGPC there) against pygeodesic
  patches at 1.1 r as ``bench_geodesics.py`` does, three interleaved repetitions in one process;
* ``count``: windows per ball and ns per window (ellipsoid, steep graph, 100 rows at 12.1 h);
* ``first``: the window kernels' first call in a fresh process with an empty Numba cache, then warm;
* ``big``: the symmetric operator on 10,242 vertices (exact and dgpc) and eq. (14) on 163,842
  vertices with ``geodesic="dgpc"``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).parent))
from bench_geodesics import ExactPatches, ellipsoid, graph, mean_edge, random_sphere  # noqa: E402

from torch_lbo.geodesics.dgpc import truncated_balls  # noqa: E402
from torch_lbo.geodesics.windows import exact_truncated_balls, window_mesh  # noqa: E402

BUNNY = Path(__file__).resolve().parents[2] / "shared" / "data" / "bunny_small.ply"


def row_errors(a, b, h):
    """Per row, max |d_a - d_b| / h over the vertices in both balls."""
    out = np.zeros(len(a[0]) - 1)
    for i in range(len(out)):
        ca, da = a[1][a[0][i] : a[0][i + 1]], a[2][a[0][i] : a[0][i + 1]]
        cb, db = b[1][b[0][i] : b[0][i + 1]], b[2][b[0][i] : b[0][i + 1]]
        _, ia, ib = np.intersect1d(ca, cb, return_indices=True)
        out[i] = np.abs(da[ia] - db[ib]).max() / h if len(ia) else 0.0
    return out


def signed_against(ref, csr, r, h):
    """(min, max) signed error / h of ``csr`` against reference balls, vertices with d <= r."""
    lo, hi = np.inf, -np.inf
    for i, (cols, de) in enumerate(ref):
        c, d = csr[1][csr[0][i] : csr[0][i + 1]], csr[2][csr[0][i] : csr[0][i + 1]]
        sel = de <= r
        pos = np.searchsorted(c, cols[sel])
        e = (d[np.minimum(pos, len(c) - 1)] - de[sel]) / h
        lo, hi = min(lo, e.min()), max(hi, e.max())
    return lo, hi


def seeds():
    v, f = graph()
    h = mean_edge(v, f)
    r = 11 * h
    ex = ExactPatches(v, f)
    print("| seed | rows | default min / max (h) | DGPC alone min / max (h) |\n|---|---|---|---|")
    for seed, n in ((0, 30), (1, 200), (2, 100)):
        rows = np.sort(np.random.default_rng(seed).choice(len(v), n, replace=False))
        ref = [ex.ball(int(s), 1.1 * r) for s in rows]
        a = signed_against(ref, truncated_balls(v, f, rows, 1.1 * r), r, h)
        b = signed_against(ref, truncated_balls(v, f, rows, 1.1 * r, exact_saddle_rows=False), r, h)
        print(f"| {seed} | {n} | {a[0]:+.2e} / {a[1]:+.2e} | {b[0]:+.4f} / {b[1]:+.4f} |", flush=True)


def corner(m, n=203):
    x, y = np.meshgrid(np.arange(m) / (n - 1), np.arange(m) / (n - 1), indexing="ij")
    v = np.column_stack([x.ravel(), y.ravel(), 0.08 * (np.sin(6 * np.pi * x) * np.sin(6 * np.pi * y)).ravel()])
    idx = np.arange(m * m).reshape(m, m)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return v, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]), idx


def bound():
    bins = [-1, 0.001, 0.003, 0.01, 0.03, 0.1, 1, 100]
    print("| corner | r sum(e) / h in | rows | DGPC alone max err / h |\n|---|---|---|---|")
    for m, step in ((45, 2), (90, 3)):
        v, f, idx = corner(m)
        h = mean_edge(v, f)
        rows = idx[4 : m - 4 : step, 4 : m - 4 : step].ravel()
        exact = exact_truncated_balls(v, f, rows, 11 * h)
        err = row_errors(truncated_balls(v, f, rows, 11 * h, exact_saddle_rows=False), exact, h)
        fan_total = window_mesh(v, f.astype(np.int64))[7]
        exc = np.where(fan_total > 0.0, np.maximum(fan_total - 2 * np.pi, 0.0), 0.0)  # (closed fans)
        ip, ix, _ = exact
        b = np.array([11 * exc[ix[ip[i] : ip[i + 1]]].sum() for i in range(len(rows))])
        for lo, hi in zip(bins[:-1], bins[1:], strict=True):
            s = (b > lo) & (b <= hi)
            if s.any():
                print(f"| {m} x {m} | ({max(lo, 0):g}, {hi:g}] | {s.sum()} | {err[s].max():.4f} |", flush=True)


def bunny():
    m = trimesh.load(BUNNY, process=False)
    v, f = np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)
    h = mean_edge(v, f)
    rows = np.random.default_rng(0).choice(len(v), 1000, replace=False)
    print(
        "| r / h | DGPC alone ms/row | default | windows | rows kept DGPC | DGPC alone max / p99 err (h) | rows > 0.02 h |"
    )
    print("|---|---|---|---|---|---|---|")
    for rh in (4, 11):
        r = rh * h
        truncated_balls(v, f, rows[:5], r)
        exact_truncated_balls(v, f, rows[:5], r)
        t, res = [], []
        for kw in ({"exact_saddle_rows": False}, {}):
            t0 = time.perf_counter()
            res.append(truncated_balls(v, f, rows, r, threads=1, **kw))
            t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        ex = exact_truncated_balls(v, f, rows, r, threads=1)
        t.append(time.perf_counter() - t0)
        err = row_errors(res[0], ex, h)
        kept = int((row_errors(res[1], res[0], h) == 0).sum())
        ms = " | ".join(f"{1e3 * x / len(rows):.3f}" for x in t)
        print(
            f"| {rh} | {ms} | {kept} / {len(rows)} | {err.max():.4f} / {np.percentile(err, 99):.4f} | {(err > 0.02).sum()} |"
        )


def table1(levels):
    from torch_lbo.experiments import paper_table_errors

    out, took = {}, {}
    for m in ("ours-windows", "ours"):
        t0 = time.perf_counter()
        out[m] = paper_table_errors(table=1, levels=levels, methods=[m], progress=False)
        took[m] = time.perf_counter() - t0
    diff = max(
        abs(e - out["ours"][(s, "ours")][lv]) / out["ours"][(s, "ours")][lv]
        for (s, _), cells in out["ours-windows"].items()
        for lv, e in cells.items()
    )
    print(f"Table 1 levels {levels}: windows {took['ours-windows']:.1f} s, exact {took['ours']:.1f} s, "
          f"largest relative difference {diff:.2e}")  # fmt: skip


def sweep():
    import pygeodesic.geodesic as pg

    def check(name, v, f, sources, r):
        h = mean_edge(v, f)
        ip, ix, dd = exact_truncated_balls(v, f, sources, r)
        alg = pg.PyGeodesicAlgorithmExact(v, f.astype(np.int32))
        worst, miss = 0.0, 0
        for i, s in enumerate(sources):
            ex = alg.geodesicDistances(np.array([s], np.int32), None)[0]
            cols, d = ix[ip[i] : ip[i + 1]], dd[ip[i] : ip[i + 1]]
            worst = max(worst, np.abs(d - ex[cols]).max() / h)
            miss += len(np.setdiff1d(np.flatnonzero(ex <= r * (1 - 1e-9)), cols))
        print(f"| {name} | {worst:.2e} | {miss} |", flush=True)

    rng = np.random.default_rng(0)
    print("| mesh | max abs err / h | missing |\n|---|---|---|")
    for a in (1e-8, 1e-6, 1e-4, 1e-2):
        v, f, _ = corner(41, 41)
        v[:, 2] = a / 40 * rng.standard_normal(len(v))
        check(f"grid + height noise {a:g} h", v, f, np.array([20 * 41 + 20, 5 * 41 + 7, 0]), 15 / 40)
    for amp in (1e-3, 1e-6):
        v, f, _ = corner(41, 41)
        v[:, :2] = 2 * v[:, :2] - 1
        v[:, 2] = amp * np.exp(-4 * (v[:, 0] ** 2 + v[:, 1] ** 2))
        check(f"gaussian bump {amp:g}", v, f, np.array([0, 20 * 41 + 20, 3 * 41 + 30]), 0.8)
    t = trimesh.creation.torus(1.0, 0.3, major_sections=48, minor_sections=24)
    check("torus", np.asarray(t.vertices), np.asarray(t.faces), np.arange(0, len(t.vertices), 97), 1.5)
    c = trimesh.creation.cylinder(radius=0.5, height=2.0, sections=32)
    tube = trimesh.Trimesh(c.vertices, np.asarray(c.faces)[np.abs(c.face_normals[:, 2]) < 0.5]).subdivide().subdivide()
    check("open tube", np.asarray(tube.vertices), np.asarray(tube.faces), np.arange(0, len(tube.vertices), 53), 1.2)
    b = trimesh.load(BUNNY, process=False)
    vb, fb = np.asarray(b.vertices, float), np.asarray(b.faces)
    check("bunny", vb, fb, np.arange(0, len(vb), 41), 8 * mean_edge(vb, fb))
    ico = trimesh.creation.icosphere(subdivisions=4)
    vi, fi = np.asarray(ico.vertices), np.asarray(ico.faces)
    vi = vi * (1 + 0.05 * mean_edge(vi, fi) * rng.standard_normal((len(vi), 1)))
    check("sphere, 5% noise", vi, fi, np.arange(0, len(vi), 173), 10 * mean_edge(vi, fi))


def ratio():
    rng = np.random.default_rng(11)
    print("| mesh | rep | default ms/row | exact patch ms/row | speed-up |\n|---|---|---|---|---|")
    for name, make in (("ellipsoid", ellipsoid), ("random-sphere", random_sphere)):
        v, f = make()
        r = 11 * mean_edge(v, f)
        rows = np.sort(rng.choice(len(v), 2000, replace=False))
        sample = np.sort(rng.choice(len(v), 150, replace=False))
        truncated_balls(v, f, rows[:64], r)
        ex = ExactPatches(v, f)
        ex.ball(int(sample[0]), 1.1 * r)
        for rep in range(3):
            t0 = time.perf_counter()
            truncated_balls(v, f, rows, r, threads=1)
            td = (time.perf_counter() - t0) / len(rows)
            t0 = time.perf_counter()
            for s in sample:
                ex.ball(int(s), 1.1 * r)
            te = (time.perf_counter() - t0) / len(sample)
            print(f"| {name} | {rep} | {1e3 * td:.3f} | {1e3 * te:.2f} | {te / td:.1f}x |", flush=True)


def count():
    from torch_lbo.geodesics._window_kernels import exact_ball

    print("| mesh | pseudo-sources | windows per ball | ball | ms/row | ns/window |\n|---|---|---|---|---|---|")
    for name, make in (("ellipsoid", ellipsoid), ("graph", graph)):
        v, f = make()
        h, nv = mean_edge(v, f), len(v)
        mesh = window_mesh(np.ascontiguousarray(v, float), np.asarray(f, np.int64))
        scratch = (np.full(nv, np.inf), np.zeros(nv, bool), np.full(nv, -1), np.zeros(nv), np.zeros(nv))
        touched = np.zeros(nv, np.int64)
        exact_ball(mesh, 0, 3 * h, *scratch, touched)
        scratch[0][:] = np.inf
        scratch[1][:] = False
        windows, ball, t0 = 0, 0, time.perf_counter()
        for s in np.random.default_rng(0).choice(nv, 100, replace=False):
            nt, nw = exact_ball(mesh, int(s), 12.1 * h, *scratch, touched)
            windows += nw
            ball += int((scratch[0][touched[:nt]] <= 11 * h).sum())
            scratch[0][touched[:nt]] = np.inf
            scratch[1][touched[:nt]] = False
        dt = time.perf_counter() - t0
        print(f"| {name} | {mesh[5].mean():.2f} | {windows / 100:.0f} | {ball / 100:.0f} | {1e3 * dt / 100:.2f} "
              f"| {1e9 * dt / windows:.0f} |")  # fmt: skip


def first():
    code = (
        "import time, numpy as np; t = time.perf_counter(); from torch_lbo.geodesics.windows import exact_truncated_balls; "
        "v = np.array([[0,0,0],[1,0,0],[0,1,0],[0,0,1.]]); f = np.array([[0,1,2],[0,3,1],[0,2,3],[1,3,2]]); "
        "t = time.perf_counter(); exact_truncated_balls(v, f, [0], 2.0); a = time.perf_counter() - t; "
        "t = time.perf_counter(); exact_truncated_balls(v, f, [0], 2.0); print(f'{a:.2f} s, then {1e3 * (time.perf_counter() - t):.1f} ms')"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label in ("empty cache (compiles)", "cache on disk"):
            out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
            print(f"first call, {label}: {out.stdout.strip()}", flush=True)


def big():
    from torch_lbo import LocalizedLBO

    m = trimesh.creation.icosphere(subdivisions=5)
    took = {}
    for g in ("dgpc", "exact", "dgpc"):
        t0 = time.perf_counter()
        LocalizedLBO(m.vertices, m.faces, method="eq14-symmetric", geodesic=g, progress=False)
        took.setdefault(g, []).append(time.perf_counter() - t0)
    print(f"symmetric 10,242: exact {took['exact'][0]:.1f} s, dgpc {took['dgpc'][0]:.1f} / {took['dgpc'][1]:.1f} s: "
          f"{took['exact'][0] / took['dgpc'][1]:.1f}x", flush=True)  # fmt: skip
    m = trimesh.creation.icosphere(subdivisions=7)
    t0 = time.perf_counter()
    op = LocalizedLBO(m.vertices, m.faces, geodesic="dgpc", method="eq14", progress=False)
    print(f"eq. (14) 163,842 dgpc: {time.perf_counter() - t0:.1f} s, {op.nnz / len(m.vertices):.0f} entries per row")


SECTIONS = {"seeds": seeds, "bound": bound, "bunny": bunny, "sweep": sweep, "ratio": ratio, "count": count,
            "first": first, "big": big}  # fmt: skip


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sections", nargs="+", default=[*SECTIONS, "table1"], choices=[*SECTIONS, "table1"])
    p.add_argument("--table1-levels", type=int, nargs="+", default=[1, 2, 3])
    args = p.parse_args(argv)
    print(f"command: python benchmarks/bench_windows.py {' '.join(sys.argv[1:] if argv is None else argv)}\n")
    for name in args.sections:
        print(f"## {name}\n", flush=True)
        table1(args.table1_levels) if name == "table1" else SECTIONS[name]()
        print(flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
