"""Command line: ``torch-lbo demo | paper-tables | fit-parameters | curvature | operator | check``.

The parser is built without importing torch (``torch-lbo --help`` stays fast); a subcommand's
options and the registries behind their choices are only filled in for the command being run.
The commands on a user's mesh file live in :mod:`torch_lbo.experiments.user_mesh`.
"""

from __future__ import annotations

import argparse
import logging
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from .mesh.checks import as_path
from .methods import DEFAULT_METHOD, METHODS
from .plotting import picture_path, pyplot

log = logging.getLogger("torch_lbo")

# The deprecated ``--correction`` values and the methods they name.
_CORRECTION_CHOICES = {
    "auto": "fit",
    "gmls": "fit",
    "none": "eq14",
    "quadratic": "eq14-quadratic",
    "quartic": "eq14-quartic",
}


def _demo(args: argparse.Namespace) -> int:
    import trimesh

    from .curvature import mean_curvature
    from .fit.reasons import fallback_summary
    from .module import LocalizedLBO

    radius = args.radius
    mesh = trimesh.creation.icosphere(subdivisions=args.subdivisions, radius=radius)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    print(f"torch-lbo demo: icosphere of radius {radius:g}, {len(v)} vertices, {len(f)} faces")
    method = args.method
    if args.correction is not None:  # the deprecated spelling
        method = _CORRECTION_CHOICES[args.correction]
        print(f"--correction is deprecated: use --method {method}", file=sys.stderr)
    kernel = {"preset": args.preset, "geodesic": args.geodesic}
    name = "default (fit)" if method == DEFAULT_METHOD else method
    operators = {name: {"method": method, **(kernel if "geodesic" in METHODS[method].options else {})}}
    if args.compare_paper and method != "eq14":
        operators["paper eq. (14)"] = {"method": "eq14", **kernel}
    if any(options["method"] == "fit" for options in operators.values()):
        # the local fit's numba kernels compile on their first call (cached on disk after it), or
        # load from numba's cache: timed apart, so the build time below is the build's
        from .fit.build import kernel_compilations

        start, before = time.perf_counter(), kernel_compilations()
        tiny = trimesh.creation.icosphere(subdivisions=1)
        LocalizedLBO(np.asarray(tiny.vertices), np.asarray(tiny.faces), progress=False)
        first_s = time.perf_counter() - start
        if kernel_compilations() > before:
            print(f"compiled the local fit's kernels in {first_s:.1f} s (once: numba caches them on disk)")
        elif first_s > 0.5:
            print(f"loaded the local fit's compiled kernels from numba's cache in {first_s:.1f} s")
    maps = []
    for name, options in operators.items():
        start = time.perf_counter()
        op = LocalizedLBO(v, f, **options)  # a progress bar only when the build lasts
        built = time.perf_counter() - start
        h = mean_curvature(v, f, operator=op).numpy()
        rel = np.abs(h * radius - 1.0)
        print(f"{name}: {op.extra_repr()}")
        print(
            f"  build: {built:.2f} s, {op.nnz / len(v):.0f} entries per row; mean curvature H (exact 1/R = {1 / radius:.6g}):"
        )
        print(f"  relative error  max {rel.max():.2e}   mean {rel.mean():.2e}   median {np.median(rel):.2e}")
        refereed = fallback_summary(op)["refereed"] if getattr(op, "row_fallback", None) is not None else 0
        if refereed:
            # on a sphere the coarse rows' referee takes the one-ring's value, exact there: say so
            plain = mean_curvature(v, f, operator=LocalizedLBO(v, f, **options, referee=False, progress=False)).numpy()
            print(
                f"  ({refereed} coarse rows refereed: on a sphere the "
                f"one-ring's value is exact; the plain fit, referee=False: max {np.abs(plain * radius - 1.0).max():.2e})"
            )
        maps.append((name, h, rel))
    path = picture_path(
        None if args.out is None else (str(as_path(args.out, "--out")) if args.out else ""), "torch_lbo_demo.png"
    )
    if path is None:
        return 0
    plt = pyplot()
    if plt is None:
        return 0
    fig = plt.figure(figsize=(5.5 * len(maps), 4.8))
    for k, (name, _, rel) in enumerate(maps):
        ax = fig.add_subplot(1, len(maps), k + 1, projection="3d")
        sc = ax.scatter(v[:, 0], v[:, 1], v[:, 2], c=rel * 100, s=4, cmap="viridis")
        ax.set_box_aspect((1, 1, 1))
        ax.set_title(f"{name}: |H R - 1| (%), {len(v)} vertices", fontsize=9)
        fig.colorbar(sc, ax=ax, shrink=0.7, label="relative error of H (%)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    print(f"picture: {path}")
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
        out = as_path(args.out, "--out")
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
    from .eq14.parameters import PRESETS
    from .experiments import fit_time_law, paper_t_grid

    grid = paper_t_grid() if args.grid == "paper" else None
    for mesh_type in args.mesh_types:
        fit = fit_time_law(mesh_type, levels=args.levels, t_grid=grid)
        beta, gamma = PRESETS[mesh_type]
        print(f"{mesh_type}: fitted t = {fit.beta:.4g} d^{fit.gamma:.4f}   (paper: {beta} d^{gamma})")
        for name, ts in fit.best_t.items():
            cells = ", ".join(
                f"d={d:.4g}: t={t:.3g} (err {e:.2g})" for d, t, e in zip(fit.d, ts, fit.best_error[name], strict=True)
            )
            print(f"  {name}: {cells}")
    return 0


def _atomic_write(path: Path, text: str) -> None:
    """Write through a temporary file and rename, so a crash never leaves half a file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _mesh_command(args: argparse.Namespace) -> int:
    from .experiments import user_mesh

    run = {"curvature": user_mesh.run_curvature, "operator": user_mesh.run_operator, "check": user_mesh.run_check}
    return run[args.command](args)


# The commands on a user's mesh: (help line, description with an example, whether it builds).
_MESH_COMMANDS = {
    "curvature": (
        "per-vertex signed mean curvature of a mesh file, as .npy, .csv or .ply",
        "Builds the operator (--method, default the local fit) on the mesh that torch_lbo.load_mesh "
        "reads from MESH and writes the signed mean curvature H = s |L x| / 2 of every vertex "
        "(+1/R on a sphere of radius R with outward faces): .npy (float64) or .csv (a header, one "
        "value per line), one value per vertex of the file (NaN where load_mesh dropped one), or "
        ".ply, the mesh as loaded with a 'mean_curvature' vertex property.\n\n"
        "example: torch-lbo curvature bunny.ply --out H.npy",
    ),
    "operator": (
        "build the operator of a mesh file and save it (the cache's format)",
        "Builds LocalizedLBO(--method, --order) on the mesh that torch_lbo.load_mesh reads from MESH, "
        "saves it with op.save (load it with torch_lbo.LocalizedLBO.load) and prints its shape, "
        "entries per row, build time and the rows that fell back to a lower degree (row_order) and, for "
        "the local fit, why (row_fallback: rows per reason).\n\n"
        "example: torch-lbo operator bunny.ply --out bunny_op.pt --method intrinsic-delaunay",
    ),
    "check": (
        "report what the library sees in a mesh file and what each operator will do with it",
        "Reads MESH (any format torch_lbo.load_mesh reads) and reports vertices, faces, connected "
        "components, boundary loops, non-manifold edges (with the first) and vertices, orientation, "
        "degenerate and duplicate faces, unreferenced vertices, what load_mesh changes, and what each "
        "method of torch_lbo.METHODS does with the mesh: the checks its builder runs before any work "
        "(no operator is built, so it is fast on any mesh). Exit status 0 when every method accepts "
        "the mesh as load_mesh returns it, 1 otherwise.\n\n"
        "example: torch-lbo check scan.obj",
    ),
}


def _mesh_parser_options(parser: argparse.ArgumentParser, command: str) -> None:
    parser.add_argument(
        "mesh", metavar="MESH", help="a mesh file: OBJ, PLY, OFF, STL, GLB/GLTF, ... (~ and $VARS expanded)"
    )
    if command == "check":
        return
    from .geodesics import BACKENDS

    suffixes = ".npy, .csv or .ply" if command == "curvature" else ".pt"
    parser.add_argument("--out", required=True, help=f"the file to write ({suffixes})")
    parser.add_argument(
        "--method",
        default=DEFAULT_METHOD,
        choices=list(METHODS),
        help="the operator: " + "; ".join(f"{k}: {m.description}" for k, m in METHODS.items()),
    )
    parser.add_argument("--order", type=int, default=None, choices=[2, 3, 4, 5, 6], help="the local fit's order (4)")
    parser.add_argument("--geodesic", default=None, choices=list(BACKENDS), help="eq. (14)'s distances (exact)")
    parser.add_argument(
        "--min-radius",
        type=float,
        default=None,
        help="the local fit's smallest radius, in the mesh's units (e.g. a few mean edge lengths): H of a "
        "scan at one length, the same on every triangulation of it (default: the mesh's own spacing)",
    )


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The CLI's parser; a subcommand's options (and the registries behind their choices, which
    import torch) are only filled in for ``command``, so that ``torch-lbo --help`` stays fast."""
    parser = argparse.ArgumentParser(prog="torch-lbo", description="Laplace-Beltrami operator tools")
    parser.add_argument("-v", "--verbose", action="store_true", help="log what the library does")
    sub = parser.add_subparsers(dest="command")
    demo = sub.add_parser(
        "demo", help="build the default operator (and the paper's) on a sphere and check its mean curvature"
    )
    tables = sub.add_parser("paper-tables", help="reproduce the paper's Tables 1 and 2 (paper values beside ours)")
    fit = sub.add_parser("fit-parameters", help="the Section 5 fitting of t = beta d^gamma on B0-B2")
    for name, (short, description) in _MESH_COMMANDS.items():
        wrapped = "\n\n".join(textwrap.fill(p, 92) for p in description.split("\n\n"))
        mesh_parser = sub.add_parser(
            name, help=short, description=wrapped, formatter_class=argparse.RawDescriptionHelpFormatter
        )
        mesh_parser.set_defaults(run=_mesh_command)
        if command == name:
            _mesh_parser_options(mesh_parser, name)
    if command == "demo":
        from .eq14.parameters import PRESETS
        from .geodesics import BACKENDS

        demo.add_argument("--subdivisions", type=int, default=4, help="icosphere subdivisions (4: 2,562 vertices)")
        demo.add_argument("--radius", type=float, default=1.0, help="sphere radius (the exact H is 1/radius)")
        demo.add_argument(
            "--method",
            default=DEFAULT_METHOD,
            choices=list(METHODS),
            help="the operator: " + "; ".join(f"{k}: {m.description}" for k, m in METHODS.items()),
        )
        demo.add_argument("--correction", choices=list(_CORRECTION_CHOICES), default=None, help=argparse.SUPPRESS)
        demo.add_argument(
            "--no-compare",
            dest="compare_paper",
            action="store_false",
            help="do not build the paper's eq. (14) beside the chosen operator",
        )
        demo.add_argument("--preset", default="unstructured", choices=list(PRESETS), help="eq. (14)'s law")
        demo.add_argument("--geodesic", default="exact", choices=list(BACKENDS), help="eq. (14)'s distances")
        demo.add_argument(
            "--out",
            default=None,
            help="picture of the errors (default: torch_lbo_demo.png in the temp folder; '' for none)",
        )
    elif command == "paper-tables":
        from .experiments import METHODS as TABLE_METHODS
        from .experiments import SURFACES

        tables.add_argument("--table", type=int, default=0, choices=[1, 2], help="one table (default: both)")
        tables.add_argument("--levels", type=int, nargs="+", default=[1, 2, 3, 4, 5], choices=[1, 2, 3, 4, 5])
        tables.add_argument(
            "--methods",
            nargs="+",
            default=["ours", "cotan", "mesh", "pcd"],
            choices=list(TABLE_METHODS),
            help="; ".join(f"{k}: {m.description}" for k, m in TABLE_METHODS.items()),
        )
        tables.add_argument("--surfaces", nargs="+", default=list(SURFACES), choices=list(SURFACES))
        tables.add_argument(
            "--points",
            default="all",
            choices=["all", "mesh1"],
            help="Table 2: every vertex in [-1,1]^2 (the paper's) or mesh 1's vertices at every level",
        )
        tables.add_argument("--out", default="", help="directory for tableN.md and the log-log plots")
    elif command == "fit-parameters":
        from .eq14.parameters import PRESETS

        fit.add_argument("--mesh-types", nargs="+", default=list(PRESETS), choices=list(PRESETS))
        fit.add_argument("--levels", type=int, default=4)
        fit.add_argument(
            "--grid",
            default="log",
            choices=["log", "paper"],
            help="t grid: 1,500 log-spaced values in [1e-6, 0.1], or the paper's j*1e-4, j=1..1000",
        )
    demo.set_defaults(run=_demo)
    tables.set_defaults(run=_paper_tables)
    fit.set_defaults(run=_fit_parameters)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s")
    return int(args.run(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
