"""The default operator (local fit, GMLS order 4) on the paper's Tables 1 and 2, against eq. (14) and cotan.

Per cell (surface, level): the paper's metric max | |Lx|/2 - |H| | of "default", of "ours"
(eq. (14), exact geodesics, the table's preset) and of "cotan", and a pass/fail column for
default < min(ours, cotan). Results of each cell are appended to a JSON file (``--cache``) so that
an interrupted run resumes; ``--quick`` runs levels 1-2 only.

    PYTHONPATH=. OMP_NUM_THREADS=1 python scripts/default_tables.py --table 1 2
    PYTHONPATH=. python scripts/default_tables.py --quick
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

from torch_lbo.experiments import paper_table_errors

METHODS = ("default", "ours", "cotan")
TABLE_SURFACES = {1: ("F1", "F2", "F3", "F4", "F5", "F6"), 2: ("F1", "F2", "F4")}


def _load(path: Path | None) -> dict:
    if path is None or not path.exists():
        return {}
    return json.loads(path.read_text())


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
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # the per-row order fallback warns; counted elsewhere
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
        "| surface | level | default | ours (eq. 14) | cotan | default / min | pass |",
        "|---|---|---|---|---|---|---|",
    ]
    passed = total = 0
    for s in surfaces:
        for k in levels:
            got = [cells.get(f"{s}/{m}/{k}") for m in METHODS]
            if any(g is None for g in got):
                lines.append(
                    f"| {s} | {k} | "
                    + " | ".join("-" if g is None else f"{g[0]:.3g}" for g in got)
                    + " | - | not run |"
                )
                continue
            d, o, c = (g[0] for g in got)
            best = min(o, c)
            ok = d < best
            passed += ok
            total += 1
            lines.append(f"| {s} | {k} | {d:.3g} | {o:.3g} | {c:.3g} | {d / best:.3f} | {'pass' if ok else 'FAIL'} |")
    lines += ["", f"{passed} of {total} cells pass."]
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", type=int, nargs="+", default=[1, 2], choices=[1, 2])
    ap.add_argument("--levels", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--quick", action="store_true", help="levels 1-2 only")
    ap.add_argument("--surfaces", nargs="+", default=None, help="default: all of Table 1, F1 F2 F4 of Table 2")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--cache", type=Path, default=None, help="JSON file of finished cells (read and appended)")
    args = ap.parse_args(argv)
    levels = [1, 2] if args.quick else args.levels
    for table in args.table:
        surfaces = args.surfaces or TABLE_SURFACES[table]
        cells = run_cells(table, levels, surfaces, args.methods, args.cache)
        print()
        print(format_cells(table, cells, levels, surfaces))
        print()


if __name__ == "__main__":
    main()
