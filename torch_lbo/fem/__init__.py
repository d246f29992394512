"""Finite elements on the surface: the compact diffusion operator and the high-order eigenbasis.

- :mod:`.intrinsic`: the builder of ``method="intrinsic-delaunay"``, linear FEM on the intrinsic
  Delaunay triangulation (robust-laplacian), the default of :func:`torch_lbo.diffusion_operator`.
- :mod:`.nodes`: edge nodes on the surface, placed by local height fits.
- :mod:`.p2`: isoparametric quadratic (P2) stiffness and mass on the curved triangles.
- :mod:`.pencil`: the k smallest eigenpairs of a sparse pencil, certified by inertia.
"""
