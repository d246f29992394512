"""Does a convergent operator make learning independent of the meshing? (issue #16)

    python benchmarks/remeshing.py [--quick] [--out results.json] [--plot docs/learning-remeshing.png]

Generated shapes of five families (sphere, ellipsoid, sphere with bumps of frequency 3 or 5, torus;
random size, axes, bump amplitude and directions, rotation), each meshed four ways from its parametrisation:

- ``regular``: icosphere directions (tori: a uv grid with near-square cells);
- ``jittered``: the regular mesh with every vertex moved tangentially by up to ~0.35 of an edge;
- ``random``: dart-throwing random points (min. spacing ~0.5 edge), triangulated by the convex
  hull on the unit sphere (tori: a periodic Delaunay triangulation of the uv square);
- ``anisotropic``: a latitude-longitude grid (slivers and valence-n poles; tori: a uv grid with
  cells stretched 3:1).

Every meshing lies exactly on the analytic surface and has about the same number of vertices.
Two tasks on the same meshes: classification of the family (mass-weighted mean pooling), and
dense regression of the exact mean curvature (from the implicit function, by autograd),
in units of the shape's scale (a unit sphere has H = 1).

Each operator family defines both the input feature (its signed mean curvature H = +-|Lx|/2,
with the mesh scaled to area 4 pi) and the operator of the explicit diffusions in the network:

- ``cotan``: cotangent Laplacian, mixed Voronoi mass (features and diffusion);
- ``robust``: robust-laplacian's intrinsic-Delaunay tufted Laplacian (features and diffusion);
- ``eq14``: ``torch_lbo.diffusion_operator(method="eq14-symmetric")`` (eq. (14), symmetric;
  features and diffusion);
- ``default``: features from the library's default operator (GMLS local fit), diffusion from
  ``torch_lbo.diffusion_operator`` (the compact intrinsic Delaunay Laplacian, with our
  circumcentric mass; the local fit may not drive diffusions);
- ``default-eq14`` (ablation): the default operator's features with eq. (14) symmetric diffusion
  (the default family before issue #22);
- ``default-cotan`` (ablation, ``--operators default-cotan``): the default operator's features
  with the cotan diffusion;
- ``none``: no operator: the same network with L = 0 (per-vertex MLPs and area pooling) on the
  operator-free feature only.

Every network also gets the (rotation- and scale-invariant) distance to the centroid. The network
is trained on the ``regular`` meshing of the training shapes and tested on every meshing of the
held-out shapes, for several seeds (network initialisation and batch order; the data are fixed).
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np
import robust_laplacian
import torch
import trimesh
from scipy.spatial import ConvexHull, Delaunay
from scipy.spatial.transform import Rotation

import torch_lbo
from torch_lbo.baselines import CotanLaplacian
from torch_lbo.nn import DiffusionBlock, pack_features, pack_operators
from torch_lbo.storage.operator import SparseOperator

MESHINGS = ("regular", "jittered", "random", "anisotropic")
OPERATORS = ("none", "cotan", "robust", "eq14", "default")
#: ablation, not run by default: the default operator's features with the cotan diffusion
EXTRA = ("default-cotan", "default-eq14")
CLASSES = ("sphere", "ellipsoid", "bumps3", "bumps5", "torus")


# ----------------------------------------------------------------------------------------------
# shapes: a radial function r(d) on the unit sphere, or a torus (R, r); both with an implicit g
# ----------------------------------------------------------------------------------------------


def random_shape(kind: int, rng: np.random.Generator) -> dict:
    if kind == 0:
        return {"kind": "radial", "axes": np.ones(3), "bumps": None}
    if kind == 1:
        return {"kind": "radial", "axes": rng.uniform([1.25, 0.6, 0.6], [1.7, 0.95, 0.95]), "bumps": None}
    if kind in (2, 3):  # the same bump amplitudes, two spatial frequencies: told apart by curvature
        dirs = Rotation.random(3, random_state=rng).apply([1.0, 0.0, 0.0])
        return {
            "kind": "radial",
            "axes": np.ones(3),
            "bumps": (rng.uniform(0.06, 0.12), dirs, 3.0 if kind == 2 else 5.0),
        }
    return {"kind": "torus", "R": 1.0, "r": rng.uniform(0.3, 0.5)}


def radius(shape: dict, d):
    """r(d) for unit directions d (numpy or torch, (..., 3)); the surface is x = r(d) d."""
    lib = torch if isinstance(d, torch.Tensor) else np
    axes = torch.as_tensor(shape["axes"], dtype=d.dtype) if lib is torch else shape["axes"]
    r = 1.0 / lib.sqrt(((d / axes) ** 2).sum(-1))
    if shape["bumps"] is not None:
        eps, dirs, w = shape["bumps"]
        dirs = torch.as_tensor(dirs, dtype=d.dtype) if lib is torch else dirs
        r = r * (1.0 + eps * lib.cos(w * (d @ dirs.T)).mean(-1))
    return r


def implicit(shape: dict, x: torch.Tensor) -> torch.Tensor:
    """g(x) = 0 on the surface, g > 0 outside."""
    if shape["kind"] == "torus":
        rho = torch.sqrt(x[0] ** 2 + x[1] ** 2)
        return (rho - shape["R"]) ** 2 + x[2] ** 2 - shape["r"] ** 2
    n = torch.linalg.norm(x)
    return n - radius(shape, x / n)


def _normal_and_curvature(shape: dict, xt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit normals n = grad g / |grad g| (V, 3) and H = (|grad g|^2 tr Hess g - grad g^T Hess g
    grad g) / (2 |grad g|^3) (V,) of the implicit surface at xt: +1/R on a sphere."""
    g = torch.func.vmap(torch.func.grad(lambda p: implicit(shape, p)))(xt)
    hess = torch.func.vmap(torch.func.hessian(lambda p: implicit(shape, p)))(xt)
    n2 = (g**2).sum(1)
    tr = hess.diagonal(dim1=1, dim2=2).sum(1)
    ghg = torch.einsum("vi,vij,vj->v", g, hess, g)
    return g / n2.sqrt()[:, None], (n2 * tr - ghg) / (2 * n2**1.5)


