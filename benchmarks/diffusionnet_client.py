"""DiffusionNet's own model and recipe on torch_lbo's operators (issue #25): a real client.

    python benchmarks/diffusionnet_client.py --diffusionnet PATH [--sections train,gradient,precompute]
        [--size 3] [--per-class 18] [--epochs 40] [--seeds 3] [--first-seed 0] [--variants dn,ours,...] [--out results.json]

PATH is a checkout of https://github.com/nmwsharp/diffusion-net (its ``src/`` is put on sys.path;
nothing of it is copied here; it needs scikit-learn). Sections:

- ``train``: the remeshing benchmark's shapes (benchmarks/remeshing.py: sphere, ellipsoid, bumps
  of frequency 3 and 5, torus; 2/3 of the shapes for training on the ``regular`` meshing, 1/3
  held out on every meshing), normalised to area 4 pi. DiffusionNet's model and recipe
  (classification_shrec11.py: C_width 64, 4 blocks, HKS input of 16 channels, Adam lr 1e-3,
  label smoothing 0.2, one mesh per step, outputs at the global mean; regression of the exact
  mean curvature at the vertices with an MSE loss), once per operator variant:
    dn            its own ``compute_operators`` (cotan, vertex areas, eigsh, one-ring gradient),
                  its own HKS (``compute_hks_autoscale``)
    ours          ``torch_lbo.interop.diffusionnet.get_operators`` (P2 eigenbasis, clusters completed,
                  local-fit gradient, compact L), HKS scaled by the heat trace (``scaled_hks``)
    ours-rawhks   ours with DiffusionNet's own HKS (ablation: the HKS scaling)
    ours-cut      ours without completing clusters (ablation)
    ours-dngrad   ours with DiffusionNet's one-ring gradX/gradY (ablation: the gradient)
    dn-scaled     DiffusionNet's operators with the scaled HKS (ablation: the scaling alone)
    ours-k32 / dn-k32   k_eig = 32 (ablation: the number of modes)
    ours-resolved ours with the scaled HKS summed over the modes the mesh resolves only
                  (``scaled_hks(..., resolved=resolved_modes(evals, evecs, L, massvec))``)
    ours-taperA / ours-taperC   ablations of ours-resolved: the HKS weights roll off as cos^2
                  over [lambda_r / 2, lambda_r] (A) or [lambda_r, 1.5 lambda_r] (C) instead of
                  stopping at the resolved count r (lambda_r = lambda_{r-1})
    ours-res      ours with the basis itself (HKS and diffusion) cut to the resolved count, at
                  the nearest cluster gap below it (ablation)
    ours-taperV   ``get_operators(..., taper=True)``: the HKS's and the diffusion's modes rolled
                  off by a rule of the vertex count alone (``taper_evecs``: cos^2 in lambda between
                  Weyl's lambda of modes V/24 and V/8), the same on every meshing of a size; evecs
                  are then not mass-orthonormal; ours-taperV-hks: the HKS only (ablation)
  Reported: held-out accuracy (and regression RMS) per meshing, mean, std and each seed's; the
  precompute time per mesh; the epoch time.
- ``gradient``: the gradient of the degree-3 harmonic xyz on jittered and random-point unit
  spheres (642 .. 10,242 vertices), DiffusionNet's one-ring gradient against torch_lbo's.
- ``precompute``: seconds per mesh at ~2,562 vertices, k_eig = 128, interleaved repetitions.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent))
import remeshing  # noqa: E402  (the shapes and meshings of the remeshing benchmark)

from torch_lbo.interop.diffusionnet import (  # noqa: E402
    cluster_cut,
    get_operators,
    resolved_modes,
    scaled_hks,
    taper_evecs,
)

VARIANTS = (
    "dn",
    "ours",
    "ours-resolved",
    "ours-taperA",
    "ours-taperC",
    "ours-res",
    "ours-taperV",
    "ours-taperV-hks",
    "ours-rawhks",
    "ours-cut",
    "ours-dngrad",
    "dn-scaled",
    "ours-k32",
    "dn-k32",
)


def dn_operators(dn, v, f, k):
    ops = dn.geometry.compute_operators(torch.tensor(v, dtype=torch.float32), torch.tensor(f), k)
    return tuple(ops)  # frames, massvec, L, evals, evecs, gradX, gradY


def _rolled_off(evals, evecs, mass, lo, hi):
    """Per-mode weights w (k,) = cos^2 roll-off in lambda from 1 at ``lo`` to 0 at ``hi``, and the
    heat-trace-scaled HKS (V, 16) at DiffusionNet's times with mode j weighted by w_j (float32)."""
    lam = evals.double()
    w = torch.cos(0.5 * torch.pi * ((lam - lo) / (hi - lo)).clamp(0, 1)) ** 2
    # scaled_hks of the weighted evecs is the weighted HKS over its own (weighted) mean
    return w, scaled_hks(lam, evecs.double() * w.sqrt(), mass.double(), 16).float()


