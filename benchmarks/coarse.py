"""The default operator at the resolutions learning uses (issue #23): the first measurement.

    PYTHONPATH=. python benchmarks/coarse.py [--levels 3 4] [--out results.json] [--no-bunny]

Mean curvature |L x| / 2 against the exact |H| (from the implicit surface, by autograd), error
relative to max |H|, rms and max, on a sphere, an ellipsoid (1.5, 1, 0.6) and a torus (R 1,
r 0.45), each meshed regular / jittered / random-point (the remeshing benchmark's meshings) at
icosphere levels 3 and 4 (~640 and ~2,560 vertices). Peers in the same run: cotan (mixed Voronoi
mass), robust-laplacian, ``diffusion_operator`` (intrinsic Delaunay, ours) and eq. (14) (window
geodesics), and the default without its referee (``referee=False``: the plain fit, a diagnostic,
not a peer). Beside mean curvature, the general-function probe: the Laplacian of a smooth ambient
function that is no coordinate (``remeshing.smooth_test_function``) against its exact surface
Laplacian, rms and max relative to its max (where cotan's superconvergence on x does not reach).
``--seed`` shifts the jittered / random meshings' seeds; ``--meshings ... anisotropic`` adds the
remeshing benchmark's fourth meshing (latitude-longitude spheres, whose rings next to the poles
are 10-20x denser along than across, and sqrt(3)-stretched torus lattices). For the default, the share of rows at each order (``op.row_order``) and the rows per
fallback reason (``op.row_fallback``, :func:`torch_lbo.fit.fallback_summary`; "cs": rows refitted
at the curvature scale, also counted under their reason). The pass rule is issue #23's: default
rms <= 1.5x the best peer's rms and max <= 2x the best peer's max. Last, the same orders and
reasons for the shipped bunny (tests/data/bunny_small.ply; no exact H there).
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

import torch_lbo
from torch_lbo.baselines import CotanLaplacian
from torch_lbo.fit import fallback_summary

sys.path.insert(0, str(Path(__file__).resolve().parent))
import remeshing  # noqa: E402  (the meshings and the exact curvature)

SHAPES = {
    "sphere": {"kind": "radial", "axes": np.ones(3), "bumps": None},
    "ellipsoid": {"kind": "radial", "axes": np.array([1.5, 1.0, 0.6]), "bumps": None},
    "torus": {"kind": "torus", "R": 1.0, "r": 0.45},
}


#: thinner tubes at the same vertex counts (``--thin-tori``): where the default is not the best choice
THIN_TORI = {
    "torus r0.4": {"kind": "torus", "R": 1.0, "r": 0.4},
    "torus r0.3": {"kind": "torus", "R": 1.0, "r": 0.3},
}


BUNNY = Path(__file__).resolve().parent.parent / "tests" / "data" / "bunny_small.ply"


def fallbacks(op):
    """(share per order, {reason: rows} of the reasons present, rows at the curvature scale, their text,
    rows refereed)."""
    s = fallback_summary(op)
    share = {k: round(c, 3) for k, c in s["order"].items()}
    reasons = {k: c for k, c in s["reason"].items() if c}
    text = f"orders {share} reasons {reasons} cs {s['curvature_scale']} refereed {s['refereed']}"
    return share, reasons, s["curvature_scale"], text, s["refereed"]


def row_errors(op, v, exact):
    """(V,) error of |L x| / 2 against |H| per vertex, relative to max |H|."""
    lx = op(torch.as_tensor(v, dtype=torch.float64)).detach().numpy()
    return np.abs(0.5 * np.linalg.norm(lx, axis=1) - np.abs(exact)) / np.abs(exact).max()


def errors(op, v, exact):
    """rms and max of :func:`row_errors`."""
    err = row_errors(op, v, exact)
    return float(np.sqrt((err**2).mean())), float(err.max())


def function_errors(op, fv, lap):
    """rms and max of |L f - Delta_S f| relative to max |Delta_S f| (the general-function probe)."""
    got = op(torch.as_tensor(fv, dtype=torch.float64)).detach().numpy()
    err = np.abs(got - lap) / np.abs(lap).max()
    return float(np.sqrt((err**2).mean())), float(err.max())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--levels", type=int, nargs="+", default=[3, 4])
    ap.add_argument("--out")
    ap.add_argument("--thin-tori", action="store_true", help="also tori of tube radius 0.4 and 0.3 (not #23's cells)")
    ap.add_argument("--seed", type=int, default=0, help="added to each level's meshing seed (other meshes)")
    ap.add_argument(
        "--meshings",
        nargs="+",
        default=["regular", "jittered", "random"],
        choices=["regular", "jittered", "random", "anisotropic"],
        help="anisotropic: the remeshing benchmark's latitude-longitude spheres and sqrt(3)-stretched torus lattices",
    )
    ap.add_argument("--no-bunny", dest="bunny", action="store_false", help="skip the bunny's orders and reasons")
    ap.add_argument(
        "--orders", type=int, nargs="*", default=[], help="also the local fit at these orders (default's other options)"
    )
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore", message=".*fell back.*")
    rows = []
    shapes = {**SHAPES, **(THIN_TORI if args.thin_tori else {})}
    for sname, shape in shapes.items():
        for meshing in args.meshings:
            for level in args.levels:
                v, f = remeshing.mesh_shape(shape, meshing, level, np.random.default_rng(level + args.seed))
                exact = remeshing.exact_mean_curvature(shape, v)
                fv, lap = remeshing.exact_surface_laplacian(shape, v)
                ops = {
                    "default": torch_lbo.LocalizedLBO(v, f, progress=False),
                    "fit-noref": torch_lbo.LocalizedLBO(v, f, referee=False, progress=False),
                    "cotan": CotanLaplacian(v, f),
                    "robust": remeshing.RobustLaplacian(v, f),
                    "intrinsic": torch_lbo.diffusion_operator(v, f),
                    "eq14": torch_lbo.LocalizedLBO(v, f, method="eq14", geodesic="windows", progress=False),
                }
                for order in args.orders:
                    ops[f"order{order}"] = torch_lbo.LocalizedLBO(v, f, order=order, progress=False)
                res = {name: errors(op, v, exact) for name, op in ops.items()}
                fn = {name: function_errors(op, fv, lap) for name, op in ops.items()}
                peers = {
                    k: r for k, r in res.items() if k not in ("default", "fit-noref") and not k.startswith("order")
                }
                best_rms = min(r[0] for r in peers.values())
                best_max = min(r[1] for r in peers.values())
                d_rms, d_max = res["default"]
                share, reasons, scaled, fell, refereed = fallbacks(ops["default"])
                ok = d_rms <= 1.5 * best_rms and d_max <= 2 * best_max
                row = {
                    "surface": sname,
                    "meshing": meshing,
                    "vertices": len(v),
                    "errors": res,
                    "function_errors": fn,
                    "default_orders": share,
                    "default_reasons": reasons,
                    "default_curvature_scale": scaled,
                    "default_refereed": refereed,
                    "pass": ok,
                }
                rows.append(row)
                row["orders_pass"] = {
                    k: r[0] <= 1.5 * best_rms and r[1] <= 2 * best_max for k, r in res.items() if k.startswith("order")
                }
                peer_text = "  ".join(f"{k} {r[0]:.1e}/{r[1]:.1e}" for k, r in peers.items())
                peer_text += "".join(
                    f"  {k} {r[0] / best_rms:.2f}x/{r[1] / best_max:.2f}x"
                    for k, r in res.items()
                    if k.startswith("order")
                )
                nr = res["fit-noref"]
                fn_text = "  ".join(f"{k} {r[0]:.1e}" for k, r in fn.items())
                print(
                    f"{sname:9s} {meshing:8s} {len(v):5d}  default {d_rms:.1e}/{d_max:.1e} "
                    f"(no referee {nr[0]:.1e}/{nr[1]:.1e}; {fell})  {peer_text}  {'pass' if ok else 'FAIL'}\n"
                    f"    general function rms: {fn_text}",
                    flush=True,
                )
    print(f"{sum(r['pass'] for r in rows)} of {len(rows)} cells pass")
    for order in args.orders:
        print(f"order {order}: {sum(r['orders_pass'][f'order{order}'] for r in rows)} of {len(rows)} cells pass")
    if args.bunny:
        mesh = torch_lbo.load_mesh(BUNNY)
        share, reasons, scaled, fell, refereed = fallbacks(
            torch_lbo.LocalizedLBO(mesh.vertices, mesh.faces, progress=False)
        )
        rows.append(
            {
                "surface": "bunny",
                "vertices": len(mesh.vertices),
                "default_orders": share,
                "default_reasons": reasons,
                "default_curvature_scale": scaled,
                "default_refereed": refereed,
            }
        )
        print(f"bunny (tests/data/bunny_small.ply) {len(mesh.vertices)}  {fell}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
