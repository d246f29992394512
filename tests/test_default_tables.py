"""The default operator (local fit, GMLS order 4) on cheap cells of the paper's Table 1 and on the bunny.

Full tables: benchmarks/default_tables.py; real and hostile meshes: benchmarks/real_meshes.py
(figures in docs/local-fit.md, "Evaluation: paper tables and real meshes").
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from torch_lbo import LocalizedLBO, load_mesh
from torch_lbo.baselines import CotanLaplacian
from torch_lbo.experiments import METHODS, paper_table_errors

BUNNY = Path(__file__).parent / "data" / "bunny_small.ply"

# Cells where the default wins with a margin (measured ratios to min(ours, cotan) <= 0.45);
# coarse F3/F4/F6 cells do not all pass (docs/local-fit.md). F3 level 1 (a tanh cliff one spacing
# wide) passes without that margin since the curvature scale of the unresolved rows (0.72: its
# plateau rows next to the cliff are fitted at a larger radius that reaches the cliff).
CELLS = [(1, ("F1", "F2", "F3", "F5")), (2, ("F2", "F5"))]
MARGIN = {("F3", 1): 0.8}


def test_default_is_a_table_method():
    assert "default" in METHODS


@pytest.mark.parametrize(("level", "surfaces"), CELLS)
def test_default_beats_ours_and_cotan_on_cheap_table1_cells(level, surfaces):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # per-row order fallback warnings
        err = paper_table_errors(1, [level], ["default", "ours", "cotan"], list(surfaces), progress=False)
    for s in surfaces:
        best = min(err[(s, "ours")][level], err[(s, "cotan")][level])
        margin = MARGIN.get((s, level), 0.5)
        assert err[(s, "default")][level] < margin * best, (s, level, err[(s, "default")][level], best)


def test_bunny_default_has_no_wild_values_and_no_nan():
    mesh = load_mesh(BUNNY)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    x = torch.from_numpy(v)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        op = LocalizedLBO(v, f, progress=False)
    h = np.linalg.norm(op(x).numpy(), axis=1) / 2
    h_cotan = np.linalg.norm(CotanLaplacian(v, f)(x).numpy(), axis=1) / 2
    assert torch.isfinite(op.values).all()
    assert np.isfinite(h).all()
    assert (h > 10 * np.percentile(h_cotan, 99)).sum() == 0
    assert (op.row_order.numpy() >= 0).all()