def variant_operators(dn, name, v, f, cache):
    """(tuple, hks (V, 16), seconds) of one variant; shared pieces come from ``cache`` (per mesh)."""
    k = 32 if name.endswith("k32") else 128
    base = "dn" if name.startswith("dn") else ("ours-cut" if name == "ours-cut" else "ours")
    key = (base, k)
    if key not in cache:
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if base == "dn":
                ops = dn_operators(dn, v, f, k)
            else:
                ops = get_operators(v, f, k_eig=k, complete_clusters=base == "ours")
        cache[key] = (ops, time.perf_counter() - t0)
    ops, secs = cache[key]
    if name == "ours-dngrad":
        if ("dn", 0) not in cache:
            cache[("dn", 0)] = (dn_operators(dn, v, f, 0), 0.0)
        dn_ops = cache[("dn", 0)][0]
        ops = (dn_ops[0], *ops[1:5], dn_ops[5], dn_ops[6])
    frames, mass, L, evals, evecs, gx, gy = ops
    if name in ("ours-resolved", "ours-taperA", "ours-taperC", "ours-res"):
        r = resolved_modes(evals, evecs, L, mass)
        if name == "ours-resolved":
            return ops, scaled_hks(evals, evecs, mass, 16, resolved=r).float(), secs
        if name == "ours-res":  # the basis itself cut at the nearest cluster gap below r
            keep = r if r == evals.shape[0] else cluster_cut(evals[:r].double().numpy(), r)
            ops = (frames, mass, L, evals[:keep], evecs[:, :keep], gx, gy)
            return ops, scaled_hks(evals[:keep], evecs[:, :keep], mass, 16).float(), secs
        lr = float(evals[max(r - 1, 1)])
        _, feats = _rolled_off(evals, evecs, mass, *((0.5 * lr, lr) if name == "ours-taperA" else (lr, 1.5 * lr)))
        return ops, feats, secs
    if name == "ours-taperV":
        # the top modes rolled off by the vertex count, in the diffusion and the HKS alike:
        # get_operators(..., taper=True) (taper_evecs: mode j scaled by sqrt(w_j), w cos^2 in lambda
        # over Weyl's lambda of modes V/24 .. V/8, 27 .. 80 at 642 vertices; not orthonormal)
        evecs = taper_evecs(evals, evecs, mass)
        return (frames, mass, L, evals, evecs, gx, gy), scaled_hks(evals, evecs, mass, 16).float(), secs
    if name in ("dn", "ours-rawhks", "dn-k32"):
        return ops, dn.geometry.compute_hks_autoscale(evals, evecs, 16).float(), secs
    if name == "ours-taperV-hks":  # the roll-off in the HKS only (ablation): the diffusion untapered
        return ops, scaled_hks(evals, taper_evecs(evals, evecs, mass), mass, 16).float(), secs
    return ops, scaled_hks(evals, evecs, mass, 16).float(), secs


def make_data(dn, args, variants):
    rng = np.random.default_rng(0)
    shapes = []
    for s in range(args.per_class * len(remeshing.CLASSES)):
        cls = s % len(remeshing.CLASSES)
        shapes.append((cls, remeshing.random_shape(cls, rng), remeshing.Rotation.random(random_state=rng).as_matrix()))
    n_train = (len(shapes) * 2) // 3
    items = {m: [] for m in remeshing.MESHINGS}
    secs = {name: [] for name in variants}
    for s, (cls, shape, rot) in enumerate(shapes):
        for meshing in remeshing.MESHINGS if s >= n_train else ("regular",):
            v, f = remeshing.mesh_shape(shape, meshing, args.size, rng)
            H = remeshing.exact_mean_curvature(shape, v)
            ell = np.sqrt(trimesh.Trimesh(v, f, process=False).area / (4 * np.pi))
            v = (v - v.mean(0)) @ rot.T / ell
            cache, per = {}, {}
            for name in variants:
                ops, feats, t = variant_operators(dn, name, v, f, cache)
                per[name] = (ops, feats)
            for (base, k), (_, t) in cache.items():
                for name in variants:
                    if name.startswith(base) and (k == 32) == name.endswith("k32") and k:
                        secs[name].append(t)
            items[meshing].append({"cls": cls, "target": torch.tensor(H * ell, dtype=torch.float32), "ops": per})
        print(f"  shape {s + 1}/{len(shapes)} meshed and precomputed", end="\r", flush=True)
    print()
    return items, {n: float(np.mean(t)) for n, t in secs.items()}


