"""Surface neighbourhoods: the k nearest vertices reached through mesh edges (the local fit's stencils).

Sheets close in space but far through the surface are never coupled. Geodesic balls (eq. (14)'s
neighbourhoods) are :mod:`torch_lbo.geodesics`.
"""
