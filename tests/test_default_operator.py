"""The default operator (the local fit) through the public API, and the two roles."""

import warnings

import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import LocalizedLBO, diffusion_operator, mean_curvature
from torch_lbo.experiments import jittered_icosphere, regular_grid
from torch_lbo.nn import LaplacianDiffusion
from torch_lbo.regularizers import dirichlet_energy, laplacian_energy


def test_default_is_the_local_fit_and_converges_on_a_jittered_icosphere():
    errors = []
    for sub in (3, 4):
        v, f = jittered_icosphere(sub)
        op = LocalizedLBO(v, f)
        assert op.method == "fit" and op.role == "pointwise" and op.t is None
        assert op.nnz / len(v) <= 48 and np.diff(op.crow_indices.numpy()).max() <= 2 * op.nnz / len(v)
        errors.append(np.abs(mean_curvature(v, f, operator=op).numpy() - 1).max())
    assert errors[1] < 5e-4, errors
    assert errors[0] / errors[1] > 8, errors  # fourth order: ~16x per 4x vertices
    # eq. (14) on the same mesh is far less accurate
    v, f = jittered_icosphere(3)
    eq14 = np.abs(mean_curvature(v, f, method="eq14", geodesic="euclidean").numpy() - 1).max()
    assert eq14 > 5 * errors[0]


def test_kernel_options_without_method_select_eq14_with_a_deprecation_warning():
    m = trimesh.creation.icosphere(subdivisions=2)
    with pytest.warns(DeprecationWarning, match="`geodesic` selected eq. .14. without `method=`: pass method='eq14'"):
        assert LocalizedLBO(m, geodesic="euclidean").method == "eq14"
    with pytest.warns(DeprecationWarning, match="`symmetric=True` is deprecated: use method='eq14-symmetric'"):
        assert LocalizedLBO(m, symmetric=True, geodesic="euclidean").symmetric
    with pytest.raises(ValueError, match="`t` and `geodesic` do not apply to method='fit'.*method='eq14'"):
        LocalizedLBO(m, method="fit", geodesic="exact", t=0.1)
    with pytest.raises(ValueError, match="`order` does not apply to method='eq14'.*drop it"):
        LocalizedLBO(m, method="eq14", order=2)
    with pytest.raises(TypeError, match="unknown build option `geodesics`; did you mean `geodesic`"):
        LocalizedLBO(m, geodesics="exact")
    with pytest.raises(ValueError, match="`order` must be an integer in 2..6"):
        LocalizedLBO(m, order=7)


def test_a_mesh_object_is_accepted():
    m = trimesh.creation.icosphere(subdivisions=2)
    assert torch.equal(LocalizedLBO(m).values, LocalizedLBO(m.vertices, m.faces).values)


def test_bitwise_identical_for_any_number_of_workers():
    m = trimesh.creation.icosphere(subdivisions=5)  # 10,242 rows: three chunks
    a = LocalizedLBO(m, workers=1)
    b = LocalizedLBO(m, workers=2)
    assert torch.equal(a.values, b.values) and torch.equal(a.col_indices, b.col_indices)
    assert torch.equal(a.row_fallback, b.row_fallback)  # the chunks' reason codes, in row order


def two_sheets(gap=0.14, n=24):
    """Two parallel squares `gap` apart (about two edge lengths), one component through a far strip."""
    uv, f = regular_grid(n, -1, 1)
    k = len(uv)
    bottom = np.column_stack([uv, np.zeros(k)])
    top = np.column_stack([uv, np.full(k, gap)])
    faces = np.vstack([f, f[:, ::-1] + k])
    # a bridge between the two sheets' corner (0) vertices: one component, joined far from the middle
    faces = np.vstack([faces, [[0, 1, k]], [[1, k + 1, k]]])
    return np.vstack([bottom, top]), faces, k, uv


@pytest.mark.parametrize(
    "options", [{}, {"method": "eq14", "geodesic": "euclidean"}, {"method": "eq14", "geodesic": "exact"}]
)
def test_thin_gap_sheets_never_couple(options):
    v, f, k, uv = two_sheets()
    middle = np.flatnonzero((np.abs(uv) < 0.5).all(1))  # farther than any ball from the bridge
    rows = np.concatenate([middle, middle + k])
    op = LocalizedLBO(v, f, rows=rows, **options)
    m = op.matrix.coalesce()
    i, j = m.indices().numpy()
    own = rows[i] < k
    assert ((j < k) == own).all(), "an entry couples the two sheets through the air"


