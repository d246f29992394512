"""Command line: ``torch-lbo demo`` (and the subcommands later issues add)."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np

from .plotting import pyplot

log = logging.getLogger("torch_lbo")


def _demo(args: argparse.Namespace) -> int:
    import trimesh

    from .curvature import mean_curvature
    from .module import LocalizedLBO

    radius = args.radius
    mesh = trimesh.creation.icosphere(subdivisions=args.subdivisions, radius=radius)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    print(f"torch-lbo demo: icosphere of radius {radius:g}, {len(v)} vertices, {len(f)} faces")
    print(f"operator: preset={args.preset!r}, geodesic={args.geodesic!r}, scale='auto'")
    start = time.perf_counter()
    op = LocalizedLBO(v, f, preset=args.preset, geodesic=args.geodesic, progress=True)
    built = time.perf_counter() - start
    h = mean_curvature(v, f, operator=op).numpy()
    rel = np.abs(h * radius - 1.0)
    print(f"build: {built:.2f} s, {op.nnz} nonzeros, mean ball {op.ball_sizes.mean():.0f} vertices")
    print(f"mean curvature H (exact 1/R = {1 / radius:.6g}):")
    print(f"  relative error  max {rel.max():.3%}   mean {rel.mean():.3%}   median {np.median(rel):.3%}")
    if args.out:
        plt = pyplot()
        if plt is None:
            return 0
        fig = plt.figure(figsize=(11, 4.8))
        panels = [(h, "mean curvature H", "H"), (rel * 100, "|H R - 1| (%)", "relative error of H (%)")]
        for k, (values, title, label) in enumerate(panels):
            ax = fig.add_subplot(1, 2, k + 1, projection="3d")
            sc = ax.scatter(v[:, 0], v[:, 1], v[:, 2], c=values, s=4, cmap="viridis")
            ax.set_box_aspect((1, 1, 1))
            ax.set_title(f"{title}, {len(v)} vertices")
            fig.colorbar(sc, ax=ax, shrink=0.7, label=label)
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=120, bbox_inches="tight")
        plt.close(fig)
        print(f"picture: {out}")
    return 0


def _paper_tables(args: argparse.Namespace) -> int:
    from .experiments import PAPER_TABLES, SURFACES, format_table, paper_table_errors

    tables = [args.table] if args.table else [1, 2]
    for table in tables:
        errors = paper_table_errors(
            table, levels=args.levels, methods=args.methods, surfaces=args.surfaces, points=args.points
        )
        text = format_table(table, errors, args.levels, args.methods, args.points)
        print(text + "\n")
        if not args.out:
            continue
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        stem = f"table{table}" + ("_mesh1" if table == 2 and args.points == "mesh1" else "")
        _atomic_write(out / f"{stem}.md", text + "\n")
        print(f"markdown: {out / f'{stem}.md'}")
        plt = pyplot()
        if plt is None:
            continue
        x = [2.0 ** -(k - 1) for k in args.levels]
        for s in args.surfaces:
            fig, ax = plt.subplots(figsize=(4.5, 3.5))
            for m in args.methods:
                line = ax.loglog(x, [errors[(s, m)][k] for k in args.levels], "o-", label=f"{m} (ours)")
                if m in PAPER_TABLES[table][s]:
                    paper = [PAPER_TABLES[table][s][m][k - 1] for k in args.levels]
                    ax.loglog(x, paper, "x--", color=line[0].get_color(), alpha=0.6, label=f"{m} (paper)")
            ax.set_xlabel("relative mesh size (mesh 1 = 1)")
            ax.set_ylabel("max | |Lx|/2 - |H| |")
            ax.set_title(f"Table {table}, {s} = {SURFACES[s].formula}", fontsize=9)
            ax.legend(fontsize=6)
            fig.savefig(out / f"{stem}_{s}.png", dpi=110, bbox_inches="tight")
            plt.close(fig)
        print(f"plots: {out}/{stem}_F*.png")
    return 0


def _fit_parameters(args: argparse.Namespace) -> int:
    from .experiments import fit_time_law, paper_t_grid
    from .parameters import PRESETS

    grid = paper_t_grid() if args.grid == "paper" else None
    for mesh_type in args.mesh_types:
        fit = fit_time_law(mesh_type, levels=args.levels, t_grid=grid)
        beta, gamma = PRESETS[mesh_type]
        print(f"{mesh_type}: fitted t = {fit.beta:.4g} d^{fit.gamma:.4f}   (paper: {beta} d^{gamma})")
        for name, ts in fit.best_t.items():
            cells = ", ".join(f"d={d:.4g}: t={t:.3g} (err {e:.2g})" for d, t, e in zip(fit.d, ts, fit.best_error[name], strict=True))
            print(f"  {name}: {cells}")
    return 0


def _atomic_write(path: Path, text: str) -> None:
    """Write through a temporary file and rename, so a crash never leaves half a file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="torch-lbo", description="Localized Laplace-Beltrami operator tools")
    parser.add_argument("-v", "--verbose", action="store_true", help="log what the library does")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="build the operator on a generated sphere and check its mean curvature")
    demo.add_argument("--subdivisions", type=int, default=4, help="icosphere subdivisions (4: 2,562 vertices)")
    demo.add_argument("--radius", type=float, default=1.0)
    demo.add_argument("--preset", default="unstructured", choices=["unstructured", "regular"])
    demo.add_argument("--geodesic", default="exact", choices=["exact", "heat", "euclidean"])
    demo.add_argument("--out", default="torch_lbo_demo.png", help="picture of the error ('' for none)")
    demo.set_defaults(run=_demo)

    tables = sub.add_parser("paper-tables", help="reproduce the paper's Tables 1 and 2 (paper values beside ours)")
    tables.add_argument("--table", type=int, default=0, choices=[1, 2], help="one table (default: both)")
    tables.add_argument("--levels", type=int, nargs="+", default=[1, 2, 3, 4, 5], choices=[1, 2, 3, 4, 5])
    tables.add_argument("--methods", nargs="+", default=["ours", "cotan", "mesh", "pcd"],
                        choices=["ours", "cotan", "mesh", "pcd", "corrected"],
                        help="'corrected' is the moment-corrected operator (docs/beyond.md); no paper values")
    tables.add_argument("--surfaces", nargs="+", default=["F1", "F2", "F3", "F4", "F5", "F6"],
                        choices=["F1", "F2", "F3", "F4", "F5", "F6"])
    tables.add_argument("--points", default="all", choices=["all", "mesh1"],
                        help="Table 2: every vertex in [-1,1]^2 (the paper's) or mesh 1's vertices at every level")
    tables.add_argument("--out", default="", help="directory for tableN.md and the log-log plots")
    tables.set_defaults(run=_paper_tables)

    fit = sub.add_parser("fit-parameters", help="the Section 5 fitting of t = beta d^gamma on B0-B2")
    fit.add_argument("--mesh-types", nargs="+", default=["regular", "unstructured"], choices=["regular", "unstructured"])
    fit.add_argument("--levels", type=int, default=4)
    fit.add_argument("--grid", default="log", choices=["log", "paper"],
                     help="t grid: 1,500 log-spaced values in [1e-6, 0.1], or the paper's j*1e-4, j=1..1000")
    fit.set_defaults(run=_fit_parameters)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s")
    return int(args.run(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
