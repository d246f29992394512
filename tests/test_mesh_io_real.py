"""A sweep of generated public-style files: each loads into a mesh the operator accepts, or
load_mesh refuses it and says what to fix."""

import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import LocalizedLBO, load_mesh, mean_curvature
from torch_lbo.mesh.checks import check_manifold_edges, check_mesh, check_orientation


def write_obj(path, v, f, *, textured=False):
    lines = ["# exported by a generator", "mtllib scene.mtl"] if textured else []
    lines += [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in v]
    if textured:
        lines += ["usemtl skin"]
    for k, (a, b, c) in enumerate(f):
        if textured:
            lines += [f"vt {0.01 * (k % 97):.4f} {0.02 * (k % 43):.4f}"] * 3 + ["vn 0 0 1"]
            lines.append(f"f {a + 1}/{3 * k + 1}/{k + 1} {b + 1}/{3 * k + 2}/{k + 1} {c + 1}/{3 * k + 3}/{k + 1}")
        else:
            lines.append(f"f {a + 1} {b + 1} {c + 1}")
    path.write_text("\n".join(lines) + "\n")


def split_corners(v, f, mask):
    """Faces in `mask` get their own copies of their vertices (a seam around them)."""
    v, f = list(map(tuple, v)), np.array(f)
    copy = {}
    for k in np.flatnonzero(mask):
        for j in range(3):
            a = f[k, j]
            if a not in copy:
                copy[a] = len(v)
                v.append(v[a])
            f[k, j] = copy[a]
    return np.array(v), f


def scan_with_holes(path):
    m = trimesh.creation.icosphere(subdivisions=3)
    rng = np.random.default_rng(1)
    keep = np.ones(len(m.faces), bool)
    keep[rng.choice(len(m.faces), 40, replace=False)] = False
    v = m.vertices + 0.002 * rng.standard_normal(m.vertices.shape)
    trimesh.Trimesh(v, m.faces[keep], process=False).export(path.with_suffix(".ply"))
    return path.with_suffix(".ply"), "ok"


def cad_box(path):
    m = trimesh.creation.box()
    m = m.subdivide().subdivide()
    n = m.face_normals
    side = np.argmax(np.abs(n), 1) * 2 + (n[np.arange(len(n)), np.argmax(np.abs(n), 1)] > 0)
    v, f = np.array(m.vertices), np.array(m.faces)
    for s in range(6):  # every side its own copy of its vertices: sharp edges exported as seams
        v, f = split_corners(v, f, side == s)
    write_obj(path.with_suffix(".obj"), v, f)
    return path.with_suffix(".obj"), "closed"


def two_cubes_touching_at_a_vertex(path):
    a = trimesh.creation.box()
    b = trimesh.creation.box()
    b.apply_translation([1, 1, 1])  # corner (.5,.5,.5) of a is corner (.5,.5,.5) of b
    m = trimesh.util.concatenate([a, b])
    m.merge_vertices()  # one shared vertex line: a non-manifold vertex in the file itself
    m.export(path.with_suffix(".off"))
    return path.with_suffix(".off"), "ok"


def cubes_with_a_fin(path):
    a = trimesh.creation.box()
    b = trimesh.creation.box()
    b.apply_translation([1, 1, 1])
    v = np.concatenate([a.vertices, b.vertices, [[0.5, 0.5, 2.0]]])
    f = np.concatenate([a.faces, b.faces + 8])
    e = a.vertices[a.edges_unique[0]]
    ia, ib = (int(np.flatnonzero((v == p).all(1))[0]) for p in e)
    f = np.concatenate([f, [[ia, ib, len(v) - 1]]])  # a third triangle on a cube edge
    trimesh.Trimesh(v, f, process=False).export(path.with_suffix(".off"))
    return path.with_suffix(".off"), "refused"


def soup_cubes_touching(path):
    a = trimesh.creation.box()
    b = trimesh.creation.box()
    b.apply_translation([1, 1, 1])
    m = trimesh.util.concatenate([a, b])
    m.export(path.with_suffix(".stl"))  # an STL: a soup, every triangle its own corners
    return path.with_suffix(".stl"), "closed"


def unreferenced(path):
    m = trimesh.creation.icosphere(subdivisions=2)
    extra = np.random.default_rng(2).random((50, 3)) * 3
    v = np.concatenate([m.vertices[:80], extra, m.vertices[80:]])
    f = np.where(m.faces >= 80, m.faces + 50, m.faces)
    write_obj(path.with_suffix(".obj"), v, f)
    return path.with_suffix(".obj"), "closed"


def ply_strips(path):
    n = 6
    v = [(i, r, 0.1 * i * r) for i in range(n) for r in (0, 1)]
    s = list(range(2 * n))
    text = (
        f"ply\nformat ascii 1.0\nelement vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
        "element tristrips 1\nproperty list int int vertex_indices\nend_header\n"
    )
    text += "".join(f"{x} {y} {z}\n" for x, y, z in v) + f"{len(s)} " + " ".join(map(str, s)) + "\n"
    path.with_suffix(".ply").write_text(text)
    return path.with_suffix(".ply"), "ok"


def textured_obj(path):
    m = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3, major_sections=24, minor_sections=12)
    write_obj(path.with_suffix(".obj"), m.vertices, m.faces, textured=True)
    return path.with_suffix(".obj"), "closed"


GENERATORS = [
    scan_with_holes,
    cad_box,
    two_cubes_touching_at_a_vertex,
    cubes_with_a_fin,
    soup_cubes_touching,
    unreferenced,
    ply_strips,
    textured_obj,
]


@pytest.mark.parametrize("make", GENERATORS, ids=[g.__name__ for g in GENERATORS])
def test_public_style_files(tmp_path, make):
    path, expect = make(tmp_path / make.__name__)
    if expect == "refused":
        with pytest.raises(ValueError, match="non-manifold edge.*allow_nonmanifold=True") as info:
            load_mesh(path)
        assert "Split or remove" in str(info.value)
        loaded = load_mesh(path, allow_nonmanifold=True)  # the opt-in still gives a valid (heat) input
        check_mesh(loaded.vertices, loaded.faces)
        return
    loaded = load_mesh(path)
    v, f = check_mesh(loaded.vertices, loaded.faces)
    check_manifold_edges(f)
    check_orientation(f)
    # whatever load_mesh returns builds, with the default and with the paper's operator
    for options in ({}, {"method": "eq14", "geodesic": "exact"}):
        op = LocalizedLBO(loaded, **options)
        assert torch.isfinite(op.values).all(), options
        assert torch.isfinite(mean_curvature(loaded, operator=op)).all(), options
    if expect == "closed":
        tm = trimesh.Trimesh(v, f, process=False)
        assert tm.is_watertight, loaded.report
        assert tm.is_winding_consistent, loaded.report
