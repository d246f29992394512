"""Edge nodes on the surface for the quadratic elements, placed by local height fits.

A P2 element needs a sixth node on each edge, on the surface near the edge's midpoint. The
chord midpoint is O(h^2) off the surface, which makes the elements linear in disguise; the
isoparametric rate (eigenvalue error O(h^3) from the geometry, Demlow 2009) needs the node
O(h^3)-close. Each vertex x fits a height function z = p(u, v) of degree 4 (no constant: it
passes through x) to its surface stencil in a tangent frame around its normal, by weighted
least squares; the node of edge (x, y) is the mean of the two fits' points above the chord
midpoint, each O(h^5) from the surface on isotropic meshes. A vertex fits the cubic instead
where the quartic does not halve the cubic's height residual (a scan's noise: half the shipped
bunny's vertices), where its stencil cannot carry the quartic, or where the quartic's normal
matrix is conditioned worse than ``_MAX_CONDITION_QUARTIC`` (stencils on a few grid lines of an
anisotropic lattice, where unguarded quartics were wild at the chord midpoints: the remeshing
benchmark's anisotropic torus' P2 area +2.3% against the cubic's -3.6e-4). A vertex whose stencil
cannot carry the cubic either (too few neighbours, a poorly conditioned fit, a crease) gives the
cubic Hermite estimate from the vertex normals, and an edge whose lift would exceed half its
length keeps the chord midpoint.

Why degree 4 (the default since 2026-12-25; ``degree=3`` gives the cubic everywhere): on
isotropic meshes the nodes are 6-50x closer to the surface and every P2 spectrum, convergence and
Neumann check improves by 1.05-1.8x (docs/spectral.md); DiffusionNet's model trained on them
(docs/diffusionnet.md, nine training seeds) regresses as the cubic's and classifies as well.
Nodes of boundary edges go on the boundary curve instead (:func:`_boundary_nodes`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..mesh.geometry import monomial_exponents, monomials, tangent_basis, unique_edges, vertex_normals
from ..neighbourhoods.surface import SurfaceGraph, stencil_arrays

__all__ = ["NODES_REVISION", "EdgeNodes", "Fits", "edge_nodes", "height_fits"]

#: the default nodes' revision, part of the cache keys of every P2 result (eigenbases, the
#: DiffusionNet tuple), so that a basis cached with other nodes is solved again: 1 the cubic
#: height fits (to 2026-12-24), 2 the quartic with the cubic fallback
NODES_REVISION = 2

# Stencil size of the height fits: the vertex and 19 neighbours (about two rings), for 9 unknowns
# (14 at degree 4: 20, 22, 24 and 26 were measured, 20 placed the nodes best on coarse tori).
_STENCIL = 20
# A fit whose normal matrix is worse conditioned than this (in stencil-radius units) is not used.
_MAX_CONDITION = 1e8
# The quartic's own, tighter bound. A stencil whose points lie on four grid lines (an anisotropic
# lattice) makes the quartic's normal matrix singular but for the curvature's perturbation: a
# degree-4 polynomial vanishes on the four lines, and the fit adds any multiple of it, small at
# the points but not at the chord midpoints between the lines (wild nodes with a small residual).
# Measured (640-vertex meshes; the stencil-radius Gram matrix of the 14 quartic monomials):
# isotropic meshes (icosphere, random-point sphere, the remeshing benchmark's regular and random
# tori) <= 7.1e5 at every vertex, 36 x 18 torus lattice 1.5e7 at the 90th percentile, the
# remeshing benchmark's anisotropic torus 2.3e8 in the median. Such a vertex fits the cubic.
_MAX_CONDITION_QUARTIC = 1e6
# A boundary loop turning by more than this at a vertex has a corner there (a crease of the rim).
_MAX_TURN = np.radians(40.0)
# Neighbours whose normal turns more than ~84 degrees from the vertex's are not on its sheet.
_MIN_NORMAL_DOT = 0.1
# The higher degree is used where its heights' residual is at most this times the lower degree's
# (in stencil-radius units, plus a rounding floor): on smooth surfaces the quartic leaves
# 0.02-0.15 of the cubic's residual in the median and <= 0.43 at the 99th percentile (spheres,
# ellipsoids, tori, regular and random-point, 640 vertices); on the shipped bunny scan 0.55 in the
# median, 0.82 at the 90th percentile: there a quartic mostly fits the scan's noise.
_RESOLVES = 0.5
_RESIDUAL_FLOOR = 1e-12
# Vertices per block of height fits: bounds the (block, 20, N) work arrays (~40 MB each at N = 14).
_BLOCK = 16384


@dataclass
class Fits:
    """Per-vertex frames and stencils of :func:`height_fits`.

    ``normals``, ``e1``, ``e2`` (V, 3) the frames; ``coef`` (V, N) the height coefficients of the
    monomials ``expo`` in (u / scale, v / scale); ``scale`` (V,) the stencil radius; ``ok`` (V,)
    usable fits.
    """

    normals: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    coef: np.ndarray
    scale: np.ndarray
    ok: np.ndarray
    expo: np.ndarray


@dataclass
class EdgeNodes:
    """The edges (E, 2) (``edges[:, 0] < edges[:, 1]``), their nodes (E, 3) on the surface,
    ``fitted`` (E,) bool: both end vertices' height fits (or the rim curve) placed the node (else
    the Hermite estimate or the chord midpoint did), and the vertices' ``fits``."""

    edges: np.ndarray
    points: np.ndarray
    fitted: np.ndarray
    fits: Fits


