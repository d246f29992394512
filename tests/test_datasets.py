import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import LocalizedLBO, TangentGradient
from torch_lbo.cache import cache_path, eigenbasis_path, gradient_path, load_eigenbasis
from torch_lbo.datasets import mesh_files, precompute, precompute_operators
from torch_lbo.spectral import eigs
from torch_lbo.storage.persistence import remove_stale_temporaries


def test_precompute_with_process_pool_and_resume(tmp_path):
    data = tmp_path / "meshes"
    data.mkdir()
    trimesh.creation.icosphere(subdivisions=2).export(data / "a.ply")
    trimesh.creation.box().export(data / "b.obj")
    arrays = trimesh.creation.icosphere(subdivisions=1)
    cache = tmp_path / "cache"
    files = precompute_operators(data, cache, progress=False)
    assert [p.exists() for p in files] == [True, True]
    assert mesh_files(data) == [data / "a.ply", data / "b.obj"]
    op = LocalizedLBO.load(files[0])
    assert op.shape == (162, 162)
    # resumable: a rerun only reads (same files, same bytes), mixed inputs, another executor
    stamps = [p.stat().st_mtime_ns for p in files]
    with ThreadPoolExecutor(2) as ex:
        again = precompute_operators(
            [data / "a.ply", data / "b.obj", (np.asarray(arrays.vertices), np.asarray(arrays.faces))],
            cache,
            executor=ex,
            progress=False,
        )
    assert again[:2] == files and [p.stat().st_mtime_ns for p in files] == stamps
    assert torch.equal(
        LocalizedLBO.load(again[2]).matrix.to_dense(), LocalizedLBO(arrays.vertices, arrays.faces).matrix.to_dense()
    )


def test_precompute_caches_every_product_of_every_mesh_in_one_task(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=1)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    cache = tmp_path / "cache"
    with ThreadPoolExecutor(2) as ex:
        found = precompute(
            [(v, f), sphere, (torch.from_numpy(v), torch.from_numpy(f))],
            cache,
            executor=ex,
            progress=False,
            operator=[{"order": 2}, {"method": "intrinsic-delaunay"}],
            eigenbasis={"k": 4, "element": "p1"},
            gradient={},
        )
    # the same mesh three ways (arrays, a trimesh, tensors): the same files
    assert found[0] == found[1] == found[2]
    ops, basis, grad = found[0]["operator"], found[0]["eigenbasis"], found[0]["gradient"]
    assert ops == [cache_path(v, f, cache, order=2), cache_path(v, f, cache, method="intrinsic-delaunay")]
    assert basis == eigenbasis_path(v, f, 4, cache, "p1") and grad == gradient_path(v, f, cache)
    assert sorted(cache.iterdir()) == sorted([*ops, basis, grad])
    loaded_grad, fresh = TangentGradient.load(grad), TangentGradient(v, f)
    x = torch.randn(len(v), 3, dtype=torch.float64)
    torch.testing.assert_close(loaded_grad(x), fresh(x), rtol=0, atol=0)
    torch.testing.assert_close(loaded_grad.frames, fresh.frames, rtol=0, atol=0)
    assert LocalizedLBO.load(ops[1]).method == "intrinsic-delaunay"
    loaded = load_eigenbasis(basis)
    torch.testing.assert_close(loaded.evals, eigs(v, f, k=4, element="p1").evals, rtol=1e-8, atol=1e-10)


def test_precompute_refuses_what_it_cannot_do_before_sending_any_task(tmp_path, monkeypatch):
    mesh = [trimesh.creation.icosphere(subdivisions=1)]
    with pytest.raises(ValueError, match=r"among \['eigenbasis', 'gradient', 'operator'\], got \['curvature'\]"):
        precompute(mesh, tmp_path, curvature={})
    with pytest.raises(ValueError, match="gradient parameters are order"):
        precompute(mesh, tmp_path, gradient={"order": 9})
    with pytest.raises(ValueError, match="k >= 1"):
        precompute(mesh, tmp_path, eigenbasis={"k": 0})
    with pytest.raises(ValueError, match="method"):
        precompute(mesh, tmp_path, operator={"method": "no-such-method"})
    with pytest.raises(TypeError, match="concurrent.futures.Executor, a dask.distributed Client"):
        precompute_operators(mesh, tmp_path, executor=object())
    with pytest.raises(ValueError, match='must be "dask"'):
        precompute_operators(mesh, tmp_path, executor="ray")
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if the dask extra were not installed
    with pytest.raises(ImportError, match=r"pip install 'torch-lbo\[dask\]'"):
        precompute_operators(mesh, tmp_path, executor="dask")
    assert not any(tmp_path.iterdir())


def test_a_failed_mesh_does_not_stop_the_others(tmp_path):
    good = trimesh.creation.icosphere(subdivisions=1)
    with ThreadPoolExecutor(1) as ex:
        with pytest.raises(FileNotFoundError):
            precompute_operators([tmp_path / "missing.obj", good], tmp_path / "cache", executor=ex, order=2)
        # raised once every task had ended: the good mesh's file is there already
        assert cache_path(good.vertices, good.faces, tmp_path / "cache", order=2).is_file()


def test_stale_temporary_files_are_removed_and_fresh_ones_kept(tmp_path):
    old, young = tmp_path / "a.pt.abcd_123.tmp", tmp_path / "b.pt.zyxw9876.tmp"
    foreign, entry = tmp_path / "notes.tmp", tmp_path / "a.pt"
    for p in (old, young, foreign, entry):
        p.write_bytes(b"x")
    for p in (old, foreign, entry):
        os.utime(p, (time.time() - 7200, time.time() - 7200))
    assert remove_stale_temporaries(tmp_path) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pt", "b.pt.zyxw9876.tmp", "notes.tmp"]
    assert remove_stale_temporaries(tmp_path / "nowhere") == 0
