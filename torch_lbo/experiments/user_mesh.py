"""The CLI's commands on a user's mesh file: ``curvature``, ``operator`` and ``check``.

Each reads the file with :func:`torch_lbo.load_mesh` (``allow_nonmanifold=True``: the builders
decide what they accept, and ``check`` says which do), turns the library's warnings into
``warning:`` lines on stderr, and returns the exit status. ``check`` runs the checks each builder
runs before any work (:func:`torch_lbo.mesh.checks.check_mesh` with the method's
``accepts_flat_faces``, the manifold check of eq. (14)'s default exact geodesics), never a build,
so that it stays fast on any mesh.
"""

from __future__ import annotations

import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..fit.reasons import fallback_summary
from ..mesh.checks import as_path, check_arrays, check_manifold_edges, check_mesh, check_orientation
from ..mesh.loading import LoadedMesh, load_mesh
from ..mesh.readers import read_geometry
from ..mesh.report import MeshReport, describe_mesh, face_defects
from ..methods import METHODS, BuildOptions

__all__ = ["OUTPUT_SUFFIXES", "method_verdicts", "run_check", "run_curvature", "run_operator", "write_values"]

#: What ``torch-lbo curvature --out`` writes, by suffix.
OUTPUT_SUFFIXES = (".npy", ".csv", ".ply")


def _first_line(exc: BaseException) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__