def run_model(model, ops, feats):
    frames, mass, L, evals, evecs, gx, gy = ops
    return model(feats, mass, L=L, evals=evals, evecs=evecs, gradX=gx, gradY=gy)


def train_one(dn, items, name, task, seed, epochs):
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    n_out = len(remeshing.CLASSES) if task == "cls" else 1
    model = dn.layers.DiffusionNet(
        C_in=16,
        C_out=n_out,
        C_width=64,
        N_block=4,
        last_activation=(lambda x: torch.nn.functional.log_softmax(x, dim=-1)) if task == "cls" else None,
        outputs_at="global_mean" if task == "cls" else "vertices",
        dropout=False,
    )
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    train = [it for it in items["regular"] if not it.get("test")]
    t_epoch = []
    for _ in range(epochs):
        t0 = time.perf_counter()
        model.train()
        for i in rng.permutation(len(train)):
            it = train[i]
            ops, feats = it["ops"][name]
            out = run_model(model, ops, feats)
            if task == "cls":
                loss = dn.utils.label_smoothing_log_loss(out, torch.tensor(it["cls"]), 0.2)
            else:
                loss = torch.nn.functional.mse_loss(out[:, 0], it["target"])
            loss.backward()
            opt.step()
            opt.zero_grad()
        t_epoch.append(time.perf_counter() - t0)
    scores = {}
    model.eval()
    with torch.no_grad():
        groups = {"train": train, **{m: [it for it in g if it.get("test")] for m, g in items.items()}}
        for meshing, test in groups.items():
            vals = []
            for it in test:
                ops, feats = it["ops"][name]
                out = run_model(model, ops, feats)
                if task == "cls":
                    vals.append(float(out.argmax() == it["cls"]))
                else:
                    vals.append(float(torch.sqrt(torch.mean((out[:, 0] - it["target"]) ** 2))))
            scores[meshing] = float(np.mean(vals))
    scores["epoch_s"] = float(np.median(t_epoch))
    return scores


def section_train(dn, args):
    variants = args.variants.split(",")
    t0 = time.perf_counter()
    items, secs = make_data(dn, args, variants)
    n_train = (args.per_class * len(remeshing.CLASSES) * 2) // 3
    for k, it in enumerate(items["regular"]):
        if k >= n_train:
            it["test"] = True
    for m in remeshing.MESHINGS:
        if m != "regular":
            for it in items[m]:
                it["test"] = True
    print(
        f"data in {time.perf_counter() - t0:.0f} s; precompute s/mesh: "
        + ", ".join(f"{n} {s:.3f}" for n, s in secs.items())
    )
    out = {"precompute_s": secs, "tasks": {}}
    for task in args.tasks.split(","):
        out["tasks"][task] = {}
        for name in variants:
            seeds = range(args.first_seed, args.first_seed + args.seeds)
            runs = [train_one(dn, items, name, task, seed, args.epochs) for seed in seeds]
            summary = {
                k: {
                    "mean": float(np.mean([r[k] for r in runs])),
                    "std": float(np.std([r[k] for r in runs])),
                    "per_seed": [float(r[k]) for r in runs],  # seeds first_seed, ...: the spread behind the std
                }
                for k in runs[0]
            }
            summary["seeds"] = list(seeds)
            out["tasks"][task][name] = summary
            row = "  ".join(
                f"{m} {summary[m]['mean']:.3f}+-{summary[m]['std']:.3f}" for m in ("train", *remeshing.MESHINGS)
            )
            print(f"{task} {name:12s} {row}  epoch {summary['epoch_s']['mean']:.2f} s", flush=True)
    return out


