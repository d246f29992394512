"""torch_lbo.datasets on a real dask.distributed cluster (two worker processes): every product cached
once and equal to a local build; a worker killed mid-run loses only what it was computing."""

import faulthandler
import importlib
import os
import signal
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import torch
import trimesh

distributed = pytest.importorskip(
    "distributed", reason="the dask extra is not installed: pip install 'torch-lbo[dask]'"
)
dask = pytest.importorskip("dask")

from torch_lbo import LocalizedLBO, load_mesh  # noqa: E402
from torch_lbo.cache import cache_path, eigenbasis_path, load_eigenbasis  # noqa: E402
from torch_lbo.datasets import precompute, precompute_eigenbases, precompute_operators  # noqa: E402
from torch_lbo.spectral import eigs  # noqa: E402

OPERATOR = {"order": 2}  # coarse test meshes: degree 2 everywhere, without the fallback warning


@pytest.fixture(autouse=True)
def no_hang():
    """A hung cluster call dumps every thread's traceback and ends the run instead of blocking CI."""
    faulthandler.dump_traceback_later(240, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


@pytest.fixture(scope="module")
def client():
    """Two worker processes of one thread; a task whose worker dies fails at once (no retry), so
    that the killed-worker test sees what a rerun must redo."""
    with (
        dask.config.set({"distributed.scheduler.allowed-failures": 0}),
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        distributed.Client(cluster, timeout=60) as c,
    ):
        c.wait_for_workers(2, timeout=60)
        c.run(importlib.import_module, "torch_lbo.datasets")  # imports paid before any timing
        yield c


def _perturbed(subdivisions, seed, scale=(1.0, 1.0, 1.0)):
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = np.asarray(m.vertices) * np.asarray(scale)
    if seed is not None:
        v = v * (1 + 0.02 * np.random.default_rng(seed).standard_normal((len(v), 1)))
    return v, np.asarray(m.faces)


def _projector(basis):
    """The M-orthogonal projector onto the basis' span (defined where the k-th eigenvalue closes a cluster)."""
    phi = basis.evecs.double()
    return phi @ (phi * basis.mass.double().reshape(-1, 1)).T


def test_cluster_caches_operators_and_eigenbases_equal_to_a_local_build(client, tmp_path):
    files = tmp_path / "meshes"
    files.mkdir()
    trimesh.creation.icosphere(subdivisions=1).export(files / "sphere1.ply")
    trimesh.creation.icosphere(subdivisions=2).export(files / "sphere2.ply")
    meshes = [files / "sphere1.ply", files / "sphere2.ply", _perturbed(2, 0, (1.0, 1.3, 0.8)), _perturbed(2, 1)]
    cache = tmp_path / "cache"

    t0 = time.perf_counter()
    found = precompute(meshes, cache, executor=client, operator=OPERATOR, eigenbasis={"k": 9}, progress=False)
    took = time.perf_counter() - t0
    assert len(found) == 4 and sorted(p.name for p in cache.iterdir()) == sorted(
        p.name for entry in found for p in entry.values()
    )
    for item, entry in zip(meshes, found, strict=True):
        v, f = item if isinstance(item, tuple) else load_mesh(item)
        assert entry["operator"] == cache_path(v, f, cache, **OPERATOR)
        assert entry["eigenbasis"] == eigenbasis_path(v, f, 9, cache)
        local = LocalizedLBO(v, f, progress=False, **OPERATOR)
        remote = LocalizedLBO.load(entry["operator"])
        torch.testing.assert_close(remote.matrix.to_dense(), local.matrix.to_dense(), rtol=1e-10, atol=1e-10)
        basis, reference = load_eigenbasis(entry["eigenbasis"]), eigs(v, f, k=9)
        assert basis.evals.shape == (9,) and basis.element == "p2"
        torch.testing.assert_close(basis.evals, reference.evals, rtol=1e-8, atol=1e-10)
        torch.testing.assert_close(_projector(basis), _projector(reference), rtol=0, atol=1e-7)

    # the one-product forms on the same Client find everything in the cache: no file rewritten
    stamps = {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in cache.iterdir()}
    assert precompute_operators(meshes, cache, executor=client, progress=False, **OPERATOR) == [
        e["operator"] for e in found
    ]
    assert precompute_eigenbases(meshes, cache, 9, executor=client, progress=False) == [e["eigenbasis"] for e in found]
    # executor="dask": a Client of its own on the configured scheduler (here the fixture's), closed after
    with dask.config.set({"scheduler-address": client.cluster.scheduler_address}):
        assert precompute(meshes, cache, executor="dask", operator=OPERATOR, eigenbasis={"k": 9}) == found
    assert {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in cache.iterdir()} == stamps
    assert len(client.cluster.workers) == 2
    print(f"4 meshes, operator + eigenbasis on 2 dask worker processes: {took:.1f} s")


def _kill_a_busy_worker(client, cache, pids, deadline):
    """Once a first file is written, SIGKILL a worker that is computing a mesh; its address."""
    while not any(cache.glob("*.pt")):
        assert time.monotonic() < deadline, "no file written"
        time.sleep(0.02)
    while True:
        busy = [w for w, keys in client.processing().items() if keys]
        if busy:
            os.kill(pids[busy[0]], signal.SIGKILL)
            return busy[0]
        assert time.monotonic() < deadline, "no worker busy"
        time.sleep(0.01)


def test_a_killed_worker_loses_only_its_meshes_and_a_rerun_computes_only_those(client, tmp_path):
    meshes = [_perturbed(3, seed) for seed in range(8)]
    products = {"operator": OPERATOR, "eigenbasis": {"k": 40}}
    cache = tmp_path / "cache"
    expected = [(cache_path(v, f, cache, **OPERATOR), eigenbasis_path(v, f, 40, cache)) for v, f in meshes]
    pids = client.run(os.getpid)
    deadline = time.monotonic() + 120

    with ThreadPoolExecutor(1) as thread:
        run = thread.submit(precompute, meshes, cache, executor=client, progress=False, **products)
        killed = _kill_a_busy_worker(client, cache, pids, deadline)
        with pytest.raises(distributed.KilledWorker):
            run.result(timeout=120)  # the other tasks ran to their end before the failure was raised
    missing = [p for pair in expected for p in pair if not p.exists()]
    assert 1 <= len(missing) <= 6, (killed, missing)  # what the killed worker held, no more
    print(f"killed {killed}: {len(missing)} of 16 files lost")
    kept = {p: (p.stat().st_ino, p.stat().st_mtime_ns) for pair in expected for p in pair if p.exists()}

    # a half-written temporary file (as a worker killed mid-write leaves) beside a missing target is
    # never read; one from over an hour ago is deleted, a file that is not atomic_save's is left
    half = missing[0].with_name(missing[0].name + ".halfwrit.tmp")
    some_file = next(iter(kept))
    half.write_bytes(some_file.read_bytes()[: some_file.stat().st_size // 2])
    stale = cache / f"{missing[0].name}.stale123.tmp"
    stale.write_bytes(b"\0" * 100)
    other = cache / "notes.tmp"
    other.write_text("not ours")
    for p in (stale, other):
        os.utime(p, (time.time() - 7200, time.time() - 7200))

    client.wait_for_workers(2, timeout=60)  # the nanny restarted the killed worker
    again = precompute(meshes, cache, executor=client, progress=False, **products)
    assert [(e["operator"], e["eigenbasis"]) for e in again] == expected
    assert {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in kept} == kept  # nothing finished was redone
    assert all(p.exists() for p in missing)
    assert half.exists() and half.stat().st_size == some_file.stat().st_size // 2  # untouched, not consumed
    assert not stale.exists() and other.exists()
    assert len(list(cache.glob("*.pt"))) == 16

    for (op_file, basis_file), (v, _) in zip(expected, meshes, strict=True):
        op = LocalizedLBO.load(op_file)
        assert op.shape == (len(v), len(v))
        basis = load_eigenbasis(basis_file)
        assert basis.evals.shape == (40,) and torch.isfinite(basis.evecs).all()
        assert abs(float(basis.evals[0])) < 1e-8 and float(basis.evals[1]) == pytest.approx(2.0, rel=0.05)
    redone = next(i for i, pair in enumerate(expected) if missing[0] in pair)
    v, f = meshes[redone]
    local = LocalizedLBO(v, f, progress=False, **OPERATOR).matrix.to_dense()
    torch.testing.assert_close(LocalizedLBO.load(expected[redone][0]).matrix.to_dense(), local, rtol=1e-10, atol=1e-10)
