"""Messages that are true: warnings at the caller's line with a remedy, non-manifold input named as
such, grammar, reprs, expanded paths, progress bars only for work that lasts."""

import os
import warnings

import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import LocalizedLBO, load_mesh, mean_curvature
from torch_lbo.cache import cache_path, cached_operator
from torch_lbo.experiments import regular_grid

BUNNY = os.path.join(os.path.dirname(__file__), "data", "bunny_small.ply")


@pytest.fixture(scope="module")
def fin():
    """A plane with a fin on its interior edge [40, 41]: three triangles share that edge."""
    uv, f = regular_grid(8, -1, 1)
    v = np.column_stack([uv, np.zeros(len(uv))])
    v2 = np.vstack([v, (v[40] + v[41]) / 2 + [0, 0, 0.1]])
    return v2, np.vstack([f, [[40, 41, len(v)]]])


def recorded(call):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = call()
    return result, caught


@pytest.mark.parametrize(
    "entry",
    ["LocalizedLBO", "cached_operator", "mean_curvature", "deprecated"],
)
def test_warnings_point_at_the_callers_line(entry, tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=1)  # 42 vertices: eq. (14)-quartic falls back on every row
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    options = {"method": "eq14-quartic", "geodesic": "euclidean"}
    calls = {
        "LocalizedLBO": lambda: LocalizedLBO(v, f, **options),
        "cached_operator": lambda: cached_operator(v, f, cache_dir=tmp_path, **options),
        "mean_curvature": lambda: mean_curvature(v, f, **options),
        "deprecated": lambda: LocalizedLBO(v, f, correction=None, geodesic="euclidean"),
    }
    _, caught = recorded(calls[entry])
    assert caught, "no warning"
    for w in caught:
        assert w.filename == __file__, (w.filename, str(w.message))


def test_the_fallback_warning_names_the_remedy():
    v, f = load_mesh(BUNNY)  # a coarse scan: most rows of the local fit reach degree 2 only
    op, caught = recorded(lambda: LocalizedLBO(v, f))
    (w,) = [w for w in caught if "fell back" in str(w.message)]
    assert w.filename == __file__
    assert "pass order=2" in str(w.message) and "finer mesh" in str(w.message)
    assert int((op.row_order == 2).sum()) > 0.5 * len(v)
    # the remedy it names silences it (every row is built at the degree it reached)
    _, caught = recorded(lambda: LocalizedLBO(v, f, order=2))
    assert not [w for w in caught if "fell back" in str(w.message)]


def test_mean_curvature_names_a_non_manifold_edge(fin):
    v, f = fin
    with pytest.raises(ValueError, match=r"non-manifold edge.*first: edge \[40, 41\], 3 triangles.*sign of H") as info:
        mean_curvature(v, f)
    assert "consistently oriented" not in str(info.value) and "fix_winding" not in str(info.value)
    assert "mean_curvature_normal" in str(info.value)


def test_the_default_operator_says_what_it_does_at_a_non_manifold_edge(fin):
    v, f = fin
    op, caught = recorded(lambda: LocalizedLBO(v, f))
    (w,) = [w for w in caught if "non-manifold" in str(w.message)]
    assert "edge [40, 41], 3 triangles" in str(w.message) and "no sheet's Laplacian" in str(w.message)
    assert w.filename == __file__
    assert op.shape == (len(v), len(v))


def test_options_a_method_does_not_take_in_the_right_number():
    m = trimesh.creation.icosphere(subdivisions=1)
    with pytest.raises(
        ValueError, match=r"^`preset` does not apply to method='fit' \(it takes `order`, `referee` and `min_radius`\)"
    ):
        LocalizedLBO(m, method="fit", preset="regular")
    with pytest.raises(ValueError, match=r"^`t`, `r` and `eta` do not apply to method='intrinsic-delaunay'.*drop them"):
        LocalizedLBO(m, method="intrinsic-delaunay", t=1.0, r=1.0, eta=0.1)


