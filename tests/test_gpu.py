"""The GPU path: the benchmark's correctness part on the CPU, and CUDA tests that skip without a GPU."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import trimesh

from torch_lbo import LocalizedLBO, diffusion_operator
from torch_lbo.nn import DiffusionBlock
from torch_lbo.regularizers import dirichlet_energy, laplacian_energy
from torch_lbo.spectral import eigs, heat_diffusion, hks

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "benchmarks" / "bench_gpu.py"
cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def test_bench_gpu_dry_run_is_correct(tmp_path):
    """The benchmark's --dry-run (correctness on the CPU), run as a script: tests never import benchmarks/."""
    out = tmp_path / "gpu.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    subprocess.run([sys.executable, str(BENCH), "--dry-run", "--json", str(out)], cwd=ROOT, env=env, check=True)
    rows = json.loads(out.read_text())["results"]
    assert {r["kernel"] for r in rows} == {"csr", "coo", "gather"}
    for r in rows:
        tol = {"float64": 1e-12, "float32": 1e-5, "bfloat16": 2e-2}[r["dtype"]]
        assert r["err_out"] < tol and r["err_grad"] < tol, r


@pytest.fixture(scope="module")
def sphere():
    return trimesh.creation.icosphere(subdivisions=3)


@cuda
@pytest.mark.parametrize("dtype", [torch.float32, torch.float16, torch.bfloat16])
def test_cuda_apply_uses_csr_and_matches_cpu(sphere, dtype):
    op = LocalizedLBO(sphere)
    f = torch.randn(2, len(sphere.vertices), 16, dtype=torch.float64)
    ref = op(f)
    gpu = op.to("cuda")
    x = f.to("cuda", dtype).requires_grad_(True)
    out = gpu(x)
    out.sum().backward()
    assert out.dtype == dtype and out.is_cuda and x.grad is not None
    tol = 1e-4 if dtype == torch.float32 else 3e-2
    assert (out.double().cpu() - ref).abs().max() <= tol * ref.abs().max()
    assert all(p.A.layout == torch.sparse_csr for p in gpu._cast.values())


@cuda
def test_cuda_layers_regularizers_and_spectral_filters(sphere):
    op = diffusion_operator(sphere).float().to("cuda")
    f = torch.randn(len(sphere.vertices), 8, device="cuda")
    block = DiffusionBlock(8).to("cuda")
    assert block(f, operator=op).is_cuda
    assert dirichlet_energy(f, op).is_cuda and laplacian_energy(f, op).is_cuda
    basis = eigs(diffusion_operator(sphere), 8)
    evals, evecs = (t.to("cuda") for t in basis)
    assert heat_diffusion(f.double(), evals, evecs, basis.mass.to("cuda"), 0.1).is_cuda
    assert hks(evals, evecs, torch.tensor([0.1], device="cuda", dtype=torch.float64)).is_cuda
