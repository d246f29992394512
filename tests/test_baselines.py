"""Baselines: the cotangent scheme against libigl and analytic values, the mesh Laplacian."""

import numpy as np
import pytest
import torch
import trimesh

from torch_lbo.baselines import CotanLaplacian, MeshLaplacian, mixed_voronoi_areas
from torch_lbo.experiments import (
    SURFACES,
    graph_vertices,
    grid_points,
    max_curvature_error,
    regular_grid,
    table1_points,
)


def test_cotan_matches_libigl(small_sphere):
    import igl

    v, f = small_sphere
    v = v * np.array([1.0, 0.7, 1.4])  # an ellipsoid with obtuse triangles
    ref = igl.cotmatrix(v, f).toarray() / igl.massmatrix(v, f, igl.MASSMATRIX_TYPE_VORONOI).diagonal()[:, None]
    got = CotanLaplacian(v, f).matrix.to_dense().numpy()
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())


def test_mixed_voronoi_areas_partition_the_surface(small_sphere):
    v, f = small_sphere
    v = v * np.array([1.0, 0.5, 2.0])
    total = trimesh.Trimesh(v, f, process=False).area
    assert abs(mixed_voronoi_areas(v, f).sum() - total) < 1e-12 * total


def test_cotan_sphere_and_plane():
    m = trimesh.creation.icosphere(subdivisions=4, radius=2.0)
    op = CotanLaplacian(m.vertices, m.faces)
    hn = op(torch.as_tensor(m.vertices)).numpy() / 2
    assert np.abs(np.linalg.norm(hn, axis=1) - 0.5).max() < 1e-3
    uv, faces = regular_grid(20, -1, 1)
    plane = np.column_stack([uv, np.zeros(len(uv))])
    inner = np.flatnonzero((np.abs(uv) < 0.9).all(1))
    pop = CotanLaplacian(plane, faces, rows=inner)
    assert pop(torch.as_tensor(plane)).abs().max() < 1e-12  # linear precision
    assert torch.allclose(pop(torch.as_tensor((uv**2).sum(1))), torch.full((len(inner),), 4.0, dtype=torch.float64))


def test_cotan_rows_and_table1_value():
    uv, faces = regular_grid(60)
    rows = grid_points(uv, table1_points())
    s = SURFACES["F1"]
    v = graph_vertices(s, uv)
    op = CotanLaplacian(v, faces, rows=rows)
    assert op.shape == (121, len(v))
    err = max_curvature_error(op(torch.as_tensor(v)).numpy() / 2, s, uv[rows])
    # O(h^2) on the lattice: 5.8e-5 at mesh 1 (the paper's 0.235702 is |Lx| - |H|, see docs)
    assert 5.0e-5 < err < 6.5e-5
    with pytest.raises(ValueError, match="must not repeat"):
        CotanLaplacian(v, faces, rows=[0, 0])


def test_mesh_laplacian_sphere():
    m = trimesh.creation.icosphere(subdivisions=4, radius=2.0)
    rows = np.arange(0, len(m.vertices), 20)
    op = MeshLaplacian(m.vertices, m.faces, rows=rows)
    hn = op(torch.as_tensor(m.vertices)).numpy() / 2
    assert np.abs(np.linalg.norm(hn, axis=1) / 0.5 - 1).max() < 0.02
    with pytest.raises(ValueError, match="Euclidean distances by definition"):
        MeshLaplacian(m.vertices, m.faces, geodesic="exact")


def test_pcd_laplacian_sphere_and_plane():
    from torch_lbo.baselines import PCDLaplacian

    m = trimesh.creation.icosphere(subdivisions=4, radius=2.0)
    rows = np.arange(0, len(m.vertices), 40)
    op = PCDLaplacian(m.vertices, m.faces, rows=rows)
    hn = op(torch.as_tensor(m.vertices)).numpy() / 2
    assert np.abs(np.linalg.norm(hn, axis=1) / 0.5 - 1).max() < 0.05
    # On a planar Delaunay mesh the projected ball's Delaunay triangulation is the mesh itself,
    # so the PCD weights are A(p)/3 and chords are geodesics: PCD equals eq. (14), up to the
    # hull triangles of the ball's edge, where the kernel weight is ~e^-20.
    from torch_lbo import LocalizedLBO
    from torch_lbo.experiments import unstructured_grid

    uv, faces = unstructured_grid(-1, 1, spacing=0.08)
    plane = np.column_stack([uv, np.zeros(len(uv))])
    inner = np.flatnonzero((np.abs(uv) < 0.3).all(1))
    pcd = PCDLaplacian(plane, faces, rows=inner, scale=1.0).matrix.to_dense()
    ours = LocalizedLBO(plane, faces, rows=inner, scale=1.0, method="eq14").matrix.to_dense()
    assert torch.allclose(pcd, ours, rtol=0, atol=1e-5 * ours.abs().max())


@pytest.mark.parametrize("cls", ["mesh", "pcd"])
def test_kernel_baselines_on_a_plane(cls):
    from torch_lbo.baselines import PCDLaplacian
    from torch_lbo.experiments import unstructured_grid

    uv, faces = unstructured_grid(-1, 1, spacing=0.04)
    plane = np.column_stack([uv, np.zeros(len(uv))])
    inner = np.flatnonzero((np.abs(uv) < 0.3).all(1))  # balls (r < 0.55) stay off the boundary
    op = (MeshLaplacian if cls == "mesh" else PCDLaplacian)(plane, faces, rows=inner, scale=1.0)
    assert op.r.max() < 0.65
    # Delta(u^2 + v^2) = 4 up to the quadrature error of the irregular mesh
    assert (op(torch.as_tensor((uv**2).sum(1))) - 4).abs().max() < 0.15
