"""Reading the geometry of mesh files: OBJ and strip PLY by our own parsers, the rest by trimesh.

OBJ files are parsed here (geometry only: ``mtllib``, ``usemtl``, ``vt`` and ``vn`` are ignored),
so that no imaging package is ever needed to read a textured mesh; PLY files with triangle
strips are decoded here because trimesh reads them as no triangles. Every reader returns
(positions (N, 3) float64 in the file's vertex order, faces (F, 3) int64 into them, a report).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["read_geometry"]


def _fan(polys: list[list[int]]) -> tuple[np.ndarray, int]:
    """Triangles of polygons as fans around their first corner, and how many were not triangles."""
    tris = []
    n_poly = 0
    for p in polys:
        if len(p) > 3:
            n_poly += 1
        tris.extend((p[0], p[k], p[k + 1]) for k in range(1, len(p) - 1))
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3), n_poly


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Positions (every ``v`` line, in order) and triangles of an OBJ; materials are ignored."""
    verts: list[list[str]] = []
    polys: list[list[int]] = []
    combos: set[str] = set()  # the (position/texture/normal) corners a seam-splitting loader makes vertices of
    text = path.read_text(encoding="utf-8", errors="replace").replace("\\\r\n", " ").replace("\\\n", " ")
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split("#", 1)[0].split()
        if not parts:
            continue
        tag = parts[0]
        if tag == "v":
            if len(parts) < 4:
                raise ValueError(f"{str(path)!r} line {lineno}: a `v` line needs 3 coordinates, got {line.strip()!r}")
            verts.append(parts[1:4])
        elif tag == "f":
            idx = []
            for corner in parts[1:]:
                try:
                    i = int(corner.split("/", 1)[0])
                except ValueError:
                    raise ValueError(f"{str(path)!r} line {lineno}: bad face corner {corner!r}") from None
                if i == 0:
                    raise ValueError(f"{str(path)!r} line {lineno}: OBJ indices start at 1, got 0")
                idx.append(i - 1 if i > 0 else len(verts) + i)  # negative: relative to the lines so far
                combos.add(f"{idx[-1]}/{corner.partition('/')[2]}")
            if len(idx) >= 3:
                polys.append(idx)
    try:
        v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    except ValueError as exc:
        raise ValueError(f"could not read the vertices of {str(path)!r}: {exc}") from exc
    f, n_poly = _fan(polys)
    seam = len(combos) - len(np.unique(f)) if len(f) else 0
    return v, f, {"triangulated_polygons": n_poly, "_seam_copies": seam}


_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


def _ply_header(data: bytes) -> tuple[str, list, int]:
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise ValueError("not a PLY file (no `ply` ... `end_header` header)")
    body = data.index(b"\n", end) + 1
    fmt, elements = "", []
    for line in data[:end].decode("ascii", errors="replace").splitlines():
        p = line.split()
        if not p:
            continue
        if p[0] == "format":
            fmt = p[1]
        elif p[0] == "element":
            elements.append((p[1], int(p[2]), []))
        elif p[0] == "property" and elements:
            if p[1] == "list":
                elements[-1][2].append((p[4], _PLY_TYPES[p[2]], _PLY_TYPES[p[3]]))
            else:
                elements[-1][2].append((p[2], None, _PLY_TYPES[p[1]]))
    return fmt, elements, body


