"""The local polynomial fit (GMLS), the default method ``"fit"``: weights per row from its stencil.

- :mod:`.rows`: checks, boundary and interior groups, retries with larger stencils;
- :mod:`.group`: one group's fits and each row's order choice;
- :mod:`.scale`: rows the mesh does not resolve, refitted at the surface's curvature scale;
- :mod:`.parallel`: rows in chunks over forked workers;
- :mod:`._kernels`: serial numba kernels (frames, design matrices, the fits);
- :mod:`.build`: the builder that :data:`torch_lbo.METHODS` names for ``"fit"``.

The method, its order choice and its measurements: docs/local-fit.md.
"""
