"""Why each local-fit row fell back (torch_lbo.fit.reasons, ``op.row_fallback``): codes consistent
with row_order, each reason on a mesh made to trigger it, the weights unchanged, save/load."""

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from numpy.testing import assert_allclose
from scipy.spatial import Delaunay

from torch_lbo import LocalizedLBO
from torch_lbo.experiments import jittered_icosphere
from torch_lbo.fit import CURVATURE_SCALE, REASONS, REFEREED, fallback_summary, reason_names
from torch_lbo.fit.rows import fit_operator
from torch_lbo.mesh.geometry import boundary_vertices

pytestmark = pytest.mark.filterwarnings("ignore:method='fit'.*fell back:UserWarning")

DATA = Path(__file__).parent / "data"
CODE = {r.name: r.code for r in REASONS}


def _arrays(m):
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def _cap(sub=2):
    """An icosphere cut below z = -0.3: an open surface, boundary rows at order 6."""
    v, f = _arrays(trimesh.creation.icosphere(subdivisions=sub))
    f = f[v[f].mean(1)[:, 2] > -0.3]
    used = np.unique(f)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    return v[used], remap[f]


def _noisy_sphere():
    m = trimesh.creation.icosphere(subdivisions=3)
    v = np.asarray(m.vertices) * (1 + 0.02 * np.random.default_rng(0).standard_normal((len(m.vertices), 1)))
    return v, np.asarray(m.faces)


# meshes made to trigger one reason each (and the reason they trigger)
MESHES = {
    "crease": (lambda: _arrays(trimesh.creation.box().subdivide().subdivide().subdivide()), "inconsistent"),
    "noise": (_noisy_sphere, "unresolved"),
    "thin_plate": (
        lambda: _arrays(trimesh.creation.box(extents=(1, 1, 0.02)).subdivide().subdivide().subdivide()),
        "unstable",
    ),
    "thin_torus": (
        lambda: _arrays(trimesh.creation.torus(1.0, 0.05, major_sections=64, minor_sections=4)),
        "curvature",
    ),
    "needle": (lambda: _arrays(trimesh.creation.cylinder(0.02, 2.0, sections=6)), "order2_unstable"),
    "cone": (lambda: _arrays(trimesh.creation.cone(0.3, 2.0, sections=12)), "lonely"),
}


def _fit(v, f, **kw):
    out = fit_operator(v, f, reasons=True, **kw)
    return out[3], out[-1]


def _check_consistent(level, code, asked):
    """The invariants between row_order and row_fallback; ``asked`` (R,) the order of each row's group."""
    low, scaled = code & (REFEREED - 1), (code & CURVATURE_SCALE) != 0
    refereed = (code & REFEREED) != 0
    assert (low[refereed] == CODE["none"]).all() and (level[refereed] == asked[refereed]).all(), (
        "a refereed row fell back"
    )
    at_m = level == asked
    assert (low[at_m & ~scaled] == CODE["none"]).all(), "a row at its order has a reason"
    assert (level[low == CODE["none"]] == asked[low == CODE["none"]]).all(), "a row with no reason fell back"
    order2 = [CODE[n] for n in ("unstable", "inconsistent", "unresolved")]
    assert np.isin(low[(level == 2) & (asked > 2)], order2).all(), "a row at order 2 without an order-m reason"
    assert np.isin(low[level == 0], [CODE["curvature"], CODE["order2_unstable"]]).all(), "a positive row"
    assert ((level == -1) == (low == CODE["lonely"])).all(), "lonely rows and zero rows differ"
    assert (at_m | (level == 2))[scaled].all(), "a row at the curvature scale is at order m or 2"
    assert np.isin(low[scaled], order2).all(), "a row at the curvature scale without an order-2 reason"


def _asked(v, f, order=4, boundary=6):
    asked = np.full(len(v), order)
    asked[boundary_vertices(f)] = boundary
    return asked


@pytest.mark.parametrize("name", [*MESHES, "cap"])
def test_reasons_are_consistent_with_row_order(name):
    v, f = _cap() if name == "cap" else MESHES[name][0]()
    level, code = _fit(v, f)
    assert code.dtype == np.int8 and code.shape == level.shape
    _check_consistent(level, code, _asked(v, f))


@pytest.mark.parametrize("name", list(MESHES))
def test_each_reason_appears_on_a_mesh_made_for_it(name):
    make, reason = MESHES[name]
    level, code = _fit(*make())
    summary = fallback_summary((level, code))
    assert summary["reason"][reason] > 0, (name, summary)
    assert sum(summary["reason"].values()) == summary["rows"] == len(level)
    assert_allclose(sum(summary["order"].values()), 1.0, err_msg="order shares do not sum to 1")
    if name == "noise":  # every row there is unresolved or inconsistent, and refitted at the curvature scale
        assert summary["curvature_scale"] == len(level) and summary["order"] == {2: 1.0}, summary


