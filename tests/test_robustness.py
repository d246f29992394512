"""Awkward but valid input: boundaries, tiny and float32 meshes, needles, units on several meshes."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import LocalizedLBO, load_mesh, mean_curvature_normal
from torch_lbo.experiments import regular_grid


def test_boundary_mask_and_bias_on_a_plane():
    uv, faces = regular_grid(40, -1.0, 1.0)
    v = np.column_stack([uv, np.zeros(len(uv))])
    op = LocalizedLBO(v, faces, preset="regular", scale=1.0, method="eq14")
    mask = op.reaches_boundary.numpy()
    dist = 1.0 - np.abs(uv).max(axis=1)
    assert mask[dist == 0].all()
    assert not mask[dist > op.r.numpy()].any()
    assert np.array_equal(mask, dist <= op.r.numpy() + 1e-12)  # flat: geodesic = Euclidean
    lin = op(torch.from_numpy(uv[:, 0] + 2 * uv[:, 1])).numpy()  # Delta = 0
    assert np.abs(lin[~mask]).max() < 1e-9
    assert np.abs(lin[dist == 0]).min() > 1.0  # the one-sided kernel's first moment
    closed = trimesh.creation.icosphere(subdivisions=2)
    assert not LocalizedLBO(closed.vertices, closed.faces, method="eq14").reaches_boundary.any()


def test_tiny_meshes():
    tet = trimesh.creation.box()  # 8 vertices, 12 faces
    op = LocalizedLBO(tet.vertices, tet.faces, method="eq14")
    assert torch.isfinite(op.matrix.values()).all()
    one = LocalizedLBO([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], method="eq14")
    assert op.shape == (8, 8) and one.shape == (3, 3)
    assert torch.isfinite(one.matrix.values()).all()
    assert torch.allclose(one.matrix.to_dense().sum(1), torch.zeros(3, dtype=torch.float64), atol=1e-12)


def test_float32_input_gives_the_float64_build():
    m = trimesh.creation.icosphere(subdivisions=2)
    v32 = torch.as_tensor(m.vertices, dtype=torch.float32)
    a = LocalizedLBO(v32, torch.as_tensor(m.faces, dtype=torch.int32), method="eq14")
    b = LocalizedLBO(v32.double().numpy(), m.faces, method="eq14")
    assert torch.equal(a.matrix.to_dense(), b.matrix.to_dense())
    assert a(v32).dtype == torch.float32


def test_needles_and_near_degenerate_triangles_stay_finite(needle_mesh):
    v, faces = needle_mesh
    for backend in ("exact", "heat", "euclidean"):
        op = LocalizedLBO(v, faces, geodesic=backend, scale=1.0, method="eq14")
        assert torch.isfinite(op.matrix.values()).all(), backend
        assert torch.isfinite(mean_curvature_normal(v, faces, operator=op)).all()


@pytest.mark.parametrize("preset", ["unstructured", "regular"])
def test_units_on_several_meshes(preset):
    from pathlib import Path

    bunny = load_mesh(Path(__file__).parent / "data" / "bunny_small.ply")
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=24, minor_sections=12)
    meshes = [(bunny.vertices.numpy(), bunny.faces.numpy()), (np.asarray(torus.vertices), np.asarray(torus.faces))]
    for v, f in meshes:
        rows = np.arange(0, len(v), 37)
        base = mean_curvature_normal(v, f, method="eq14", preset=preset, rows=rows).numpy()
        for s in (1e-3, 250.0):
            scaled = mean_curvature_normal(v * s, f, method="eq14", preset=preset, rows=rows).numpy() * s
            np.testing.assert_allclose(scaled, base, rtol=1e-8, atol=1e-10 * np.abs(base).max())


def test_memory_guard_refuses_before_the_work():
    import time

    from torch_lbo.memory import OperatorTooLarge, estimate_entries

    m = trimesh.creation.icosphere(subdivisions=4)
    op = LocalizedLBO(m.vertices, m.faces, method="eq14")
    est = estimate_entries(np.asarray(m.vertices), op.rows.numpy(), op.r.numpy())
    assert op.nnz <= est <= 1.5 * op.nnz  # an upper estimate, and a tight one on a sphere
    t0 = time.perf_counter()
    with pytest.raises(OperatorTooLarge, match=r"~.* entries .* GiB.*`rows=`.*`r=`.*`max_memory`"):
        LocalizedLBO(m.vertices, m.faces, max_memory=1e6, method="eq14")
    assert time.perf_counter() - t0 < op.build_seconds / 2  # refused before the geodesics
    assert issubclass(OperatorTooLarge, MemoryError)


_PEAK_CHILD = """
import sys, numpy as np, torch, trimesh
import torch_lbo.eq14.assembly as assembly
from torch_lbo import LocalizedLBO
assembly._ASSEMBLY_ENTRIES = 1 << 16  # small blocks: the O(nnz) arrays are what is measured
m = trimesh.creation.icosphere(subdivisions=5)
v, f = np.asarray(m.vertices), np.asarray(m.faces)
small = trimesh.creation.icosphere(subdivisions=1)
LocalizedLBO(small.vertices, small.faces, geodesic="euclidean", progress=False, method="eq14")
def rss(field):
    return next(int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith(field + ":"))
dtype = getattr(torch, sys.argv[1])
open("/proc/self/clear_refs", "w").write("5")
before = rss("VmRSS")
op = LocalizedLBO(v, f, geodesic="euclidean", dtype=dtype, workers=1, progress=False, method="eq14")
print((rss("VmHWM") - before) / (op.nnz * (4 + op.values.element_size())))
"""


@pytest.mark.slow  # 17-21 s each on 2 cores
@pytest.mark.skipif(not os.path.exists("/proc/self/clear_refs"), reason="needs Linux /proc to read peak memory")
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_build_peak_memory_is_near_the_stored_operator(dtype):
    """Balls stream into the final CSR: no second copy of indices or values is ever resident."""
    out = subprocess.run([sys.executable, "-c", _PEAK_CHILD, dtype], check=True, capture_output=True, text=True)
    ratio = float(out.stdout.split()[-1])
    assert ratio < 1.5, ratio  # the bound is 2x; the old COO build was ~7x