def height_fits(
    vertices: np.ndarray, faces: np.ndarray, degree: int = 3, stencil: int = _STENCIL, fallback: int | None = None
) -> Fits:
    """Per-vertex height functions over the tangent plane of the vertex normal (:class:`Fits`):
    z = sum_m coef_m (u/s)^a (v/s)^b over the monomials of ``monomial_exponents(degree,
    constant=False)``, s the stencil radius, by weighted least squares on the surface stencil.
    Vertices whose stencil cannot carry ``degree``, or where it leaves more than ``_RESOLVES``
    times the residual of ``fallback`` (< degree, or None for none) on the same stencil, fit
    ``fallback``: its coefficients lead ``coef`` (the monomials are degree-ordered), the higher
    ones are 0."""
    n = vertices.shape[0]
    normals = vertex_normals(vertices, faces)
    e1, e2 = tangent_basis(normals)
    graph = SurfaceGraph(vertices, faces, normals)
    cols, dist = stencil_arrays(graph, np.arange(n, dtype=np.int64), stencil, min_normal_dot=_MIN_NORMAL_DOT)
    valid = cols < n
    scale = np.where(valid, dist, 0.0).max(axis=1)
    scale = np.where(scale > 0, scale, 1.0)
    expo = monomial_exponents(degree, constant=False)
    degrees = (degree,) if fallback is None or fallback >= degree else (degree, fallback)
    coef = np.zeros((n, expo.shape[0]))
    ok = np.zeros(n, dtype=bool)
    for b0 in range(0, n, _BLOCK):  # bounded memory: (block, k, N) design matrices
        rows = np.arange(b0, min(b0 + _BLOCK, n))
        c, sc = np.where(valid[rows], cols[rows], 0), scale[rows, None]
        rel = vertices[c] - vertices[rows, None, :]
        u = np.einsum("vki,vi->vk", rel, e1[rows]) / sc
        v = np.einsum("vki,vi->vk", rel, e2[rows]) / sc
        z = np.einsum("vki,vi->vk", rel, normals[rows]) / sc
        design = monomials(u, v, expo)  # (B, k, N)
        rho = np.where(valid[rows], dist[rows] / sc, 2.0)
        weight = np.clip(1.0 - rho**2 / 1.21, 0.0, None) ** 2  # smooth, zero just past the stencil
        # one normal matrix for both degrees: the monomials are degree-ordered, so the lower
        # degree's is its leading block (batched matmul: 3-operand einsum was 4x slower)
        weighted = design * weight[..., None]
        gram = np.matmul(weighted.transpose(0, 2, 1), design)
        rhs = np.matmul(weighted.transpose(0, 2, 1), z[..., None])[..., 0]
        fits = [
            _solve_heights(
                gram,
                rhs,
                design,
                weight,
                z,
                monomial_exponents(deg, constant=False).shape[0],
                _MAX_CONDITION_QUARTIC if deg >= 4 else _MAX_CONDITION,
            )
            for deg in degrees
        ]
        sol, good, res = fits[0]
        if len(fits) > 1:
            # the lower degree where it is the only usable fit, or where the higher one does not
            # fit the heights clearly better (noise, not surface: module docstring)
            low_sol, low_good, low_res = fits[1]
            better = res <= _RESOLVES * low_res + _RESIDUAL_FLOOR
            take_low = low_good & ~(good & better)
            sol = np.where(take_low[:, None], np.pad(low_sol, ((0, 0), (0, sol.shape[1] - low_sol.shape[1]))), sol)
            good = good | low_good
        coef[rows[good]] = sol[good]
        ok[rows[good]] = True
    return Fits(normals, e1, e2, coef, scale, ok, expo)


