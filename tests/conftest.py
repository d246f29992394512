import numpy as np
import pytest
import trimesh


@pytest.fixture(scope="session")
def small_sphere():
    m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    return np.asarray(m.vertices), np.asarray(m.faces)


@pytest.fixture(scope="session")
def bumpy_patch():
    """A small, curved, open, irregular mesh: jittered grid lifted onto a bump."""
    from torch_lbo.experiments import regular_grid

    rng = np.random.default_rng(3)
    uv, faces = regular_grid(10, -1.0, 1.0)
    interior = (np.abs(uv) < 0.99).all(1)
    uv = uv + interior[:, None] * rng.uniform(-0.03, 0.03, uv.shape)
    z = 0.3 * np.exp(-2 * (uv**2).sum(1))
    return np.column_stack([uv, z]), faces


@pytest.fixture(scope="session")
def needle_mesh():
    """A wavy grid with 10 vertices squeezed almost onto a neighbour: needles of area ~1e-10."""
    from torch_lbo.experiments import regular_grid

    rng = np.random.default_rng(1)
    uv, faces = regular_grid(12, -1.0, 1.0)
    uv = uv.copy()
    inner = np.flatnonzero((np.abs(uv) < 0.9).all(1))
    for i in rng.choice(inner, 10, replace=False):
        uv[i] = uv[i + 1] + 1e-5 * rng.standard_normal(2)
    return np.column_stack([uv, 0.2 * np.sin(3 * uv[:, 0])]), faces
