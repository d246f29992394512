"""The paper's experiments as a kit.

- :mod:`.surfaces`: test surfaces with exact curvature (F1-F6, B0-B2);
- :mod:`.meshes`: the paper's regular and unstructured grids, refinement, lifting;
- :mod:`.paper`: Tables 1 and 2 as printed, their meshes, points and metric;
- :mod:`.tables`: the registry of methods and the table runner (and its Markdown);
- :mod:`.fitting`: the Section 5 fitting of t = beta d^gamma;
- :mod:`.user_mesh`: the CLI's commands on a user's mesh file (``curvature``, ``operator``, ``check``).
"""

from __future__ import annotations

from .fitting import TimeLawFit, fit_power_law, fit_time_law, paper_t_grid
from .meshes import (
    graph_vertices,
    grid_points,
    jittered_icosphere,
    lattice_torus,
    midpoint_subdivision,
    random_sphere,
    regular_grid,
    torus_normals_and_curvature,
    unstructured_grid,
)
from .paper import (
    PAPER_TABLE1,
    PAPER_TABLE2,
    PAPER_TABLES,
    TABLE1_INTERVALS,
    TABLE_PRESETS,
    evaluation_rows,
    max_curvature_error,
    paper_mesh,
    table1_points,
)
from .surfaces import FITTING_SURFACES, SURFACES, Surface
from .tables import METHODS, TABLE_TITLES, Method, format_table, method_operator, paper_table_errors

__all__ = [
    "FITTING_SURFACES",
    "METHODS",
    "PAPER_TABLE1",
    "PAPER_TABLE2",
    "PAPER_TABLES",
    "SURFACES",
    "TABLE1_INTERVALS",
    "TABLE_PRESETS",
    "TABLE_TITLES",
    "Method",
    "Surface",
    "TimeLawFit",
    "evaluation_rows",
    "fit_power_law",
    "fit_time_law",
    "format_table",
    "graph_vertices",
    "grid_points",
    "jittered_icosphere",
    "lattice_torus",
    "max_curvature_error",
    "method_operator",
    "midpoint_subdivision",
    "paper_mesh",
    "paper_t_grid",
    "paper_table_errors",
    "random_sphere",
    "regular_grid",
    "table1_points",
    "torus_normals_and_curvature",
    "unstructured_grid",
]
