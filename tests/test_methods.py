"""The registry of methods and the `method=` vocabulary: one record per method, the deprecated spellings."""

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import METHODS, BuildOptions, LocalizedLBO, diffusion_operator, localized_lbo, mean_curvature
from torch_lbo.methods import methods_table

DOCS = Path(__file__).resolve().parent.parent / "docs" / "operator.md"


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=2)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_every_method_has_a_loadable_builder_and_a_complete_record():
    assert set(METHODS) == {"fit", "eq14", "eq14-symmetric", "eq14-quadratic", "eq14-quartic", "intrinsic-delaunay"}
    for name, m in METHODS.items():
        assert m.name == name and callable(m.load_builder())
        assert m.role in ("pointwise", "diffusion") and m.bytes_per_entry > 0 and m.reference
        assert m.role == "diffusion" or not m.symmetric
    assert [k for k, m in METHODS.items() if m.role == "diffusion"] == ["eq14-symmetric", "intrinsic-delaunay"]


def test_the_docs_table_is_the_registry():
    text = DOCS.read_text()
    assert methods_table() in text, "docs/operator.md's methods table is stale: paste methods_table()"


@pytest.mark.parametrize("method", list(METHODS))
def test_each_method_builds_and_says_what_it_is(sphere, method):
    v, f = sphere
    options = {"geodesic": "euclidean"} if "geodesic" in METHODS[method].options else {}
    op = LocalizedLBO(v, f, method=method, progress=False, **options)
    record = METHODS[method]
    assert op.method == method and op.role == record.role and op.symmetric == record.symmetric
    assert f"method={method!r}" in repr(op)
    if record.consistency_order > 0:  # coarse: rows may fall back, never above what the method claims
        assert 0 <= int(op.row_order.min()) and int(op.row_order.max()) <= max(record.consistency_order, 6)
    lx = op(torch.as_tensor(v))
    assert torch.isfinite(lx).all()
    # Delta x = -2 x on the unit sphere: every method is within 20% on 162 vertices
    np.testing.assert_allclose(lx.numpy(), -2 * v, atol=0.4, err_msg=method)


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ({"correction": None}, {"method": "eq14"}),
        ({"correction": "quartic"}, {"method": "eq14-quartic"}),
        ({"correction": "quadratic"}, {"method": "eq14-quadratic"}),
        ({"correction": None, "symmetric": True}, {"method": "eq14-symmetric"}),
        ({"correction": "gmls"}, {"method": "fit"}),
    ],
)
def test_correction_keeps_working_bit_for_bit_with_a_warning_naming_the_replacement(sphere, old, new):
    v, f = sphere
    kernel = {} if new["method"] == "fit" else {"geodesic": "exact"}
    with pytest.warns(DeprecationWarning, match=f"method={new['method']!r}"):
        a = LocalizedLBO(v, f, progress=False, **kernel, **old)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        b = LocalizedLBO(v, f, progress=False, **kernel, **new)
    assert a.method == b.method == new["method"]
    for name, buf in b.named_buffers():
        assert torch.equal(buf, dict(a.named_buffers())[name]), name
    with pytest.warns(DeprecationWarning, match="use `op.method`"):
        assert a.correction == old["correction"]


def test_correction_level_keeps_its_old_encoding(sphere):
    v, f = sphere
    e = float(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1).mean())
    op = LocalizedLBO(v, f, method="eq14-quartic", r=1.2 * e, progress=False)  # too few neighbours: quadratic
    assert (op.row_order == 2).all()
    with pytest.warns(DeprecationWarning, match="use `op.row_order`"):
        assert (op.correction_level == 1).all()


def test_options_are_checked_once_with_the_fix_named(sphere):
    v, f = sphere
    with pytest.raises(ValueError, match="`method` must be one of .*got 'eq15'.*did you mean 'eq14'"):
        LocalizedLBO(v, f, method="eq15")
    with pytest.raises(TypeError, match="unknown build option `presets`; did you mean `preset`"):
        LocalizedLBO(v, f, method="eq14", presets="regular")
    with pytest.raises(TypeError, match="`dtype` must be a floating torch.dtype"):
        LocalizedLBO(v, f, dtype=torch.int32)
    with pytest.raises(ValueError, match="`workers` must be an integer >= 1"):
        LocalizedLBO(v, f, workers=0)
    with pytest.raises(ValueError, match="`max_memory` must be a positive number"):
        LocalizedLBO(v, f, max_memory=-1)
    with pytest.raises(ValueError, match="needs every row"):
        LocalizedLBO(v, f, method="eq14-symmetric", rows=[0, 1], geodesic="euclidean")
    with pytest.raises(ValueError, match="`symmetric=True` and method='eq14-quartic' do not combine"):
        LocalizedLBO(v, f, method="eq14-quartic", symmetric=True)
    with pytest.raises(ValueError, match="diffusion method"):
        diffusion_operator(v, f, method="fit")
    options = BuildOptions.create(method="eq14")
    assert options.geodesic == "exact" and options.preset == "unstructured" and options.dtype == torch.float64
    with pytest.raises(AttributeError):
        options.method = "fit"  # frozen: one set of options passed down


def test_the_one_call_function_and_curvature_take_method(sphere):
    v, f = sphere
    coo = localized_lbo(v, f, method="eq14", geodesic="euclidean")
    op = LocalizedLBO(v, f, method="eq14", geodesic="euclidean")
    assert torch.equal(coo.to_dense(), op.matrix.to_dense())
    h = mean_curvature(v, f, method="eq14-quartic", geodesic="euclidean").numpy()
    assert np.abs(h - 1).max() < 0.05


def test_the_cache_key_does_not_depend_on_the_spelling(sphere, tmp_path):
    from torch_lbo.cache import cache_path

    v, f = sphere
    a = cache_path(v, f, tmp_path, method="eq14", geodesic="exact")
    b = cache_path(v, f, tmp_path, correction=None)
    c = cache_path(v, f, tmp_path, method="eq14", geodesic="exact", workers=1, progress=False)
    d = cache_path(v, f, tmp_path, method="eq14-quartic")
    assert a == b == c and a != d
