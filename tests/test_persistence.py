"""Save/load round trip, corrupt files, the content-hashed cache."""

import time

import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import LocalizedLBO
from torch_lbo.cache import cached_operator
from torch_lbo.persistence import cache_key


@pytest.fixture(scope="module")
def mesh():
    m = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(m.vertices), np.asarray(m.faces)


@pytest.mark.parametrize("options", [{}, {"symmetric": True}, {"correction": "quartic", "rows": [0, 5, 9]}])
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
    assert back.scale == op.scale and back.correction == op.correction and np.array_equal(back.ball_sizes, op.ball_sizes)
    assert list(tmp_path.iterdir()) == [tmp_path / "op.pt"]  # no temporary left behind


def test_corrupt_and_foreign_files(tmp_path, mesh):
    v, f = mesh
    path = tmp_path / "op.pt"
    LocalizedLBO(v, f, rows=[0, 1]).save(path)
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