def jittered_sphere(sub, seed=0):
    m = trimesh.creation.icosphere(subdivisions=sub)
    v = m.vertices.copy()
    d = np.random.default_rng(seed).uniform(-0.35, 0.35, v.shape) * m.edges_unique_length.mean()
    v += d - np.einsum("ij,ij->i", d, v)[:, None] * v
    return v / np.linalg.norm(v, axis=1, keepdims=True), np.asarray(m.faces)


def random_sphere(n, seed=0):
    from scipy.spatial import ConvexHull

    p = np.random.default_rng(seed).normal(size=(n, 3))
    v = p / np.linalg.norm(p, axis=1, keepdims=True)
    f = ConvexHull(v).simplices
    flip = np.einsum("ij,ij->i", np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), v[f].mean(1)) < 0
    f[flip] = f[flip][:, ::-1]
    return v, f


def section_gradient(dn, args):
    import torch_lbo

    rows = []
    for mesh in ("jittered", "random"):
        for sub in (3, 4, 5):
            v, f = jittered_sphere(sub) if mesh == "jittered" else random_sphere(10 * 4**sub + 2)
            gp = np.c_[v[:, 1] * v[:, 2], v[:, 0] * v[:, 2], v[:, 0] * v[:, 1]]
            exact = gp - np.einsum("ij,ij->i", gp, v)[:, None] * v
            fv = torch.tensor(v[:, 0] * v[:, 1] * v[:, 2])
            errs = {}
            t0 = time.perf_counter()
            frames, _, _, _, _, gx, gy = dn.geometry.compute_operators(torch.tensor(v), torch.tensor(f), 0)
            t_dn = time.perf_counter() - t0
            g = (gx @ fv[:, None])[:, 0, None] * frames[:, 0] + (gy @ fv[:, None])[:, 0, None] * frames[:, 1]
            errs["dn"] = np.abs(g.numpy() - exact).max()
            t0 = time.perf_counter()
            grad = torch_lbo.tangent_gradient(v, f)
            t_ours = time.perf_counter() - t0
            errs["ours"] = np.abs(grad.ambient(fv).numpy() - exact).max()
            rows.append(
                {"mesh": mesh, "V": len(v), "dn": errs["dn"], "ours": errs["ours"], "dn_s": t_dn, "ours_s": t_ours}
            )
            print(
                f"gradient {mesh:8s} V={len(v):6d}  one-ring {errs['dn']:.2e}  ours {errs['ours']:.2e}  "
                f"ratio {errs['dn'] / errs['ours']:.0f}x  (build {t_dn:.2f} s vs {t_ours:.2f} s)",
                flush=True,
            )
    return rows


def section_precompute(dn, args):
    rows = {"dn": [], "ours": []}
    v, f = jittered_sphere(4, seed=1)
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        dn_operators(dn, v, f, 128)
        rows["dn"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            get_operators(v, f, k_eig=128)
        rows["ours"].append(time.perf_counter() - t0)
    ratio = [o / d for o, d in zip(rows["ours"], rows["dn"], strict=True)]
    print(
        f"precompute V={len(v)} k=128: DiffusionNet {np.median(rows['dn']):.2f} s, ours {np.median(rows['ours']):.2f} s, "
        f"ratio per repetition {', '.join(f'{r:.2f}' for r in ratio)}",
        flush=True,
    )
    return {"V": len(v), **rows, "ratio": ratio}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--diffusionnet", required=True, help="path of a diffusion-net checkout")
    ap.add_argument("--sections", default="gradient,precompute,train")
    ap.add_argument("--size", type=int, default=3, help="icosphere level of the meshes (3: 642, 4: 2,562 vertices)")
    ap.add_argument("--per-class", type=int, default=18, help="shapes per family (2/3 train, 1/3 test)")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--seeds", type=int, default=3, help="training seeds per variant")
    ap.add_argument("--first-seed", type=int, default=0, help="the first training seed (the data do not change)")
    ap.add_argument("--tasks", default="cls,reg")
    ap.add_argument("--variants", default="dn,ours,ours-rawhks,ours-cut,ours-dngrad,dn-scaled")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(args.diffusionnet).expanduser() / "src"))
    import diffusion_net as dn

    torch.set_num_threads(args.threads)
    results = {"config": vars(args)}
    for section in args.sections.split(","):
        results[section] = {"train": section_train, "gradient": section_gradient, "precompute": section_precompute}[
            section
        ](dn, args)
        if args.out:
            Path(args.out).write_text(json.dumps(results, indent=1, default=float))
    return results


if __name__ == "__main__":
    main()