def test_reprs_of_the_public_objects():
    from torch_lbo import diffusion_operator
    from torch_lbo.baselines import CotanLaplacian
    from torch_lbo.nn import DiffusionBlock, pack_operators

    a, b = trimesh.creation.icosphere(subdivisions=1), trimesh.creation.icosphere(subdivisions=2)
    packed = pack_operators([diffusion_operator(a), diffusion_operator(b)])
    assert repr(packed).startswith("PackedOperator(meshes=2 (vertices 42, 162), shape=(204, 204), nnz=")
    assert "spectrum_bounded=True" in repr(packed)
    assert "CotanLaplacian(shape=(42, 42), nnz=282, dtype=torch.float64" in repr(CotanLaplacian(a.vertices, a.faces))
    assert "LaplacianDiffusion(channels=4, time in [0.001, 0.001], max_steps=32)" in repr(DiffusionBlock(4))
    assert repr(packed._pair_for(torch.float32, torch.device("cpu"))).startswith(
        "CSRPair(shape=(204, 204), nnz=1404, dtype=torch.float32"
    )
    assert repr(load_mesh(BUNNY)) == "LoadedMesh(1241 vertices, 2478 faces, from 1241 file vertices; changes: none)"


def test_tilde_and_variables_are_expanded_in_path_arguments(tmp_path, monkeypatch):
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("SCRATCH_FOR_TEST", str(tmp_path / "scratch"))
    monkeypatch.chdir(tmp_path)
    m = trimesh.creation.icosphere(subdivisions=1)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    op = cached_operator(v, f, cache_dir="~/x", method="intrinsic-delaunay")
    assert cache_path(v, f, "~/x", method="intrinsic-delaunay").parent == home / "x"
    assert list((home / "x").glob("*.pt")) and not (tmp_path / "~").exists()
    cached_operator(v, f, cache_dir="$SCRATCH_FOR_TEST/ops", method="intrinsic-delaunay")
    assert list((tmp_path / "scratch" / "ops").glob("*.pt")) and not (tmp_path / "$SCRATCH_FOR_TEST").exists()
    monkeypatch.setenv("TORCH_LBO_CACHE", "~/env-cache")
    cached_operator(v, f, method="intrinsic-delaunay")
    assert list((home / "env-cache").glob("*.pt"))
    op.save("~/op.pt")
    assert (home / "op.pt").is_file() and torch.equal(LocalizedLBO.load("~/op.pt").values, op.values)
    m.export(home / "sphere.obj")
    assert load_mesh("~/sphere.obj").vertices.shape == (42, 3)
    from torch_lbo.datasets import mesh_files

    assert mesh_files("~") == [home / "sphere.obj"]
    with pytest.raises(NotADirectoryError, match="`directory` '~/nowhere' is not a folder"):
        mesh_files("~/nowhere")
    with pytest.raises(TypeError, match="`cache_dir` must be a str or a path, got int"):
        cached_operator(v, f, cache_dir=3)


def test_no_progress_bar_for_a_short_build(capsys):
    m = trimesh.creation.icosphere(subdivisions=4)  # 2,562 rows: above the row threshold, ~0.1 s
    LocalizedLBO(m.vertices, m.faces)
    assert "local fit" not in capsys.readouterr().err
    LocalizedLBO(m.vertices, m.faces, progress=True)
    assert "local fit" in capsys.readouterr().err


def test_the_bar_of_a_long_build_is_delayed_not_dropped():
    from torch_lbo.progress import AUTO_DELAY, progress_bar

    with progress_bar(10_000, "x", None) as bar:
        assert not bar.disable and bar.delay == AUTO_DELAY >= 1.0
    with progress_bar(10, "x", None) as bar:
        assert bar.disable
    with progress_bar(10, "x", True) as bar:
        assert not bar.disable and bar.delay == 0
