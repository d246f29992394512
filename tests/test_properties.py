"""Property-based tests (hypothesis) over random valid and invalid meshes."""

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from torch_lbo import LocalizedLBO

# derandomize: CI must not discover a new example on its own; run locally without it to explore
SETTINGS = {"max_examples": 20, "deadline": None, "derandomize": True, "suppress_health_check": [HealthCheck.too_slow]}


@st.composite
def closed_meshes(draw):
    """Convex hulls of random points on a random ellipsoid: closed, manifold, irregular."""
    seed = draw(st.integers(0, 2**31 - 1))
    n = draw(st.integers(8, 120))
    rng = np.random.default_rng(seed)
    p = rng.standard_normal((n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    p *= np.array(draw(st.tuples(*[st.floats(0.2, 3.0)] * 3)))
    p *= 10.0 ** draw(st.floats(-3, 3))
    p += rng.uniform(-5, 5, 3) * 10.0 ** draw(st.floats(-3, 3))
    hull = ConvexHull(p)
    used = np.unique(hull.simplices)
    remap = np.full(n, -1)
    remap[used] = np.arange(len(used))
    faces = remap[hull.simplices]
    v = p[used]
    # orient outward
    c = v.mean(0)
    a, b, d = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    flip = (np.cross(b - a, d - a) * (a - c)).sum(1) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return v, faces


@settings(**SETTINGS)
@given(
    mesh=closed_meshes(),
    backend=st.sampled_from(["exact", "heat", "euclidean"]),
    preset=st.sampled_from(["unstructured", "regular"]),
    method=st.sampled_from(["eq14", "eq14-quartic"]),
)
def test_random_valid_meshes(mesh, backend, preset, method):
    v, f = mesh
    try:
        op = LocalizedLBO(v, f, geodesic=backend, preset=preset, method=method, workers=1)
    except ValueError as exc:  # a hull can have needle faces flagged as zero-area: a clear refusal
        assert "zero-area" in str(exc)
        return
    m = op.matrix.to_dense()
    assert torch.isfinite(m).all()
    scale = m.diagonal().abs().max()
    assert (m.sum(1).abs() <= 1e-10 * scale).all()
    if method == "eq14":  # corrected weights may be negative by design
        assert (m - torch.diag(m.diagonal()) >= 0).all()
    out = op(torch.as_tensor(v))
    assert torch.isfinite(out).all()


@settings(**SETTINGS)
@given(mesh=closed_meshes(), backend=st.sampled_from(["exact", "euclidean"]))
def test_symmetric_support_with_one_radius(mesh, backend):
    v, f = mesh
    try:
        op = LocalizedLBO(
            v,
            f,
            method="eq14",
            geodesic=backend,
            t=float(np.ptp(v, 0).max()) ** 2 / 400,
            r=float(np.ptp(v, 0).max()) / 3,
            workers=1,
        )
    except ValueError as exc:
        assert "zero-area" in str(exc)
        return
    support = (op.matrix.to_dense() != 0).numpy()
    if backend == "exact":  # chords restricted to the surface inside each ball are not symmetric
        assert np.array_equal(support, support.T)


def _garbage(draw):
    kind = draw(st.sampled_from(["shape", "nan", "range", "dtype", "faces_shape", "transposed", "empty"]))
    rng = np.random.default_rng(draw(st.integers(0, 1000)))
    v = rng.standard_normal((10, 3))
    f = rng.integers(0, 10, (12, 3))
    if kind == "shape":
        v = rng.standard_normal((10, draw(st.sampled_from([1, 2, 4]))))
    elif kind == "nan":
        v[draw(st.integers(0, 9)), draw(st.integers(0, 2))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    elif kind == "range":
        f[0, 0] = draw(st.sampled_from([-1, 10, 10**9]))
    elif kind == "dtype":
        f = f.astype(draw(st.sampled_from([np.float32, np.float64, bool])))
    elif kind == "faces_shape":
        f = rng.integers(0, 10, (12, draw(st.sampled_from([2, 4]))))
    elif kind == "transposed":
        f = f.T
    elif kind == "empty":
        f = np.zeros((0, 3), np.int64)
    return v, f


@settings(**SETTINGS)
@given(data=st.data())
def test_random_invalid_meshes_raise_documented_errors(data):
    v, f = _garbage(data.draw)
    with pytest.raises((ValueError, TypeError)):
        LocalizedLBO(v, f, workers=1, method="eq14")