def _with_warnings(call: Callable[[], Any]) -> Any:
    """``call()``, its warnings printed as ``warning: ...`` lines on stderr (not as file:line)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = call()
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    return out


def _load(command: str, path: str) -> LoadedMesh | None:
    try:
        return load_mesh(path, allow_nonmanifold=True)
    except (FileNotFoundError, ValueError) as exc:
        print(f"torch-lbo {command}: {exc}", file=sys.stderr)
        return None


def _build_options(args) -> dict[str, Any]:
    """The build keywords the command line gave (the method's defaults for the others)."""
    options: dict[str, Any] = {"method": args.method}
    if args.order is not None:
        options["order"] = args.order
    if args.geodesic is not None:
        options["geodesic"] = args.geodesic
    if getattr(args, "min_radius", None) is not None:
        options["min_radius"] = args.min_radius
    return options


def write_values(path: Path, values: np.ndarray, vertices: np.ndarray, faces: np.ndarray, name: str) -> None:
    """Per-vertex values as ``.npy`` (float64), ``.csv`` (a header line ``name``, one value per line)
    or ``.ply`` (ASCII: the mesh with a ``double name`` vertex property)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix.lower()
    if suffix == ".npy":
        np.save(path, values.astype(np.float64))
    elif suffix == ".csv":
        path.write_text(name + "\n" + "".join(f"{x:.17g}\n" for x in values.tolist()))
    elif suffix == ".ply":
        head = [
            "ply",
            "format ascii 1.0",
            "comment written by torch-lbo",
            f"element vertex {len(vertices)}",
            *(f"property double {c}" for c in "xyz"),
            f"property double {name}",
            f"element face {len(faces)}",
            "property list uchar int vertex_indices",
            "end_header",
        ]
        rows = (
            f"{x:.17g} {y:.17g} {z:.17g} {h:.17g}"
            for (x, y, z), h in zip(vertices.tolist(), values.tolist(), strict=True)
        )
        tris = (f"3 {a} {b} {c}" for a, b, c in faces.tolist())
        path.write_text("\n".join([*head, *rows, *tris]) + "\n")
    else:
        raise ValueError(f"`--out` must end in {', '.join(OUTPUT_SUFFIXES)}, got {str(path)!r}")


def run_curvature(args) -> int:
    """``torch-lbo curvature MESH --out FILE``: the signed mean curvature of every vertex."""
    from ..curvature import mean_curvature
    from ..module import LocalizedLBO

    out = as_path(args.out, "--out")
    if out.suffix.lower() not in OUTPUT_SUFFIXES:
        print(f"torch-lbo curvature: --out must end in {', '.join(OUTPUT_SUFFIXES)}, got {args.out!r}", file=sys.stderr)
        return 2
    mesh = _load("curvature", args.mesh)
    if mesh is None:
        return 1
    v, f = mesh.vertices.numpy(), mesh.faces.numpy()
    try:
        check_orientation(mesh.source_index.numpy()[f])  # before any build, in the file's vertex numbers
        start = time.perf_counter()
        op = _with_warnings(lambda: LocalizedLBO(v, f, **_build_options(args)))
        h = mean_curvature(v, f, operator=op).numpy()
    except ValueError as exc:
        print(f"torch-lbo curvature: {exc}", file=sys.stderr)
        return 1
    seconds = time.perf_counter() - start
    if out.suffix.lower() == ".ply":
        write_values(out, h, v, f, "mean_curvature")
        where = f"{len(h)} vertices of the mesh as loaded ({len(f)} faces)"
    else:  # one value per vertex of the file, NaN where load_mesh dropped the vertex
        per_file = np.full(len(mesh.vertex_map), np.nan)
        kept = mesh.vertex_map.numpy() >= 0
        per_file[kept] = h[mesh.vertex_map.numpy()[kept]]
        write_values(out, per_file, v, f, "mean_curvature")
        dropped = int((~kept).sum())
        where = f"{len(per_file)} vertices of the file" + (f" ({dropped} dropped by load_mesh: NaN)" if dropped else "")
    print(f"{op.extra_repr()}, built in {seconds:.2f} s")
    print(
        f"mean curvature H (signed, +1/R on an outward sphere): min {h.min():.6g}, median {np.median(h):.6g}, max {h.max():.6g}"
    )
    print(f"wrote {where} to {out}")
    return 0


def run_operator(args) -> int:
    """``torch-lbo operator MESH --out FILE``: build, save (the cache's format) and describe."""
    from ..module import LocalizedLBO

    out = as_path(args.out, "--out")
    mesh = _load("operator", args.mesh)
    if mesh is None:
        return 1
    try:
        op = _with_warnings(lambda: LocalizedLBO(mesh.vertices, mesh.faces, **_build_options(args)))
    except ValueError as exc:
        print(f"torch-lbo operator: {exc}", file=sys.stderr)
        return 1
    out.parent.mkdir(parents=True, exist_ok=True)
    op.save(out)
    per_row = np.diff(op.crow_indices.long().numpy())
    print(f"{op.extra_repr()}")
    print(f"  entries per row: mean {per_row.mean():.1f}, min {per_row.min()}, max {per_row.max()}")
    print(f"  build {op.build_seconds:.2f} s; {int(op.reaches_boundary.sum())} rows reach a boundary")
    order = getattr(op, "row_order", None)
    if order is not None:
        degrees, counts = np.unique(order.numpy(), return_counts=True)
        print(
            "  rows by degree reproduced (row_order): "
            + ", ".join(f"{d}: {c}" for d, c in zip(degrees, counts, strict=True))
        )
        if getattr(op, "row_fallback", None) is not None:
            summary = fallback_summary(op)
            print(
                "  rows by fallback reason (row_fallback): "
                + ", ".join(f"{k}: {c}" for k, c in summary["reason"].items() if c)
                + f"; {summary['curvature_scale']} refitted at the curvature scale"
            )
        top = METHODS[op.method].consistency_order if op.method != "fit" else op.order
        low = np.flatnonzero(order.numpy() < top)
        if len(low):
            first = ", ".join(map(str, mesh.source_index.numpy()[op.rows.numpy()[low[:10]]].tolist()))
            print(
                f"  {len(low)} rows fell back below degree {top} (first, file vertex numbers: {first}"
                f"{', ...' if len(low) > 10 else ''})"
            )
        else:
            print(f"  no row fell back: every row reproduces degree {top}")
    print(f"saved to {out} (load with torch_lbo.LocalizedLBO.load)")
    return 0


def method_verdicts(
    vertices: np.ndarray, faces: np.ndarray, report: MeshReport, numbers: np.ndarray | None = None
) -> dict[str, tuple[bool, str]]:
    """What each method of :data:`torch_lbo.METHODS` does with this mesh: (accepts, what it says),
    from the checks its builder runs before any work (nothing is built). ``numbers`` (V,): the
    vertex numbers the messages use (the file's, for a loaded mesh)."""
    named = faces if numbers is None else numbers[faces]
    out = {}
    nm = len(report.non_manifold_edges)
    door: dict[bool, ValueError | None] = {}  # check_mesh's verdict, once per allow_flat
    for flat in {m.accepts_flat_faces for m in METHODS.values()}:
        try:
            check_mesh(vertices, faces, allow_flat=flat)
            door[flat] = None
        except ValueError as exc:
            door[flat] = exc
    for name, record in METHODS.items():
        try:
            if door[record.accepts_flat_faces] is not None:
                raise door[record.accepts_flat_faces]
            geodesic = BuildOptions.create(method=name).geodesic
            if geodesic is not None:
                from ..geodesics import BACKENDS

                if BACKENDS[geodesic].needs_manifold:
                    check_manifold_edges(named)
        except ValueError as exc:
            out[name] = (False, _first_line(exc))
            continue
        notes = []
        if nm and name == "fit":
            notes.append(
                f"warns: a row at the {len(np.unique(report.non_manifold_edges))} vertices of non-manifold edges "
                "fits one surface through every sheet there, so its value is no sheet's Laplacian"
            )
        elif nm and record.name == "intrinsic-delaunay":
            notes.append("joins every sheet at a non-manifold edge (the tufted cover): heat flows between them")
        elif nm:
            notes.append(f"geodesic={geodesic!r} accepts non-manifold edges")
        if report.boundary_loops and name == "fit":
            notes.append("boundary rows get the next even order on a larger stencil")
        elif report.boundary_loops and name.startswith("eq14"):
            notes.append("rows whose ball reaches the boundary are biased (op.reaches_boundary)")
        out[name] = (True, "; ".join(notes))
    return out


def _first(items: np.ndarray, what: str, show: Callable[[Any], str] = str) -> str:
    return f"{len(items)}" + (f" (first: {what} {show(items[0])})" if len(items) else "")


def _file_defects(vertices: np.ndarray, faces: np.ndarray) -> dict[str, tuple[np.ndarray, str]]:
    """The defects of a file's arrays as they are (what check_mesh refuses, what load_mesh drops)."""
    v, f = check_arrays(vertices, faces)
    repeated, flat, dup = face_defects(f, v)
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    return {
        "degenerate faces, repeated index": (np.flatnonzero(repeated), "face"),
        "degenerate faces, zero area": (np.flatnonzero(flat), "face"),
        "duplicate faces": (np.flatnonzero(dup), "face"),
        "unreferenced vertices": (np.flatnonzero(~used), "vertex"),
    }


def run_check(args) -> int:
    """``torch-lbo check MESH``: what the library sees in the file; 1 when a builder refuses it."""
    path = as_path(args.mesh, "MESH")
    mesh = _load("check", args.mesh)
    if mesh is None:
        return 1
    v, f = mesh.vertices.numpy(), mesh.faces.numpy()
    src = mesh.source_index.numpy()
    print(f"{path}")
    raw_v, raw_f, _ = read_geometry(path)
    try:
        defects = _file_defects(raw_v, raw_f)
    except (TypeError, ValueError) as exc:
        defects = None
        print(f"  the file's arrays as they are: {_first_line(exc)}")
    if defects is not None:
        print(f"  in the file: {len(raw_v)} vertices, {len(raw_f)} faces")
        for what, (items, unit) in defects.items():
            print(f"    {what}: {_first(items, unit)}")
    changes = {k: c for k, c in mesh.report.items() if not k.startswith("loaded") and c}
    text = ", ".join(f"{k.replace('_', ' ')} {c}" for k, c in changes.items()) or "nothing to change"
    print(f"  load_mesh: {text}")
    report = describe_mesh(v, f)
    edge = lambda e: f"{src[e].tolist()}"  # noqa: E731 - the file's vertex numbers
    print(
        f"  the mesh as load_mesh returns it (file vertex numbers): {report.n_vertices} vertices, {report.n_faces} faces"
    )
    print(f"    connected components: {report.components}")
    print(f"    boundary loops: {report.boundary_loops} ({report.boundary_edges} boundary edges)")
    nm_text = _first(report.non_manifold_edges, "edge", edge)
    if len(report.non_manifold_edges):
        nm_text = nm_text[:-1] + f", {int(report.non_manifold_edge_uses[0])} triangles)"
    print(f"    non-manifold edges (3 or more triangles): {nm_text}")
    print(f"    non-manifold vertices (bowties): {_first(report.non_manifold_vertices, 'vertex', lambda i: src[i])}")
    oriented = "consistent" if report.consistently_oriented else "inconsistent: "
    if not report.consistently_oriented:
        oriented += f"{_first(report.misoriented_edges, 'edge', edge)} edges traversed twice the same way"
    print(f"    orientation: {oriented}")
    print("  what each method does with it (the checks its builder runs first; nothing is built):")
    verdicts = method_verdicts(v, f, report, src)
    groups: dict[tuple[bool, str], list[str]] = {}
    for name, verdict in verdicts.items():
        groups.setdefault(verdict, []).append(name)
    for (ok, text), names in groups.items():
        verb = ("accepts" if ok else "refuses") if len(names) == 1 else ("accept" if ok else "refuse")
        print(f"    {', '.join(names)}: {verb}{': ' + text if text else ''}")
    try:
        check_orientation(src[f])
        print("  torch-lbo curvature (signed H): accepts")
    except ValueError as exc:
        print(f"  torch-lbo curvature (signed H): refuses: {_first_line(exc)}")
    if defects is not None and any(len(items) for items, _ in defects.values()):
        print(
            "  the file's arrays passed directly (without load_mesh) are refused by the builders that do not take them:"
        )
        for flat in sorted({m.accepts_flat_faces for m in METHODS.values()}):
            try:
                check_mesh(raw_v, raw_f, allow_flat=flat)
            except (TypeError, ValueError) as exc:
                names = ", ".join(n for n, m in METHODS.items() if m.accepts_flat_faces == flat)
                print(f"    {names}: {_first_line(exc)}")
    refused = [n for n, (ok, _) in verdicts.items() if not ok]
    verdict = f"refused by {', '.join(refused)}" if refused else "every method accepts the mesh as load_mesh returns it"
    print(f"exit status {1 if refused else 0}: {verdict}")
    return 1 if refused else 0