def test_codes_are_consistent_under_the_other_options():
    v, f = _arrays(trimesh.creation.box().subdivide().subdivide())
    for kw, asked in (
        ({}, _asked(v, f)),
        ({"retry_neighbours": 0}, _asked(v, f)),
        ({"curvature_scale": 0.0}, _asked(v, f)),
        ({"order": 3}, _asked(v, f, 3, 4)),
        ({"order": 6}, _asked(v, f, 6, 6)),
        ({"boundary_order": 4}, _asked(v, f, 4, 4)),
    ):
        level, code = _fit(v, f, **kw)
        _check_consistent(level, code, asked)
        if kw.get("curvature_scale") == 0.0:
            assert not (code & CURVATURE_SCALE).any(), "no row is at the curvature scale when it is off"
    # order 2 asked: a row that falls below it is a positive row; at 2 it may carry `unstable`
    # (the order-2 weights on the 14 nearest replaced the order-m ones)
    level, code = _fit(*MESHES["needle"][0](), order=2)
    assert np.isin(code[level == 0], [CODE["curvature"], CODE["order2_unstable"]]).all()
    assert (level == 0).any()


def test_retried_rows_keep_the_reason_of_the_fit_used():
    # test_local_fit's refined graph: one-sided stencils on a few lines are unstable and retried on
    # more neighbours; a retried row that was taken is at order m, reason none
    xy = np.random.default_rng(0).uniform(0, 1, (150, 2))
    v, f = np.column_stack([xy, np.zeros(len(xy))]), Delaunay(xy).simplices
    for _ in range(2):
        v, f = trimesh.remesh.subdivide(v, f)
    v, f = np.asarray(v), np.asarray(f)
    v[:, 2] = 0.3 * np.sin(2 * v[:, 0]) * np.cos(v[:, 1])
    asked = _asked(v, f)
    _, _, _, level0, code0 = fit_operator(v, f, curvature_scale=0.0, retry_neighbours=0, reasons=True)
    indptr, _, _, level, code = fit_operator(v, f, curvature_scale=0.0, reasons=True)
    retried = np.diff(indptr) > 48  # wider than any first fit: a refit on more neighbours was taken
    assert retried.any()
    assert (level[retried] == asked[retried]).all() and (code[retried] == CODE["none"]).all()
    rescued = (level0 < asked) & (level == asked)
    assert (code0[rescued] == CODE["unstable"]).any(), "no row was rescued from `unstable` by the retry"
    _check_consistent(level, code, asked)
    _check_consistent(level0, code0, asked)


def test_the_weights_are_those_of_the_code_before_the_reasons():
    """tests/data/fit_reference.npz: built by the code before row_fallback (same commit's fit); the
    thin torus's rows rebuilt when fits with a Cholesky pivot <= MIN_PIVOT became singular and are
    refitted on spread stencils (its tube of 4 vertices puts the stencils on ~4 lines: 47 rows had
    been kept at order 4 there)."""
    ref = np.load(DATA / "fit_reference.npz")
    t = trimesh.creation.torus(1.0, 0.05, major_sections=64, minor_sections=4)
    for name, (v, f) in {"jittered": jittered_icosphere(2), "cap": _cap(), "thin_torus": _arrays(t)}.items():
        op = LocalizedLBO(v, f, progress=False, referee=False)  # the fit's own rows (the referee: test_referee.py)
        for key, got in (
            ("indptr", op.crow_indices),
            ("indices", op.col_indices),
            ("values", op.values),
            ("row_order", op.row_order),
        ):
            # bit-for-bit on the machine that wrote the file; another CPU's BLAS may round differently
            tol = 1e-9 * float(np.abs(ref[f"{name}_values"]).max()) if key == "values" else 0
            assert_allclose(got.numpy(), ref[f"{name}_{key}"], rtol=0, atol=tol, err_msg=f"{name}: {key} changed")
        _check_consistent(op.row_order.numpy(), op.row_fallback.numpy(), _asked(v, f))


def test_module_buffer_summary_and_save_load(tmp_path):
    v, f = _noisy_sphere()
    op = LocalizedLBO(v, f, progress=False)
    assert op.row_fallback.dtype == torch.int8 and op.row_fallback.shape == (len(v),)
    s = fallback_summary(op)
    assert s == fallback_summary((op.row_order, op.row_fallback))
    assert s["rows"] == len(v) and s["reason"]["unresolved"] > 0 and s["curvature_scale"] == len(v)
    assert reason_names([CODE["unresolved"] | CURVATURE_SCALE, 0]) == ["unresolved+curvature_scale", "none"]
    op.save(tmp_path / "op.pt")
    back = LocalizedLBO.load(tmp_path / "op.pt")
    assert torch.equal(back.row_fallback, op.row_fallback) and fallback_summary(back) == s
    # a subset of rows records the codes of those rows
    sub = LocalizedLBO(v, f, rows=[5, 0, 7], progress=False)
    assert torch.equal(sub.row_fallback, op.row_fallback[[5, 0, 7]])
    # a file saved before row_fallback loads without it
    del op._buffers["row_fallback"]
    op.save(tmp_path / "old.pt")
    old = LocalizedLBO.load(tmp_path / "old.pt")
    assert getattr(old, "row_fallback", None) is None and torch.equal(old.values, back.values)
    with pytest.raises(ValueError, match="no `row_fallback`"):
        fallback_summary(old)
    # other methods have none
    assert getattr(LocalizedLBO(v, f, method="intrinsic-delaunay"), "row_fallback", None) is None