def _solve_heights(gram_all, rhs_all, design, weight, z, nm, max_condition=_MAX_CONDITION):
    """The height fit on the leading ``nm`` columns of ``design`` (B, k, N), whose weighted normal
    matrix and right-hand side are ``gram_all`` (B, N, N) and ``rhs_all`` (B, N): (B, nm)
    coefficients (0 where not usable: too few points, or a normal matrix conditioned worse than
    ``max_condition``), (B,) usable, (B,) weighted rms residual of the heights (inf where not)."""
    d = design[:, :, :nm]
    gram = np.ascontiguousarray(gram_all[:, :nm, :nm])
    rhs = rhs_all[:, :nm]
    eig = np.linalg.eigvalsh(gram)
    # the vertex itself (rel = 0) adds nothing: the fit passes through it by construction
    good = ((weight > 0).sum(axis=1) >= nm + 3) & np.isfinite(eig).all(axis=1)
    good &= eig[:, 0] > eig[:, -1] / max_condition
    sol = np.zeros((d.shape[0], nm))
    if good.any():
        sol[good] = np.linalg.solve(gram[good], rhs[good][..., None])[..., 0]
    good &= np.isfinite(sol).all(axis=1)
    sol[~good] = 0.0
    res = z - np.matmul(d, sol[..., None])[..., 0]
    res = np.sqrt((weight * res * res).sum(axis=1) / np.maximum(weight.sum(axis=1), 1e-300))
    return sol, good, np.where(good, res, np.inf)


def _lift(vertices, fits: Fits, edges, side: int, point: np.ndarray) -> np.ndarray:
    """The point of vertex ``edges[:, side]``'s height fit above ``point`` (E, 3)."""
    normals, e1, e2, coef, scale, expo = fits.normals, fits.e1, fits.e2, fits.coef, fits.scale, fits.expo
    x = edges[:, side]
    d = point - vertices[x]
    s = scale[x][:, None]
    u = np.einsum("ei,ei->e", d, e1[x])[:, None] / s
    v = np.einsum("ei,ei->e", d, e2[x])[:, None] / s
    height = (coef[x] * monomials(u, v, expo)[:, 0]).sum(axis=1) * s[:, 0]
    return vertices[x] + u * s * e1[x] + v * s * e2[x] + height[:, None] * normals[x]


def edge_nodes(vertices: np.ndarray, faces: np.ndarray, degree: int = 4) -> EdgeNodes:
    """A node on the surface for every edge of the mesh (module docstring).

    Parameters
    ----------
    vertices : (V, 3) float64, faces : (F, 3) int64, checked
    degree : the height fits' degree (2 gives O(h^3) nodes, 3 O(h^4), 4 O(h^5) on isotropic
        meshes); at degree 4 vertices fit the cubic where the quartic does not resolve better or
        is too poorly conditioned (stencils along grid lines: module docstring, :func:`height_fits`)

    Returns
    -------
    EdgeNodes
    """
    edges = unique_edges(faces)
    fits = height_fits(vertices, faces, degree, fallback=3 if degree > 3 else None)
    normals, ok = fits.normals, fits.ok
    a, b = edges[:, 0], edges[:, 1]
    chord = vertices[b] - vertices[a]
    mid = 0.5 * (vertices[a] + vertices[b])
    # cubic Hermite between the two vertices with tangents the chord projected on each tangent plane
    hermite = (
        mid
        + (
            np.einsum("ei,ei->e", chord, normals[b])[:, None] * normals[b]
            - np.einsum("ei,ei->e", chord, normals[a])[:, None] * normals[a]
        )
        / 8.0
    )
    from_a, from_b = _lift(vertices, fits, edges, 0, mid), _lift(vertices, fits, edges, 1, mid)
    both, only_a, only_b = ok[a] & ok[b], ok[a] & ~ok[b], ~ok[a] & ok[b]
    points = hermite.copy()
    points[both] = 0.5 * (from_a[both] + from_b[both])
    points[only_a] = from_a[only_a]
    points[only_b] = from_b[only_b]
    on_rim = _boundary_nodes(vertices, faces, edges, points)
    wild = ~np.isfinite(points).all(axis=1) | (
        np.linalg.norm(points - mid, axis=1) > 0.5 * np.linalg.norm(chord, axis=1)
    )
    points[wild] = mid[wild]
    return EdgeNodes(edges, points, (both | on_rim) & ~wild, fits)


