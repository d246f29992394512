"""CSRPair / csr_matmul: agreement with dense matmul, index dtypes, autograd, casting."""

import pytest
import torch

from torch_lbo.storage.sparse_apply import CSRPair, _CSRMatmul, csr_matmul

# torch warns once per process that sparse CSR support is beta; not the subject of these tests.
pytestmark = pytest.mark.filterwarnings("ignore:Sparse CSR tensor support is in beta state")


def random_coo(n_rows, n_cols, density, dtype, seed=0, empty_rows=(), coalesce=True):
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(n_rows, n_cols, generator=g) < density
    for r in empty_rows:
        mask[r] = False
    dense = torch.randn(n_rows, n_cols, generator=g, dtype=torch.float64) * mask
    coo = dense.to(dtype).to_sparse_coo()
    return coo.coalesce() if coalesce else coo, dense.to(dtype)


SHAPES = [(37, 23), (23, 37), (1, 5), (5, 1), (40, 40)]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("shape", SHAPES)
def test_matches_dense_matmul(shape, dtype):
    n_rows, n_cols = shape
    coo, dense = random_coo(n_rows, n_cols, 0.2, dtype, empty_rows=[0, n_rows // 2])
    pair = CSRPair.from_coo(coo)
    assert pair.shape == shape and pair.AT.shape == (n_cols, n_rows)
    assert pair.dtype == dtype
    x = torch.randn(n_cols, 3, dtype=dtype)
    tol = {"rtol": 1e-5, "atol": 1e-5} if dtype == torch.float32 else {"rtol": 1e-12, "atol": 1e-12}
    torch.testing.assert_close(csr_matmul(pair, x), dense @ x, **tol)
    y = torch.randn(n_rows, 2, dtype=dtype)
    torch.testing.assert_close(torch.mm(pair.AT, y), dense.T @ y, **tol)


def test_empty_rows_give_zeros_and_columns_without_entries():
    coo, dense = random_coo(30, 20, 0.3, torch.float64, empty_rows=[0, 7, 29])
    # a column with no entries: the transpose has an empty row there
    keep = coo.indices()[1] != 4
    coo = torch.sparse_coo_tensor(coo.indices()[:, keep], coo.values()[keep], coo.shape, check_invariants=True)
    coo = coo.coalesce()
    dense[:, 4] = 0
    pair = CSRPair.from_coo(coo)
    x = torch.randn(20, 4, dtype=torch.float64)
    out = csr_matmul(pair, x)
    assert torch.all(out[[0, 7, 29]] == 0)
    torch.testing.assert_close(out, dense @ x)
    torch.testing.assert_close(pair.AT.to_dense(), dense.T)


@pytest.mark.parametrize("k", [1, 2])
def test_all_zero_matrix(k):
    coo = torch.sparse_coo_tensor(torch.zeros(2, 0, dtype=torch.long), torch.zeros(0), (6, 4), check_invariants=True)
    coo = coo.coalesce()
    pair = CSRPair.from_coo(coo)
    assert pair.nnz == 0
    x = torch.randn(4, k, requires_grad=True)
    out = csr_matmul(pair, x)
    assert out.shape == (6, k) and torch.all(out == 0)
    out.sum().backward()
    assert torch.all(x.grad == 0)


def test_index_dtypes_are_int32():
    coo, _ = random_coo(20, 30, 0.2, torch.float32)
    pair = CSRPair.from_coo(coo)
    for m in (pair.A, pair.AT):
        assert m.layout == torch.sparse_csr
        assert m.crow_indices().dtype == torch.int32
        assert m.col_indices().dtype == torch.int32


def test_uncoalesced_input_sums_duplicates():
    idx = torch.tensor([[0, 0, 2, 1], [1, 1, 0, 2]])
    values = torch.tensor([1.0, 2.0, 3.0, 4.0], dtype=torch.float64)
    coo = torch.sparse_coo_tensor(idx, values, (3, 3), check_invariants=True)
    pair = CSRPair.from_coo(coo)
    x = torch.randn(3, 2, dtype=torch.float64)
    torch.testing.assert_close(csr_matmul(pair, x), coo.to_dense() @ x)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("k", [1, 5, 64])
def test_batched_channels_and_backward(k, dtype):
    coo, dense = random_coo(50, 31, 0.15, dtype, seed=k, empty_rows=[3])
    pair = CSRPair.from_coo(coo)
    x = torch.randn(31, k, dtype=dtype, requires_grad=True)
    w = torch.randn(50, k, dtype=dtype)
    out = csr_matmul(pair, x)
    assert out.shape == (50, k) and out.dtype == dtype
    tol = {"rtol": 1e-5, "atol": 1e-5} if dtype == torch.float32 else {"rtol": 1e-12, "atol": 1e-12}
    torch.testing.assert_close(out, dense @ x.detach(), **tol)
    (out * w).sum().backward()
    torch.testing.assert_close(x.grad, dense.T @ w, **tol)


def test_one_dimensional_input():
    coo, dense = random_coo(12, 9, 0.3, torch.float64)
    pair = CSRPair.from_coo(coo)
    x = torch.randn(9, dtype=torch.float64, requires_grad=True)
    out = csr_matmul(pair, x)
    assert out.shape == (12,)
    torch.testing.assert_close(out, dense @ x)
    out.sum().backward()
    torch.testing.assert_close(x.grad, dense.T @ torch.ones(12, dtype=torch.float64))


def test_noncontiguous_input():
    coo, dense = random_coo(15, 11, 0.3, torch.float64)
    pair = CSRPair.from_coo(coo)
    x = torch.randn(4, 11, dtype=torch.float64).T
    torch.testing.assert_close(csr_matmul(pair, x), dense @ x)


@pytest.mark.parametrize("k", [1, 3])
def test_gradcheck(k):
    coo, _ = random_coo(13, 9, 0.3, torch.float64, empty_rows=[2])
    pair = CSRPair.from_coo(coo)
    x = torch.randn(9, k, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: csr_matmul(pair, t), (x,))


@pytest.mark.parametrize("k", [1, 3])
def test_gradgradcheck(k):
    coo, _ = random_coo(13, 9, 0.3, torch.float64, empty_rows=[2])
    pair = CSRPair.from_coo(coo)
    x = torch.randn(9, k, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradgradcheck(lambda t: csr_matmul(pair, t), (x,))


def test_double_backward_through_a_nonlinearity():
    # d/dx of ||A x||^2 is 2 A^T A x; its derivative along v is 2 A^T A v, which needs the
    # backward itself to be differentiable.
    coo, dense = random_coo(14, 10, 0.3, torch.float64)
    pair = CSRPair.from_coo(coo)
    x = torch.randn(10, 2, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad((csr_matmul(pair, x) ** 2).sum(), x, create_graph=True)
    v = torch.randn(10, 2, dtype=torch.float64)
    (hv,) = torch.autograd.grad((g * v).sum(), x)
    torch.testing.assert_close(hv, 2 * dense.T @ (dense @ v))


def test_no_gradient_to_the_operator():
    coo, _ = random_coo(8, 6, 0.4, torch.float64)
    pair = CSRPair.from_coo(coo)
    x = torch.randn(6, 2, dtype=torch.float64, requires_grad=True)
    out = _CSRMatmul.apply(pair, x)
    grads = out.grad_fn.apply(torch.ones_like(out))
    assert grads[0] is None and grads[1].shape == x.shape


def test_transpose_is_built_on_the_first_backward_only():
    coo, dense = random_coo(9, 7, 0.4, torch.float64)
    pair = CSRPair.from_coo(coo)
    x = torch.randn(7, 3, dtype=torch.float64, requires_grad=True)
    with torch.no_grad():
        csr_matmul(pair, x)
    assert pair._AT is None  # forward-only use never pays for the transpose
    out = csr_matmul(pair, x)
    assert pair._AT is None
    out.sum().backward()
    assert pair._AT is not None and pair.T.T is pair
    torch.testing.assert_close(x.grad, dense.T @ torch.ones(9, 3, dtype=torch.float64))


def test_no_columns_give_empty_results_without_building_the_transpose():
    coo, _ = random_coo(9, 7, 0.4, torch.float64)
    pair = CSRPair.from_coo(coo)
    x = torch.randn(7, 0, dtype=torch.float64, requires_grad=True)
    out = csr_matmul(pair, x)
    assert out.shape == (9, 0)
    out.sum().backward()
    assert x.grad.shape == (7, 0) and pair._AT is None


def test_to_dtype_keeps_indices_and_values():
    coo, dense = random_coo(21, 17, 0.25, torch.float64)
    pair = CSRPair.from_coo(coo)
    p32 = pair.to(dtype=torch.float32)
    assert p32 is not pair and p32.dtype == torch.float32
    assert p32.A.dtype == p32.AT.dtype == torch.float32
    assert p32.A.crow_indices().dtype == torch.int32 and p32.AT.col_indices().dtype == torch.int32
    assert pair.dtype == torch.float64  # the original is untouched
    x = torch.randn(17, 3)
    torch.testing.assert_close(csr_matmul(p32, x), dense.float() @ x, rtol=1e-5, atol=1e-5)
    assert pair.to() is pair and pair.to(device="cpu", dtype=torch.float64) is pair
    torch.testing.assert_close(p32.to(dtype=torch.float64).A.to_dense(), dense.float().double())


def test_bad_inputs():
    coo, _ = random_coo(5, 4, 0.5, torch.float64)
    pair = CSRPair.from_coo(coo)
    with pytest.raises(ValueError, match="pair.to"):
        csr_matmul(pair, torch.randn(4, 2))
    with pytest.raises(ValueError, match="columns"):
        csr_matmul(pair, torch.randn(5, 2, dtype=torch.float64))
    with pytest.raises(ValueError, match="shape"):
        csr_matmul(pair, torch.randn(4, 2, 2, dtype=torch.float64))
    with pytest.raises(TypeError):
        CSRPair.from_coo(coo.to_dense())
    with pytest.raises(ValueError, match="expected"):
        CSRPair(pair.A, pair.A)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    coo, dense = random_coo(40, 30, 0.2, torch.float32)
    pair = CSRPair.from_coo(coo).to(device="cuda")
    assert pair.A.crow_indices().dtype == torch.int32
    x = torch.randn(30, 8, device="cuda", requires_grad=True)
    out = csr_matmul(pair, x)
    torch.testing.assert_close(out.cpu(), dense @ x.detach().cpu(), rtol=1e-4, atol=1e-4)
    out.sum().backward()
    torch.testing.assert_close(x.grad.cpu(), dense.T @ torch.ones(40, 8), rtol=1e-4, atol=1e-4)
    built_on_gpu = CSRPair.from_coo(coo.cuda())
    torch.testing.assert_close(built_on_gpu.AT.to_dense().cpu(), dense.T)
