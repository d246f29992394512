"""Mean curvature on noisy meshes of known surfaces: the default against cotan (docs/local-fit.md, "Noise").

    PYTHONPATH=. OMP_NUM_THREADS=1 python benchmarks/noisy_meshes.py [--sigmas 0.1 0.2 0.3] [--quick]

Each mesh's vertices are moved along their normal (sphere: radially; the random-point sphere: in
3-D) by Gaussian noise of sigma mean edge lengths (seeded), and |L x| / 2 of the noisy mesh is
compared with the exact |H| of the surface at the unmoved vertex: error relative to max |H|, rms,
median, 99th percentile, and the rows ("wild") whose error exceeds 2 max |H|. A scan's noise is
what this imitates: at 0.2-0.3 edge, an operator that measures at the mesh's own spacing measures
the noise (cotan's median error is then several times |H|).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np
import torch
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent))
import remeshing  # noqa: E402

from torch_lbo import LocalizedLBO  # noqa: E402
from torch_lbo.baselines import CotanLaplacian  # noqa: E402
from torch_lbo.experiments import lattice_torus, random_sphere  # noqa: E402


def meshes(quick: bool) -> dict:
    """name -> (vertices, faces, implicit shape for the exact H, noise direction: "normal" or "3d")."""
    sub = 4 if quick else 5
    ico = trimesh.creation.icosphere(sub)
    sphere = {"kind": "radial", "axes": np.ones(3), "bumps": None}
    ellipsoid = {"kind": "radial", "axes": np.array([1.5, 1.0, 0.6]), "bumps": None}
    tv, tf = lattice_torus(64, 24, 1.0, 0.4) if quick else lattice_torus(128, 48, 1.0, 0.4)
    rv, rf = random_sphere(2000 if quick else 8000)
    return {
        f"sphere (icosphere {sub})": (ico.vertices, ico.faces, sphere, "normal"),
        f"ellipsoid 1.5 x 1 x 0.6 (icosphere {sub})": (ico.vertices * [1.5, 1.0, 0.6], ico.faces, ellipsoid, "normal"),
        f"torus R 1, r 0.4 ({len(tv)} lattice)": (tv, tf, {"kind": "torus", "R": 1.0, "r": 0.4}, "normal"),
        f"random-point sphere {len(rv)}": (rv, rf, sphere, "3d"),
    }


def errors(op, v: np.ndarray, exact: np.ndarray) -> str:
    h = np.linalg.norm(op(torch.from_numpy(v)).numpy() / 2, axis=1)
    err = np.abs(h - exact) / exact.max()
    rms, p50, p99, wild = np.sqrt((err**2).mean()), np.median(err), np.percentile(err, 99), int((err > 2).sum())
    return f"{rms:.3g} / {p50:.3g} / {p99:.3g} / {wild}"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.1, 0.2, 0.3])
    ap.add_argument("--quick", action="store_true", help="smaller meshes")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    print("| mesh | V | noise (edges) | default rms / median / p99 / wild | cotan rms / median / p99 / wild |")
    print("|---|---|---|---|---|")
    for name, (v0, f, shape, direction) in meshes(args.quick).items():
        v0 = np.ascontiguousarray(v0, dtype=np.float64)
        mesh = trimesh.Trimesh(v0, f, process=False)
        edge = float(mesh.edges_unique_length.mean())
        exact = np.abs(remeshing.exact_mean_curvature(shape, v0))
        for sigma in args.sigmas:
            rng = np.random.default_rng(0)
            if direction == "normal":
                v = v0 + sigma * edge * rng.standard_normal((len(v0), 1)) * np.asarray(mesh.vertex_normals)
            else:
                v = v0 + sigma * edge * rng.standard_normal(v0.shape)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                default = errors(LocalizedLBO(v, f, progress=False), v, exact)
            cotan = errors(CotanLaplacian(v, f), v, exact)
            print(f"| {name} | {len(v)} | {sigma:g} | {default} | {cotan} |", flush=True)


if __name__ == "__main__":
    main()