def exact_mean_curvature(shape: dict, x: np.ndarray) -> np.ndarray:
    """H at x (V,): +1/R on a sphere (:func:`_normal_and_curvature`)."""
    return _normal_and_curvature(shape, torch.as_tensor(x, dtype=torch.float64))[1].numpy()


def smooth_test_function(p: torch.Tensor) -> torch.Tensor:
    """An ambient function that is no coordinate and no eigenfunction (the general-function probe)."""
    return torch.sin(2 * p[0] + 0.5) * torch.cos(1.5 * p[1]) + p[2] ** 2 * torch.exp(0.3 * p[0])


def exact_surface_laplacian(shape: dict, x: np.ndarray, fn=smooth_test_function) -> tuple[np.ndarray, np.ndarray]:
    """(f, Delta_S f) at x for an ambient f: Delta_S f = tr Hess f - n^T Hess f n - kappa (grad f . n),
    n = grad g / |grad g| and kappa = div n = 2 H (sign: Delta = div grad, H = +1/R on a sphere)."""
    xt = torch.as_tensor(x, dtype=torch.float64)
    n, h = _normal_and_curvature(shape, xt)
    kappa = 2 * h
    gf = torch.func.vmap(torch.func.grad(fn))(xt)
    hf = torch.func.vmap(torch.func.hessian(fn))(xt)
    lap = hf.diagonal(dim1=1, dim2=2).sum(1) - torch.einsum("vi,vij,vj->v", n, hf, n) - kappa * (gf * n).sum(1)
    return torch.func.vmap(fn)(xt).numpy(), lap.numpy()


# ----------------------------------------------------------------------------------------------
# meshings of the templates (unit sphere, or the uv square of the torus)
# ----------------------------------------------------------------------------------------------


