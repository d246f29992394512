"""Command line: ``torch-lbo demo`` (and the subcommands later issues add)."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np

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
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ImportError:
            print("matplotlib is not installed: no picture (pip install 'torch-lbo[plot]')")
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
    from .experiments import PAPER_TABLE1, SURFACES, TABLE1_METHODS, table1_errors

    errors = table1_errors(levels=args.levels, methods=args.methods, progress=None)
    lines = [
        "Table 1 (regular meshes of [-3,3]^2, spacing 0.1/2^(k-1), 121 points, max | |Lx|/2 - |H| |)",
        "",
        "| surface | method | " + " | ".join(f"mesh {k}: ours / paper (ratio)" for k in args.levels) + " |",
        "|" + "---|" * (2 + len(args.levels)),
    ]
    for s in SURFACES:
        for m in args.methods:
            cells = []
            for k in args.levels:
                ours = errors[(s, m)][k]
                paper = PAPER_TABLE1[s][m][k - 1]
                cells.append(f"{ours:.6f} / {paper:.6f} ({ours / paper:.3f})")
            lines.append(f"| {s} | {m} | " + " | ".join(cells) + " |")
    lines += ["", "Methods:"] + [f"- {m}: {TABLE1_METHODS[m]}" for m in args.methods]
    text = "\n".join(lines)
    print(text)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "table1.md").write_text(text + "\n")
        print(f"\nmarkdown: {out / 'table1.md'}")
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ImportError:
            print("matplotlib is not installed: no plots (pip install 'torch-lbo[plot]')")
            return 0
        h = [0.1 / 2 ** (k - 1) for k in args.levels]
        for s in SURFACES:
            fig, ax = plt.subplots(figsize=(4.5, 3.5))
            for m in args.methods:
                ax.loglog(h, [errors[(s, m)][k] for k in args.levels], "o-", label=f"{m} (ours)")
                ax.loglog(h, [PAPER_TABLE1[s][m][k - 1] for k in args.levels], "x--", alpha=0.6, label=f"{m} (paper)")
            ax.set_xlabel("grid spacing")
            ax.set_ylabel("max | |Lx|/2 - |H| |")
            ax.set_title(f"Table 1, {s}")
            ax.legend(fontsize=7)
            fig.savefig(out / f"table1_{s}.png", dpi=110, bbox_inches="tight")
            plt.close(fig)
        print(f"plots: {out}/table1_F*.png")
    return 0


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

    tables = sub.add_parser("paper-tables", help="reproduce the paper's Table 1 (paper values beside ours)")
    tables.add_argument("--table", type=int, default=1, choices=[1], help="only Table 1 is implemented so far")
    tables.add_argument("--levels", type=int, nargs="+", default=[1, 2, 3, 4, 5], choices=[1, 2, 3, 4, 5])
    tables.add_argument("--methods", nargs="+", default=["ours", "cotan"], choices=["ours", "cotan", "mesh"])
    tables.add_argument("--out", default="", help="directory for table1.md and the log-log plots")
    tables.set_defaults(run=_paper_tables)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s")
    return int(args.run(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
