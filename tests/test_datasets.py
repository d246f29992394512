from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
import trimesh

from torch_lbo import LocalizedLBO
from torch_lbo.datasets import mesh_files, precompute_operators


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
