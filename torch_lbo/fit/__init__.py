"""The local polynomial fit (GMLS), the default method ``"fit"``: weights per row from its stencil.

- :mod:`.rows`: checks, boundary and interior groups, retries with larger stencils;
- :mod:`.group`: one group's fits and each row's order choice;
- :mod:`.scale`: rows the mesh does not resolve, refitted at the surface's curvature scale;
- :mod:`.referee`: coarse rows' value on the surface itself, chosen a posteriori between the fit
  and the intrinsic Delaunay row by an order-6 referee, added as one more exactness condition;
- :mod:`.reasons`: why each row fell back (``op.row_fallback``'s codes) and
  :func:`fallback_summary` (share of rows per order, rows per reason, of a built operator);
- :mod:`.parallel`: rows in chunks over forked workers;
- :mod:`._kernels`: serial numba kernels (frames, design matrices, the fits);
- :mod:`.build`: the builder that :data:`torch_lbo.METHODS` names for ``"fit"``.

The method, its order choice and its measurements: docs/local-fit.md.
"""

from .reasons import CURVATURE_SCALE, REASONS, REFEREED, fallback_summary, reason_names

__all__ = ["CURVATURE_SCALE", "REASONS", "REFEREED", "fallback_summary", "reason_names"]