def test_diffusions_and_energies_refuse_the_consistent_operator():
    m = trimesh.creation.icosphere(subdivisions=2)
    op = LocalizedLBO(m)
    assert not op.spectrum_bounded
    f = torch.randn(len(m.vertices), 4, dtype=torch.float64)
    with pytest.raises(ValueError, match="spectrum cannot grow.*diffusion_operator"):
        LaplacianDiffusion(4)(f.float(), op.float())
    with pytest.raises(ValueError, match="dirichlet_energy needs an operator whose spectrum cannot grow"):
        dirichlet_energy(f, op)
    assert laplacian_energy(f, op) >= 0  # <Lf, Lf>_M is never negative: allowed
    stable = diffusion_operator(m)
    assert stable.spectrum_bounded and stable.symmetric
    assert LocalizedLBO(m, method="eq14", geodesic="euclidean").spectrum_bounded
    LaplacianDiffusion(4)(f.float(), stable.float())
    assert dirichlet_energy(f, stable) >= 0


def test_a_diffusion_on_an_open_mesh_does_not_blow_up():
    """A cap: the consistent operator has eigenvalues with positive real part (it is refused); the
    diffusion operator's explicit steps within the stability limit never grow."""
    m = trimesh.creation.icosphere(subdivisions=3)
    keep = m.vertices[m.faces].mean(1)[:, 2] > 0.3
    cap = trimesh.Trimesh(m.vertices, m.faces[keep], process=True)
    dense = LocalizedLBO(cap).matrix.to_dense().numpy()
    assert np.linalg.eigvals(dense).real.max() > 1e-6  # why it must not drive a diffusion
    op = diffusion_operator(cap)
    lam = np.abs(np.linalg.eigvals(op.matrix.to_dense().numpy())).max()
    f = torch.randn(len(cap.vertices), dtype=torch.float64)
    norms = [f.abs().max()]
    for _ in range(200):
        f = f + (1.0 / lam) * op(f)
        norms.append(f.abs().max())
    assert all(b <= a + 1e-12 for a, b in zip(norms, norms[1:], strict=False))


def test_eq14_with_heat_distances_warns_that_it_does_not_converge():
    m = trimesh.creation.icosphere(subdivisions=2)
    with pytest.warns(UserWarning, match="does not converge"):
        LocalizedLBO(m, method="eq14", geodesic="heat")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        LocalizedLBO(m, method="eq14-quartic", geodesic="heat", scale=1.0)  # corrected rows do converge
    assert not any("does not converge" in str(w.message) for w in caught)


def test_many_fallbacks_warn_with_the_counts():
    cyl = trimesh.creation.cylinder(radius=1.0, height=2.0, sections=12)
    cyl = cyl.subdivide().subdivide()
    with pytest.warns(UserWarning, match=r"method='fit': \d+ of \d+ rows .* fell back below degree 4"):
        op = LocalizedLBO(cyl)
    assert (op.row_order.numpy() < 4).mean() > 0.1


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_precision_features(dtype):
    m = trimesh.creation.icosphere(subdivisions=2)
    op = LocalizedLBO(m)
    f = torch.randn(2, len(m.vertices), 3)
    out = op(f.to(dtype))
    assert out.dtype == dtype
    ref = op(f.to(dtype).float())
    assert torch.allclose(out.float(), ref, rtol=1e-2, atol=1e-2 * ref.abs().max())


def test_a_corrected_build_logs_one_line_and_no_line_per_block(caplog):
    import logging

    m = trimesh.creation.icosphere(subdivisions=4)  # 2,562 rows, many correction blocks
    with caplog.at_level(logging.INFO, logger="torch_lbo"):
        LocalizedLBO(m, method="eq14-quartic", geodesic="euclidean", progress=False)
    lines = [r for r in caplog.records if "moment correction" in r.getMessage()]
    assert len(lines) == 1, [r.getMessage() for r in lines]


def test_the_memory_guard_counts_the_larger_boundary_stencils():
    # a strip two vertices wide: every row is a boundary row (48 neighbours at order 6, not 28)
    from torch_lbo import METHODS, OperatorTooLarge

    n = 2000
    x = np.repeat(np.arange(n, dtype=float), 2)
    y = np.tile([0.0, 1.0], n)
    v = np.column_stack([x, y, np.zeros(2 * n)])
    i = np.arange(n - 1) * 2
    f = np.concatenate([np.column_stack([i, i + 2, i + 1]), np.column_stack([i + 1, i + 2, i + 3])])
    per_entry = METHODS["fit"].bytes_per_entry
    between = 2 * n * per_entry * (28 + 48) / 2  # above 28 entries per row, below 48
    with pytest.raises(OperatorTooLarge, match="entries"):
        LocalizedLBO(v, f, max_memory=between, progress=False)