def _darts(n: int, spacing: float, sample, dist, rng: np.random.Generator) -> np.ndarray:
    """Random points with a minimum spacing (dart throwing), at most n."""
    pts = np.empty((0, sample(1).shape[1]))
    for _ in range(200):
        for c in sample(4 * n):
            if len(pts) == 0 or dist(pts, c).min() > spacing:
                pts = np.vstack([pts, c])
                if len(pts) == n:
                    return pts
    return pts


def _orient_sphere(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    nrm = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    flip = (nrm * v[f].mean(1)).sum(1) < 0
    f = f.copy()
    f[flip] = f[flip][:, ::-1]
    return f


def sphere_template(meshing: str, sub: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    ico = trimesh.creation.icosphere(subdivisions=sub)
    v, f = np.asarray(ico.vertices), np.asarray(ico.faces)
    n = len(v)
    h = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1).mean()
    if meshing == "regular":
        return v, f
    if meshing == "jittered":
        step = rng.normal(size=v.shape)
        step -= (step * v).sum(1, keepdims=True) * v
        step *= 0.35 * h * rng.uniform(0, 1, (n, 1)) / np.linalg.norm(step, axis=1, keepdims=True)
        w = v + step
        return w / np.linalg.norm(w, axis=1, keepdims=True), f
    if meshing == "random":

        def sample(k):
            p = rng.normal(size=(k, 3))
            return p / np.linalg.norm(p, axis=1, keepdims=True)

        pts = _darts(n, 0.5 * h, sample, lambda a, c: np.linalg.norm(a - c, axis=1), rng)
        return pts, _orient_sphere(pts, ConvexHull(pts).simplices)
    # latitude-longitude grid with about n vertices, twice as many longitudes as latitudes
    n_lat = max(3, int(round(np.sqrt(n / 2))))
    n_lon = 2 * n_lat
    theta = np.pi * np.arange(1, n_lat) / n_lat
    phi = 2 * np.pi * np.arange(n_lon) / n_lon
    t, p = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    v = np.vstack([[0, 0, 1.0], ring, [0, 0, -1.0]])
    idx = 1 + np.arange((n_lat - 1) * n_lon).reshape(n_lat - 1, n_lon)
    nxt = np.roll(idx, -1, axis=1)
    faces = [np.stack([np.zeros(n_lon, int), idx[0], nxt[0]], 1)]
    for i in range(n_lat - 2):
        faces += [np.stack([idx[i], idx[i + 1], nxt[i]], 1), np.stack([nxt[i], idx[i + 1], nxt[i + 1]], 1)]
    faces.append(np.stack([np.full(n_lon, len(v) - 1), nxt[-1], idx[-1]], 1))
    return v, _orient_sphere(v, np.vstack(faces))


def _grid_torus(nu: int, nv: int) -> tuple[np.ndarray, np.ndarray]:
    u, w = np.meshgrid(np.arange(nu) / nu, np.arange(nv) / nv, indexing="ij")
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b = idx, np.roll(idx, -1, 0)
    c, d = np.roll(idx, -1, 1), np.roll(np.roll(idx, -1, 0), -1, 1)
    f = np.vstack([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return np.stack([u.ravel(), w.ravel()], 1), f


def torus_template(meshing: str, n: int, aspect: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """uv in [0, 1)^2 and faces; ``aspect`` = (length along u) / (length along v) of the torus."""
    nv = max(4, int(round(np.sqrt(n / aspect))))
    nu = max(4, int(round(n / nv)))
    if meshing in ("regular", "jittered"):
        uv, f = _grid_torus(nu, nv)
        if meshing == "jittered":
            uv = (uv + rng.uniform(-0.35, 0.35, uv.shape) / [nu, nv]) % 1.0
        return uv, f
    if meshing == "anisotropic":
        nv3 = max(4, int(round(nv * np.sqrt(3))))
        return _grid_torus(max(4, int(round(n / nv3))), nv3)
    # periodic Delaunay of dart-thrown points, in coordinates scaled to the torus' lengths
    scale = np.array([aspect, 1.0])
    h = np.sqrt(aspect / n)

    def pdist(a, c):
        dlt = np.abs(a - c)
        dlt = np.minimum(dlt, 1.0 - dlt) * scale
        return np.linalg.norm(dlt, axis=1)

    uv = _darts(n, 0.5 * h, lambda k: rng.uniform(0, 1, (k, 2)), pdist, rng)
    m = len(uv)
    shifts = np.array([[i, j] for i in (-1, 0, 1) for j in (-1, 0, 1)], dtype=float)
    tiles = (uv[None] + shifts[:, None]).reshape(-1, 2)
    tri = Delaunay(tiles * scale).simplices
    cen = tiles[tri].mean(1)
    keep = (cen >= 0).all(1) & (cen < 1).all(1)
    f = tri[keep] % m
    # orientation of the scaled uv triangles: make them all counter-clockwise
    p = uv[f]
    dlt = (p - p[:, :1] + 0.5) % 1.0 - 0.5
    cross = dlt[:, 1, 0] * dlt[:, 2, 1] - dlt[:, 1, 1] * dlt[:, 2, 0]
    f[cross < 0] = f[cross < 0][:, ::-1]
    return uv, f


def mesh_shape(shape: dict, meshing: str, size: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (on the surface, shape's own frame) and outward faces; ``size`` = icosphere level."""
    if shape["kind"] == "torus":
        R, r = shape["R"], shape["r"]
        n = len(trimesh.creation.icosphere(subdivisions=size).vertices)
        uv, f = torus_template(meshing, n, R / r, rng)
        u, w = 2 * np.pi * uv[:, 0], 2 * np.pi * uv[:, 1]
        v = np.stack([(R + r * np.cos(w)) * np.cos(u), (R + r * np.cos(w)) * np.sin(u), r * np.sin(w)], 1)
        # (du, dv) counter-clockwise in uv is outward for this parametrisation
        return v, f
    d, f = sphere_template(meshing, size, rng)
    return d * radius(shape, d)[:, None], f


# ----------------------------------------------------------------------------------------------
# operators and features
# ----------------------------------------------------------------------------------------------


class RobustLaplacian(SparseOperator):
    """robust-laplacian's tufted intrinsic-Delaunay Laplacian, as L = -M^-1 L_robust."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        super().__init__()
        lap, mass = robust_laplacian.mesh_laplacian(np.asarray(vertices, float), np.asarray(faces))
        coo = lap.tocoo()
        m = mass.diagonal()
        index = torch.from_numpy(np.stack([coo.row, coo.col]).astype(np.int64))
        vals = torch.from_numpy(-coo.data / m[coo.row])
        n = len(vertices)
        self._register_coo(torch.sparse_coo_tensor(index, vals, (n, n), check_invariants=False), np.arange(n), n)
        self.register_buffer("mass", torch.from_numpy(m))

    @property
    def spectrum_bounded(self) -> bool:
        return True


class ZeroOperator(SparseOperator):
    """L = 0 with the lumped area mass: the network without any diffusion."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        super().__init__()
        n = len(vertices)
        i = torch.arange(n)
        zero = torch.sparse_coo_tensor(
            torch.stack([i, i]), torch.zeros(n, dtype=torch.float64), (n, n), check_invariants=False
        )
        self._register_coo(zero, np.arange(n), n)
        area = 0.5 * np.linalg.norm(
            np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]]),
            axis=1,
        )
        self.register_buffer("mass", torch.from_numpy(np.bincount(faces.ravel(), np.repeat(area / 3, 3), n)))

    @property
    def spectrum_bounded(self) -> bool:
        return True


def build_operators(v: np.ndarray, f: np.ndarray, op_names) -> tuple[dict, dict]:
    """Per family: (features (V, C), diffusion operator), float64; and the build seconds."""
    out, secs = {}, {}
    cache = {}

    def timed(key, fn):
        if key not in cache:
            t0 = time.perf_counter()
            cache[key] = (fn(), time.perf_counter() - t0)
        return cache[key]

    zero, _ = timed("zero", lambda: ZeroOperator(v, f))
    mass = zero.mass.numpy()
    centre = (mass[:, None] * v).sum(0) / mass.sum()
    dist = np.linalg.norm(v - centre, axis=1)

    def eq14():
        return torch_lbo.diffusion_operator(v, f, method="eq14-symmetric", progress=False, workers=1)

    def diffusion():
        return torch_lbo.diffusion_operator(v, f, progress=False, workers=1)

    for name in op_names:
        if name == "none":
            out[name] = (torch.as_tensor(dist[:, None], dtype=torch.float64), zero)
            secs[name] = cache["zero"][1]
            continue
        if name == "cotan":
            (feat_op, t1), (diff_op, t2) = timed("cotan", lambda: CotanLaplacian(v, f)), (None, 0.0)
        elif name == "robust":
            (feat_op, t1), (diff_op, t2) = timed("robust", lambda: RobustLaplacian(v, f)), (None, 0.0)
        elif name == "eq14":
            (feat_op, t1), (diff_op, t2) = timed("eq14", eq14), (None, 0.0)
        elif name in ("default", "default-cotan", "default-eq14"):
            (feat_op, t1) = timed("default", lambda: torch_lbo.LocalizedLBO(v, f, progress=False, workers=1))
            if name == "default":
                (diff_op, t2) = timed("diffusion", diffusion)
            elif name == "default-eq14":
                (diff_op, t2) = timed("eq14", eq14)
            else:
                (diff_op, t2) = timed("cotan", lambda: CotanLaplacian(v, f))
        else:
            raise ValueError(f"unknown operator {name!r}; choose from {', '.join(OPERATORS + EXTRA)}")
        diff_op = feat_op if diff_op is None else diff_op
        H = torch_lbo.mean_curvature(v, f, operator=feat_op).numpy()
        feats = np.stack([H, dist], 1)
        # operators stored in float64; the network runs in float64 too (small meshes)
        out[name] = (torch.as_tensor(feats, dtype=torch.float64), diff_op)
        secs[name] = t1 + t2
    return out, secs


def make_dataset(n_per_class: int, size: int, op_names, rng: np.random.Generator) -> dict:
    """Every shape in every meshing, normalised to area 4 pi and centred; features per operator."""
    shapes = []
    for k in range(n_per_class * len(CLASSES)):
        cls = k % len(CLASSES)
        shapes.append((cls, random_shape(cls, rng), Rotation.random(random_state=rng).as_matrix()))
    n_train = (len(shapes) * 2) // 3
    items = {m: [] for m in MESHINGS}
    build = {name: [] for name in op_names}
    for s, (cls, shape, rot) in enumerate(shapes):
        for meshing in MESHINGS if s >= n_train else ("regular",):
            v, f = mesh_shape(shape, meshing, size, rng)
            H = exact_mean_curvature(shape, v)
            area = trimesh.Trimesh(v, f, process=False).area
            ell = np.sqrt(area / (4 * np.pi))  # lengths in units of ell: the mesh has area 4 pi
            v = (v - v.mean(0)) @ rot.T / ell
            ops, secs = build_operators(v, f, op_names)
            for name in op_names:
                build[name].append(secs[name])
            items[meshing].append(
                {"cls": cls, "train": s < n_train, "target": torch.as_tensor(H * ell), "ops": ops, "nv": len(v)}
            )
    return {"items": items, "build": build, "n_train": n_train, "n_test": len(shapes) - n_train}


# ----------------------------------------------------------------------------------------------
# network, batches, training
# ----------------------------------------------------------------------------------------------


class Net(torch.nn.Module):
    def __init__(self, n_in: int, width: int, n_out: int, blocks: int, pool: bool, max_steps: int = 32) -> None:
        super().__init__()
        self.lift = torch.nn.Linear(n_in, width)
        self.blocks = torch.nn.ModuleList(
            [DiffusionBlock(width, width, init_time=0.01, max_steps=max_steps) for _ in range(blocks)]
        )
        self.head = torch.nn.Linear(width, n_out)
        self.pool = pool

    def forward(self, x, packed, offsets):
        h = self.lift(x)
        for block in self.blocks:
            h = block(h, operator=packed)
        if not self.pool:
            return self.head(h)[:, 0]
        seg = torch.repeat_interleave(torch.arange(len(offsets) - 1), offsets[1:] - offsets[:-1])
        mass = packed.mass.to(h)[:, None]
        sums = torch.zeros(len(offsets) - 1, h.shape[1], dtype=h.dtype).index_add(0, seg, mass * h)
        area = torch.zeros(len(offsets) - 1, 1, dtype=h.dtype).index_add(0, seg, mass)
        return self.head(sums / area)


def make_batches(items: list, name: str, batch: int) -> list:
    out = []
    for s in range(0, len(items), batch):
        part = items[s : s + batch]
        x, offsets = pack_features([it["ops"][name][0] for it in part])
        packed = pack_operators([it["ops"][name][1] for it in part])
        y_cls = torch.tensor([it["cls"] for it in part])
        y_reg = torch.cat([it["target"] for it in part])
        out.append((x, packed, offsets, y_cls, y_reg))
    return out


def evaluate(net: Net, batches: list, task: str) -> float:
    """Accuracy (classification) or mass-weighted RMS error of H (regression)."""
    good, total, err, mass = 0, 0, 0.0, 0.0
    with torch.no_grad():
        for x, packed, offsets, y_cls, y_reg in batches:
            out = net(x, packed, offsets)
            if task == "cls":
                good += int((out.argmax(1) == y_cls).sum())
                total += len(y_cls)
            else:
                m = packed.mass.to(out)
                err += float((m * (out - y_reg) ** 2).sum())
                mass += float(m.sum())
    return good / total if task == "cls" else float(np.sqrt(err / mass))


def train_one(data: dict, name: str, task: str, seed: int, args) -> dict:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    train = make_batches(data["items"]["regular"][: data["n_train"]], name, args.batch)
    tests = {m: make_batches([it for it in data["items"][m] if not it["train"]], name, 16) for m in MESHINGS}
    n_in = train[0][0].shape[1]
    net = Net(
        n_in,
        args.width,
        len(CLASSES) if task == "cls" else 1,
        args.blocks,
        pool=task == "cls",
        max_steps=args.max_steps,
    ).double()
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, args.epochs)
    t0 = time.perf_counter()
    for _epoch in range(args.epochs):
        for b in rng.permutation(len(train)):
            x, packed, offsets, y_cls, y_reg = train[b]
            opt.zero_grad()
            out = net(x, packed, offsets)
            if task == "cls":
                loss = torch.nn.functional.cross_entropy(out, y_cls)
            else:
                m = packed.mass.to(out)
                loss = (m * (out - y_reg) ** 2).sum() / m.sum()
            loss.backward()
            opt.step()
        sched.step()
    epoch_s = (time.perf_counter() - t0) / args.epochs
    res = {"train": evaluate(net, train, task), "epoch_s": epoch_s}
    res.update({m: evaluate(net, tests[m], task) for m in MESHINGS})
    return res


def feature_errors(data: dict, op_names) -> dict:
    """Mass-weighted RMS error of each operator's H feature against the exact H (held-out shapes)."""
    out = {}
    for name in op_names:
        if name == "none":
            continue
        out[name] = {}
        for m in MESHINGS:
            err, mass = 0.0, 0.0
            for it in data["items"][m]:
                if not it["train"]:
                    feats, op = it["ops"][name]
                    w = op.mass.double()
                    err += float((w * (feats[:, 0] - it["target"]) ** 2).sum())
                    mass += float(w.sum())
            out[name][m] = float(np.sqrt(err / mass))
    return out


def summarise(runs: list) -> dict:
    keys = ["train", *MESHINGS, "epoch_s"]
    return {k: {"mean": float(np.mean([r[k] for r in runs])), "std": float(np.std([r[k] for r in runs]))} for k in keys}


def plot(results: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.9))
    ops = results["operators"]
    for ax, task, label in zip(axes, ("cls", "reg"), ("test accuracy", "test RMS error of H"), strict=True):
        w = 0.8 / len(ops)
        for i, name in enumerate(ops):
            s = results["tasks"][task][name]
            mean = [s[m]["mean"] for m in MESHINGS]
            std = [s[m]["std"] for m in MESHINGS]
            ax.bar(np.arange(len(MESHINGS)) + (i - (len(ops) - 1) / 2) * w, mean, w, yerr=std, label=name, capsize=2)
        ax.set_xticks(np.arange(len(MESHINGS)), [f"{m}" for m in MESHINGS])
        ax.set_ylabel(label)
        ax.set_title(f"{'classification' if task == 'cls' else 'mean-curvature regression'}, trained on regular")
        if task == "reg":
            ax.set_yscale("log")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=len(ops), fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="tiny meshes and data, few epochs (under a minute)")
    ap.add_argument("--per-class", type=int, default=20, help="shapes per family (2/3 train, 1/3 test)")
    ap.add_argument("--size", type=int, default=3, help="icosphere level of the meshes (3: 642 vertices)")
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--width", type=int, default=32)
    ap.add_argument("--blocks", type=int, default=3)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--lr", type=float, default=5e-3)
    ap.add_argument("--operators", default=",".join(OPERATORS))
    ap.add_argument(
        "--max-steps", type=int, default=32, help="explicit substeps per diffusion at most (LaplacianDiffusion)"
    )
    ap.add_argument("--features-only", action="store_true", help="stop after the input features' errors (no training)")
    ap.add_argument("--out", help="write the results as JSON here")
    ap.add_argument("--plot", help="write the figure (PNG) here")
    args = ap.parse_args(argv)
    if args.quick:
        args.per_class, args.size, args.epochs, args.seeds, args.width, args.blocks, args.batch = 5, 2, 40, 2, 16, 2, 4
    torch.set_num_threads(1)
    # the local fit reports its per-row order fallbacks (poles of the lat-long grid): expected here
    warnings.filterwarnings("ignore", message="local fit")
    op_names = args.operators.split(",")
    t0 = time.perf_counter()
    data = make_dataset(args.per_class, args.size, op_names, np.random.default_rng(0))
    build_s = time.perf_counter() - t0
    nv = {m: float(np.mean([it["nv"] for it in data["items"][m]])) for m in MESHINGS}
    print(
        f"data: {data['n_train']} train, {data['n_test']} test shapes x {len(MESHINGS)} meshings, built in {build_s:.0f} s"
    )
    print("mean vertices per meshing: " + ", ".join(f"{m} {nv[m]:.0f}" for m in MESHINGS))
    results = {
        "config": {k: v for k, v in vars(args).items() if k not in ("out", "plot")},
        "operators": op_names,
        "vertices": nv,
        "n_train": data["n_train"],
        "n_test": data["n_test"],
        "build_s_per_mesh": {n: float(np.mean(data["build"][n])) for n in op_names},
        "tasks": {},
        "feature_rms": feature_errors(data, op_names),
    }
    for name in results["feature_rms"]:
        row = "  ".join(f"{m} {e:.3f}" for m, e in results["feature_rms"][name].items())
        print(f"H feature RMS error, {name:8s} {row}")
    for task in () if args.features_only else ("cls", "reg"):
        results["tasks"][task] = {}
        for name in op_names:
            runs = [train_one(data, name, task, seed, args) for seed in range(args.seeds)]
            s = results["tasks"][task][name] = summarise(runs)
            row = "  ".join(f"{k} {s[k]['mean']:.3f}+-{s[k]['std']:.3f}" for k in ["train", *MESHINGS])
            print(f"{task} {name:8s} {row}  epoch {s['epoch_s']['mean']:.2f} s", flush=True)
    results["total_s"] = time.perf_counter() - t0
    print(f"total {results['total_s']:.0f} s")
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1))
    if args.plot and results["tasks"]:
        plot(results, args.plot)
    return results


if __name__ == "__main__":
    main()
