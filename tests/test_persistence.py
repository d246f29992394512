"""Save/load round trip, corrupt files, the content-hashed cache."""

import time
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import LocalizedLBO
from torch_lbo.cache import cached_operator
from torch_lbo.storage.persistence import cache_key


@pytest.fixture(scope="module")
def mesh():
    m = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(m.vertices), np.asarray(m.faces)


@pytest.mark.parametrize("options", [{}, {"method": "eq14-symmetric"}, {"method": "eq14-quartic", "rows": [0, 5, 9]}])
def test_round_trip_is_exact(tmp_path, mesh, options):
    v, f = mesh
    op = LocalizedLBO(v, f, **options)
    op.save(tmp_path / "op.pt")
    back = LocalizedLBO.load(tmp_path / "op.pt")
    assert dict(back.named_buffers()).keys() == dict(op.named_buffers()).keys()
    for name, b in op.named_buffers():
        other = dict(back.named_buffers())[name]
        if b.is_sparse:
            assert torch.equal(b.indices(), other.indices()) and torch.equal(b.values(), other.values())
        else:
            assert torch.equal(b, other)
    x = torch.randn(len(v), 3, dtype=torch.float64)
    assert torch.equal(op(x), back(x))
    assert back.scale == op.scale and back.method == op.method and np.array_equal(back.ball_sizes, op.ball_sizes)
    assert list(tmp_path.iterdir()) == [tmp_path / "op.pt"]  # no temporary left behind


def test_corrupt_and_foreign_files(tmp_path, mesh):
    v, f = mesh
    path = tmp_path / "op.pt"
    LocalizedLBO(v, f, rows=[0, 1], method="eq14").save(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="corrupt, truncated or another format.*build the operator again"):
        LocalizedLBO.load(path)
    torch.save({"something": 1}, path)
    with pytest.raises(ValueError, match="not a torch_lbo operator file"):
        LocalizedLBO.load(path)
    with pytest.raises(FileNotFoundError):
        LocalizedLBO.load(tmp_path / "missing.pt")


def test_cache_hit_skips_the_build(tmp_path, mesh):
    v, f = mesh
    t0 = time.perf_counter()
    first = cached_operator(v, f, cache_dir=tmp_path)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    second = cached_operator(v, f, cache_dir=tmp_path, workers=1, progress=False)  # same key
    hit = time.perf_counter() - t0
    assert torch.equal(first.matrix.values(), second.matrix.values())
    assert hit < build / 3, (hit, build)
    assert len(list(tmp_path.glob("*.pt"))) == 1
    # a corrupt cache file is rebuilt, not read
    path = next(tmp_path.glob("*.pt"))
    path.write_bytes(b"garbage")
    third = cached_operator(v, f, cache_dir=tmp_path)
    assert torch.equal(third.matrix.values(), first.matrix.values())


def test_cache_key_depends_on_mesh_options_not_on_workers(mesh):
    v, f = mesh
    base = cache_key(v, f, {})
    assert cache_key(v, f, {"workers": 2, "progress": True}) == base
    assert cache_key(v, f, {"preset": "regular"}) != base
    assert cache_key(v + 1e-12, f, {}) != base
    assert cache_key(v, f, {"t": np.full(len(v), 0.01)}) != cache_key(v, f, {"t": np.full(len(v), 0.02)})


@pytest.mark.parametrize(
    ("name", "options"),
    [
        ("format2_symmetric.pt", {"method": "eq14-symmetric", "geodesic": "euclidean"}),
        ("format2_corrected.pt", {"method": "eq14-quartic", "geodesic": "euclidean", "dtype": torch.float32}),
    ],
)
def test_files_of_the_previous_format_still_load(name, options):
    """Written by torch_lbo before the state_dict record (format 2: W as COO, M, ball sizes aside)."""
    m = trimesh.creation.icosphere(subdivisions=1)
    old = LocalizedLBO.load(Path(__file__).parent / "data" / name)
    new = LocalizedLBO(m.vertices, m.faces, **options)
    assert torch.equal(old.values, new.values) and torch.equal(old.col_indices, new.col_indices)
    assert np.array_equal(old.ball_sizes, new.ball_sizes) and old.method == new.method
    if new.symmetric:
        assert torch.equal(old.W.to_dense(), new.W.to_dense()) and torch.equal(old.M, new.M)


def test_state_dict_round_trip_without_a_build():
    m = trimesh.creation.icosphere(subdivisions=2)
    op = LocalizedLBO(m.vertices, m.faces, method="eq14-symmetric", geodesic="euclidean")
    back = LocalizedLBO.from_state_dict(op.state_dict())
    assert torch.equal(back.matrix.to_dense(), op.matrix.to_dense())
    assert torch.equal(back.W.to_dense(), op.W.to_dense())
    assert back.extra_repr() == op.extra_repr() and np.array_equal(back.ball_sizes, op.ball_sizes)
    # and load_state_dict into an operator of the same mesh restores the attributes too
    other = LocalizedLBO(m.vertices, m.faces, method="eq14-symmetric", geodesic="euclidean")
    other.scale = 123.0
    other.load_state_dict(op.state_dict())
    assert other.scale == op.scale
    with pytest.raises(ValueError, match="not the state_dict"):
        LocalizedLBO.from_state_dict({"values": op.values})


def test_a_file_of_an_unknown_version_names_it(tmp_path):
    path = tmp_path / "future.pt"
    torch.save({"format": "torch_lbo.LocalizedLBO", "format_version": 99, "library_version": "9.9"}, path)
    with pytest.raises(ValueError, match="format version 99.*torch_lbo 9.9.*build it again"):
        LocalizedLBO.load(path)
