"""The paper's table runner: a registry of methods and the errors of each on each mesh level."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from ..baselines import CotanLaplacian, MeshLaplacian, PCDLaplacian
from ..module import LocalizedLBO
from ..progress import progress_bar
from ..storage.operator import SparseOperator
from .meshes import graph_vertices
from .paper import PAPER_TABLES, TABLE_PRESETS, evaluation_rows, max_curvature_error, paper_mesh
from .surfaces import SURFACES

__all__ = ["METHODS", "TABLE_TITLES", "Method", "format_table", "method_operator", "paper_table_errors"]


@dataclass(frozen=True)
class Method:
    """A method of the tables: what it is and how its operator is built.

    ``build(vertices, faces, rows, preset)`` returns a :class:`torch_lbo.storage.operator.SparseOperator`
    of the given rows, with the table's preset where the method has parameters.
    """

    description: str
    build: Callable[[np.ndarray, np.ndarray, np.ndarray, str], SparseOperator]


#: Methods of :func:`paper_table_errors` (and of ``torch-lbo paper-tables --methods``).
METHODS: dict[str, Method] = {
    "ours": Method(
        "eq. (14), exact geodesics, the table's preset, scale=1.0, eta=1e-4",
        lambda v, f, rows, preset: LocalizedLBO(
            v, f, method="eq14", preset=preset, scale=1.0, rows=rows, progress=False
        ),
    ),
    "default": Method(
        "the library's default operator: local fit (GMLS) order 4, 28 surface neighbours, per-row "
        "order choice (LocalizedLBO(V, F), docs/local-fit.md); no preset, the table meshes are open "
        "graphs and the points interior",
        lambda v, f, rows, preset: LocalizedLBO(v, f, rows=rows, progress=False),
    ),
    "ours-dgpc": Method(
        "eq. (14) as 'ours' with compiled DGPC geodesics (geodesic='dgpc', docs/geodesics-dgpc.md)",
        lambda v, f, rows, preset: LocalizedLBO(
            v, f, method="eq14", preset=preset, scale=1.0, rows=rows, geodesic="dgpc", progress=False
        ),
    ),
    "ours-windows": Method(
        "eq. (14) as 'ours' with compiled exact window geodesics (geodesic='windows', docs/geodesics-dgpc.md)",
        lambda v, f, rows, preset: LocalizedLBO(
            v, f, method="eq14", preset=preset, scale=1.0, rows=rows, geodesic="windows", progress=False
        ),
    ),
    "cotan": Method(
        "cotangent scheme, mixed Voronoi mass (Meyer et al. 2003), no edge flips",
        lambda v, f, rows, preset: CotanLaplacian(v, f, rows=rows),
    ),
    "mesh": Method(
        "mesh Laplacian (Belkin et al. 2008): eq. (14) with chord distances, same t and r as 'ours'",
        lambda v, f, rows, preset: MeshLaplacian(v, f, preset=preset, scale=1.0, rows=rows, progress=False),
    ),
    "pcd": Method(
        "PCD Laplacian (Belkin et al. 2009): weighted-PCA tangent plane, ball projected and "
        "Delaunay-triangulated in it for the weights, chord distances, same t and r as 'ours'",
        lambda v, f, rows, preset: PCDLaplacian(v, f, preset=preset, scale=1.0, rows=rows, progress=False),
    ),
    "corrected": Method(
        "eq. (14) with quartic moment correction (quadratic fallback), half the table preset's t, "
        "r = 6 sqrt(t), exact geodesics, scale=1.0 (docs/beyond.md)",
        lambda v, f, rows, preset: LocalizedLBO(
            v, f, preset=preset, scale=1.0, rows=rows, method="eq14-quartic", progress=False
        ),
    ),
}


def method_operator(method: str, table: int, vertices: np.ndarray, faces: np.ndarray, rows: np.ndarray):
    """The operator of one method with the parameters stated in :data:`METHODS`."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}: choose from {sorted(METHODS)}")
    return METHODS[method].build(vertices, faces, rows, TABLE_PRESETS[table])


def paper_table_errors(
    table: int = 1,
    levels: list[int] | tuple[int, ...] = (1, 2, 3, 4, 5),
    methods: list[str] | tuple[str, ...] = ("ours", "cotan"),
    surfaces: list[str] | tuple[str, ...] = tuple(SURFACES),
    progress: bool | None = None,
    points: str = "all",
) -> dict[tuple[str, str], dict[int, float]]:
    """The paper's metric for each (surface, method) at each mesh level (1-based).

    Table 1: regular meshes of [-3, 3]^2 with 60 * 2^(k-1) intervals per side, evaluated at the
    121 points (i/5, j/5). Table 2: :func:`unstructured_grid` refined k-1 times by
    :func:`midpoint_subdivision`, evaluated at every vertex in [-1, 1]^2. Only those rows are
    built; ``points`` picks Table 2's points (:func:`evaluation_rows`).
    Returns ``{(surface, method): {level: error}}``.
    """
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"unknown method {m!r}: choose from {sorted(METHODS)}")
    out: dict[tuple[str, str], dict[int, float]] = {}
    jobs = [(k, s, m) for k in levels for s in surfaces for m in methods]
    mesh: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    with progress_bar(len(jobs), f"Table {table}", progress, unit="cell", auto_min=1) as bar:
        for k, s, m in jobs:
            if k not in mesh:
                mesh.clear()
                uv, faces = paper_mesh(table, k)
                mesh[k] = (uv, faces, evaluation_rows(table, uv, points))
            uv, faces, rows = mesh[k]
            surface = SURFACES[s]
            vertices = graph_vertices(surface, uv)
            op = method_operator(m, table, vertices, faces, rows)
            hn = op(torch.from_numpy(vertices)).numpy() / 2.0
            out.setdefault((s, m), {})[k] = max_curvature_error(hn, surface, uv[rows])
            bar.set_postfix_str(f"mesh {k} {s} {m}")
            bar.update(1)
    return out


TABLE_TITLES = {
    1: "Table 1: regular meshes of [-3,3]^2, spacing 0.1/2^(k-1), 121 points",
    2: "Table 2: unstructured meshes (Delaunay of a jittered point set, 1-to-4 refined), all vertices in [-1,1]^2",
}


def format_table(table: int, errors: dict, levels: list[int], methods: list[str], points: str = "all") -> str:
    """Markdown: ours / paper (ratio) per cell; '=' marks equality at the paper's printed digits."""
    paper = PAPER_TABLES[table]
    where = " (at the vertices of mesh 1 only)" if table == 2 and points == "mesh1" else ""
    lines = [
        f"{TABLE_TITLES[table]}{where}; metric max | |Lx|/2 - |H| |",
        "",
        "| surface | method | " + " | ".join(f"mesh {k}: ours / paper (ratio)" for k in levels) + " |",
        "|" + "---|" * (2 + len(levels)),
    ]
    for s in SURFACES:
        for m in methods:
            if (s, m) not in errors:
                continue
            cells = []
            for k in levels:
                ours = errors[(s, m)][k]
                if m not in paper[s]:  # a method of ours that the paper does not have
                    cells.append(f"{ours:.6g} / - (-)")
                    continue
                theirs = paper[s][m][k - 1]
                same = "=" if f"{ours:.6f}" == f"{theirs:.6f}" else f"{ours / theirs:.3f}"
                cells.append(f"{ours:.6g} / {theirs:.6f} ({same})")
            lines.append(f"| {s} | {m} | " + " | ".join(cells) + " |")
    lines += ["", "Methods:"] + [f"- {m}: {METHODS[m].description}" for m in methods]
    return "\n".join(lines)
