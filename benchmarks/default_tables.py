"""The default operator (local fit, GMLS order 4) on the paper's Tables 1 and 2, against eq. (14) and cotan.

Per cell (surface, level): the paper's metric max | |Lx|/2 - |H| | of "default", of "ours"
(eq. (14), exact geodesics, the table's preset) and of "cotan", and a pass/fail column for
default < min(ours, cotan). Results of each cell are appended to a JSON file (``--cache``) so that
an interrupted run resumes; ``--quick`` runs levels 1-2 only.

    PYTHONPATH=. OMP_NUM_THREADS=1 python benchmarks/default_tables.py --table 1 2
    PYTHONPATH=. python benchmarks/default_tables.py --quick
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from torch_lbo.experiments import (
    SURFACES,
    evaluation_rows,
    graph_vertices,
    max_curvature_error,
    paper_mesh,
    paper_table_errors,
)
from torch_lbo.fit.rows import fit_operator

METHODS = ("default", "ours", "cotan")
#: "ours" at Table 2's mesh-1 points only (a subset of all points: a lower bound of "ours").
OURS_MESH1 = "ours@mesh1"
#: Diagnostic, not a table method: the default's order-4 fit on every row (no per-row order choice).
FIXED = "order4-fixed"
TABLE_SURFACES = {1: ("F1", "F2", "F3", "F4", "F5", "F6"), 2: ("F1", "F2", "F4")}


def _load(path: Path | None) -> dict:
    if path is None or not path.exists():
        return {}
    return json.loads(path.read_text())


def fixed_order_error(table: int, level: int, surface: str) -> float:
    """The table's metric for :func:`fit_operator` at order 4 with ``adaptive=False``."""
    uv, faces = paper_mesh(table, level)
    rows = evaluation_rows(table, uv)
    vertices = graph_vertices(SURFACES[surface], uv)
    indptr, indices, values, _ = fit_operator(vertices, faces, rows, order=4, adaptive=False)
    lap = sp.csr_matrix((values, indices, indptr), shape=(len(rows), len(vertices)))
    return max_curvature_error(np.asarray(lap @ vertices) / 2.0, SURFACES[surface], uv[rows])


def run_cells(table: int, levels, surfaces, methods, cache: Path | None, verbose: bool = True) -> dict:
    """``{"surface/method/level": [error, seconds]}`` for the table, computed or read from the cache."""
    done = _load(cache)
    key = f"table{table}"
    cells = done.setdefault(key, {})
    for k in levels:
        for s in surfaces:
            for m in methods:
                name = f"{s}/{m}/{k}"
                if name in cells:
                    continue
                t0 = time.perf_counter()
                if m == FIXED:
                    err = fixed_order_error(table, k, s)
                elif m == OURS_MESH1:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        err = paper_table_errors(table, [k], ["ours"], [s], progress=False, points="mesh1")
                        err = err[(s, "ours")][k]
                else:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")  # the per-row order fallback warns
                        err = paper_table_errors(table, [k], [m], [s], progress=False)[(s, m)][k]
                cells[name] = [err, time.perf_counter() - t0]
                if verbose:
                    print(f"table {table} level {k} {s} {m}: {err:.6g} ({cells[name][1]:.1f} s)", flush=True)
                if cache is not None:
                    cache.write_text(json.dumps(done, indent=1))
    return cells


def format_cells(table: int, cells: dict, levels, surfaces) -> str:
    """Markdown: one row per (surface, level) with default, ours, cotan, the ratio and pass/fail."""
    lines = [
        f"Table {table}: max | |Lx|/2 - |H| |; pass = default < min(ours, cotan)",
        "",
        "| surface | level | default | ours (eq. 14) | cotan | default / min | pass | order 4 fixed (diagnostic) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    passed = total = 0
    for s in surfaces:
        for k in levels:
            got = [cells.get(f"{s}/{m}/{k}") for m in METHODS]
            star = ""
            if got[1] is None and f"{s}/{OURS_MESH1}/{k}" in cells:
                got[1], star = cells[f"{s}/{OURS_MESH1}/{k}"], "*"
            if any(g is None for g in got):
                lines.append(
                    f"| {s} | {k} | "
                    + " | ".join("-" if g is None else f"{g[0]:.3g}" for g in got)
                    + " | - | not run | - |"
                )
                continue
            d, o, c = (g[0] for g in got)
            best = min(o, c)
            ok = d < best
            passed += ok
            total += 1
            fixed = cells.get(f"{s}/{FIXED}/{k}")
            fx = "-" if fixed is None else f"{fixed[0]:.3g}"
            lines.append(
                f"| {s} | {k} | {d:.3g} | {o:.3g}{star} | {c:.3g} | {d / best:.3g} | {'pass' if ok else 'FAIL'} | {fx} |"
            )
    lines += ["", f"{passed} of {total} cells pass."]
    if any(OURS_MESH1 in name for name in cells):
        lines.append("* ours at the mesh-1 points only (fewer points: a lower bound of ours at all points).")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", type=int, nargs="+", default=[1, 2], choices=[1, 2])
    ap.add_argument("--levels", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--quick", action="store_true", help="levels 1-2 only")
    ap.add_argument("--surfaces", nargs="+", default=None, help="default: all of Table 1, F1 F2 F4 of Table 2")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=[*METHODS, FIXED])
    ap.add_argument("--diagnose", action="store_true", help=f"also {FIXED}: order 4 on every row")
    ap.add_argument(
        "--ours-mesh1-from",
        type=int,
        default=None,
        metavar="LEVEL",
        help="Table 2: from this level on, run 'ours' at the mesh-1 points only (cheap, a lower bound)",
    )
    ap.add_argument("--cache", type=Path, default=None, help="JSON file of finished cells (read and appended)")
    args = ap.parse_args(argv)
    levels = [1, 2] if args.quick else args.levels
    for table in args.table:
        surfaces = args.surfaces or TABLE_SURFACES[table]
        methods = [*args.methods, FIXED] if args.diagnose else list(args.methods)
        cut = args.ours_mesh1_from if table == 2 and args.ours_mesh1_from else None
        if cut is None or "ours" not in methods:
            cells = run_cells(table, levels, surfaces, methods, args.cache)
        else:
            low, high = [k for k in levels if k < cut], [k for k in levels if k >= cut]
            cells = run_cells(table, low, surfaces, methods, args.cache)
            swapped = [OURS_MESH1 if m == "ours" else m for m in methods]
            cells = {**cells, **run_cells(table, high, surfaces, swapped, args.cache)}
        print()
        print(format_cells(table, cells, levels, surfaces))
        print()


if __name__ == "__main__":
    main()
