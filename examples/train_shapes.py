"""Train a small diffusion network to tell spheres, ellipsoids and tori apart.

    python examples/train_shapes.py [--quick] [--epochs 40] [--per-class 16]

Generated shapes (random size, orientation, vertex noise), one LocalizedLBO per mesh, a
network of two DiffusionBlocks over the vertices, mass-weighted mean pooling and a linear
classifier. Meshes of different sizes go through one packed block-diagonal operator per batch.
Prints the test accuracy (chance: 1/3).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
import trimesh
from scipy.spatial.transform import Rotation

from torch_lbo import LocalizedLBO
from torch_lbo.nn import DiffusionBlock, pack_features, pack_operators


def make_shape(kind: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    if kind == 0:
        m = trimesh.creation.icosphere(subdivisions=2)
        v = np.asarray(m.vertices)
    elif kind == 1:
        m = trimesh.creation.icosphere(subdivisions=2)
        v = np.asarray(m.vertices) * rng.uniform([1.3, 0.6, 0.6], [1.8, 0.9, 0.9])
    else:
        m = trimesh.creation.torus(
            major_radius=1.0, minor_radius=rng.uniform(0.3, 0.5), major_sections=20, minor_sections=10
        )
        v = np.asarray(m.vertices)
    v = v + rng.normal(0, 0.01, v.shape)
    v = v @ Rotation.random(random_state=rng).as_matrix().T * rng.uniform(0.5, 2.0)
    return v, np.asarray(m.faces)


class Net(torch.nn.Module):
    def __init__(self, width: int = 16, classes: int = 3) -> None:
        super().__init__()
        self.lift = torch.nn.Linear(2, width)
        self.blocks = torch.nn.ModuleList([DiffusionBlock(width, 32, init_time=0.05) for _ in range(2)])
        self.head = torch.nn.Linear(width, classes)

    def forward(self, x, packed, offsets):
        h = self.lift(x)
        for block in self.blocks:
            h = block(h, operator=packed)
        mass = packed.mass.to(h)[:, None]
        sums = torch.zeros(len(offsets) - 1, h.shape[1], dtype=h.dtype)
        seg = torch.repeat_interleave(torch.arange(len(offsets) - 1), offsets[1:] - offsets[:-1])
        sums = sums.index_add(0, seg, mass * h)
        area = torch.zeros(len(offsets) - 1, 1, dtype=h.dtype).index_add(0, seg, mass)
        return self.head(sums / area)


def features(v: np.ndarray) -> torch.Tensor:
    """Rotation- and scale-invariant input: distance to the centroid over its mean."""
    d = np.linalg.norm(v - v.mean(0), axis=1)
    d = d / d.mean()
    return torch.as_tensor(np.stack([d, (d - 1) ** 2], axis=1), dtype=torch.float32)


def main(argv: list[str] | None = None) -> float:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small data and few epochs (under a minute)")
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--per-class", type=int, default=24)
    args = ap.parse_args(argv)
    if args.quick:
        args.epochs, args.per_class = 60, 8
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    data = []
    for k in range(3 * args.per_class):
        v, f = make_shape(k % 3, rng)
        op = LocalizedLBO(v, f, dtype=torch.float32, progress=False, workers=1, method="eq14")
        data.append((features(v), op, k % 3))
    train, test = data[: len(data) * 2 // 3], data[len(data) * 2 // 3 :]
    net = Net()
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)

    def batch(items):
        x, offsets = pack_features([it[0] for it in items])
        packed = pack_operators([it[1] for it in items])
        return x, packed, offsets, torch.tensor([it[2] for it in items])

    test_batch = batch(test)
    for _epoch in range(args.epochs):
        order = rng.permutation(len(train))
        for s in range(0, len(train), 8):
            x, packed, offsets, y = batch([train[i] for i in order[s : s + 8]])
            opt.zero_grad()
            loss = torch.nn.functional.cross_entropy(net(x, packed, offsets), y)
            loss.backward()
            opt.step()
    with torch.no_grad():
        x, packed, offsets, y = test_batch
        acc = (net(x, packed, offsets).argmax(1) == y).float().mean().item()
    print(
        f"test accuracy {acc:.1%} on {len(test)} shapes (chance 33%), {args.epochs} epochs, {len(train)} training shapes"
    )
    return acc


if __name__ == "__main__":
    main()