def _read_ply_elements(path: Path) -> dict:
    """Every element of a PLY as {name: {property: array or list of arrays}} (ASCII or binary)."""
    data = path.read_bytes()
    fmt, elements, pos = _ply_header(data)
    out: dict = {}
    if fmt == "ascii":
        tokens = data[pos:].split()
        k = 0
        for name, count, props in elements:
            cols: dict = {p[0]: [] for p in props}
            for _ in range(count):
                for pname, ltype, vtype in props:
                    if ltype is None:
                        cols[pname].append(float(tokens[k]))
                        k += 1
                    else:
                        n = int(tokens[k])
                        cols[pname].append(np.asarray(tokens[k + 1 : k + 1 + n], dtype=np.float64).astype(vtype))
                        k += 1 + n
            out[name] = {pn: (np.asarray(c) if props[i][1] is None else c) for i, (pn, c) in enumerate(cols.items())}
        return out
    if fmt not in ("binary_little_endian", "binary_big_endian"):
        raise ValueError(f"unknown PLY format {fmt!r}")
    end = "<" if fmt == "binary_little_endian" else ">"
    for name, count, props in elements:
        if all(p[1] is None for p in props):  # fixed-size rows: one structured read
            dt = np.dtype([(p[0], end + p[2]) for p in props])
            arr = np.frombuffer(data, dtype=dt, count=count, offset=pos)
            pos += dt.itemsize * count
            out[name] = {p[0]: arr[p[0]] for p in props}
            continue
        cols = {p[0]: [] for p in props}
        for _ in range(count):
            for pname, ltype, vtype in props:
                if ltype is None:
                    x = np.frombuffer(data, dtype=end + vtype, count=1, offset=pos)[0]
                    pos += np.dtype(vtype).itemsize
                    cols[pname].append(x)
                else:
                    n = int(np.frombuffer(data, dtype=end + ltype, count=1, offset=pos)[0])
                    pos += np.dtype(ltype).itemsize
                    cols[pname].append(np.frombuffer(data, dtype=end + vtype, count=n, offset=pos))
                    pos += n * np.dtype(vtype).itemsize
        out[name] = {pn: (np.asarray(c) if props[i][1] is None else c) for i, (pn, c) in enumerate(cols.items())}
    return out


def _strip_triangles(strip: np.ndarray) -> np.ndarray:
    """Triangles of one strip: windings alternate, -1 restarts, degenerate (swap) triangles skipped."""
    tris = []
    s = np.asarray(strip, dtype=np.int64).ravel()
    for seg in np.split(s, np.flatnonzero(s < 0)):
        seg = seg[seg >= 0]
        if len(seg) < 3:
            continue
        t = np.stack([seg[:-2], seg[1:-1], seg[2:]], axis=1)
        t[1::2] = t[1::2][:, [1, 0, 2]]
        tris.append(t)
    t = np.concatenate(tris) if tris else np.zeros((0, 3), dtype=np.int64)
    keep = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])
    return t[keep]


def _read_ply_strips(path: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    el = _read_ply_elements(path)
    vert = el.get("vertex", {})
    if not all(c in vert for c in "xyz"):
        raise ValueError("the PLY has no vertex element with x, y, z")
    v = np.column_stack([np.asarray(vert[c], dtype=np.float64) for c in "xyz"])
    parts, n_poly, n_strip = [], 0, 0
    for name, key in (("face", ("vertex_indices", "vertex_index")), ("tristrips", ("vertex_indices", "vertex_index"))):
        props = el.get(name, {})
        lists = next((props[k] for k in key if k in props), [])
        if name == "face":
            f, n_poly = _fan([list(map(int, p)) for p in lists])
        else:
            f = np.concatenate([_strip_triangles(s) for s in lists]) if len(lists) else np.zeros((0, 3), np.int64)
            n_strip = len(f)
        parts.append(f)
    return v, np.concatenate(parts).astype(np.int64), {"triangulated_polygons": n_poly, "strip_triangles": n_strip}


def _ply_has_strips(path: Path) -> bool:
    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
    end = head.find(b"end_header")
    return end >= 0 and b"element tristrips" in head[:end]


def _read_trimesh(path: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh", process=False, skip_materials=True)
    except TypeError:  # a loader without the option
        mesh = trimesh.load(path, force="mesh", process=False)
    v = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    f = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    return v, f, {}


def read_geometry(path: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    suffix = path.suffix.lower()
    if suffix == ".obj":
        return _read_obj(path)
    if suffix == ".ply" and _ply_has_strips(path):
        return _read_ply_strips(path)
    return _read_trimesh(path)


# ------------------------------------------------------------------------------------ topology
