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