def _boundary_nodes(vertices: np.ndarray, faces: np.ndarray, edges: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Move the nodes of boundary edges onto the boundary curve, in place; (E,) bool of those moved.

    A node lifted along the surface normal leaves a curved boundary by O(h^2) (a small circle's
    chord midpoint lifts inward), which costs the eigenvalues O(h^2). On a manifold boundary loop
    the node of edge (a, b) is instead the cubic through the loop's p, a, b, q (chord-length
    parameters, Lagrange form) at the middle of (a, b): O(h^4) from the boundary curve; at a
    corner (a turn over 40 degrees) the quadratic through the smooth side's three points, and
    between two corners the surface lift. Boundary vertices with more than two boundary edges (non-manifold rims) keep the lift.
    """
    n = vertices.shape[0]
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    key, count = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
    rim_key = key[count == 1]
    edge_key = edges[:, 0] * n + edges[:, 1]
    is_rim = np.isin(edge_key, rim_key)
    moved = np.zeros(len(edges), dtype=bool)
    if not is_rim.any():
        return moved
    rim = edges[is_rim]
    degree = np.bincount(rim.ravel(), minlength=n)
    # each rim vertex's two rim neighbours (for degree-2 vertices)
    src, dst = np.concatenate([rim[:, 0], rim[:, 1]]), np.concatenate([rim[:, 1], rim[:, 0]])
    order = np.argsort(src, kind="stable")
    src, dst = src[order], dst[order]
    start = np.searchsorted(src, np.arange(n))
    two = degree == 2
    nbr = np.full((n, 2), -1, dtype=np.int64)
    nbr[two, 0] = dst[start[two]]
    nbr[two, 1] = dst[start[two] + 1]
    a, b = rim[:, 0], rim[:, 1]
    ok = (degree[a] == 2) & (degree[b] == 2)
    p = np.where(nbr[a, 0] == b, nbr[a, 1], nbr[a, 0])
    q = np.where(nbr[b, 0] == a, nbr[b, 1], nbr[b, 0])
    ok &= (p >= 0) & (q >= 0) & (p != b) & (q != a) & (p != q)
    if not ok.any():
        return moved
    a, b, p, q = a[ok], b[ok], p[ok], q[ok]
    x = [vertices[i] for i in (p, a, b, q)]
    seg = [x[i + 1] - x[i] for i in range(3)]
    length = [np.linalg.norm(d, axis=1) for d in seg]
    # a corner (the loop turns by more than _MAX_TURN at a or b) is a crease of the boundary:
    # interpolate only across the smooth side, and not at all across two corners
    smooth_a = (seg[0] * seg[1]).sum(1) > np.cos(_MAX_TURN) * length[0] * length[1]
    smooth_b = (seg[1] * seg[2]).sum(1) > np.cos(_MAX_TURN) * length[1] * length[2]
    t = np.zeros((len(a), 4))
    t[:, 1] = length[0]
    t[:, 2] = t[:, 1] + length[1]
    t[:, 3] = t[:, 2] + length[2]
    s = 0.5 * (t[:, 1] + t[:, 2])
    use = np.stack([smooth_a, np.ones_like(smooth_a), np.ones_like(smooth_a), smooth_b], 1)  # (R, 4)
    node = np.zeros((len(a), 3))
    for i in range(4):
        basis = np.where(use[:, i], 1.0, 0.0)
        for j in range(4):
            if j != i:
                basis *= np.where(use[:, j], (s - t[:, j]) / (t[:, i] - t[:, j]), 1.0)
        node += basis[:, None] * x[i]
    curve = smooth_a | smooth_b
    ok[np.flatnonzero(ok)[~curve]] = False
    node = node[curve]
    where = np.flatnonzero(is_rim)[ok]
    points[where] = node
    moved[where] = True
    return moved
