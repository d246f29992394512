"""The paper's heat-kernel operator, eq. (14) of Li, Xu & Zhang (CAGD 2015), and its variants.

- :mod:`.kernel`: the heat kernel exp(-d^2 / 4t) / (4 pi t^2) and the row closure (one home);
- :mod:`.parameters`: the kernel time laws of Section 5 (presets), eq. (22)'s radius, the
  method rules (half t for the moment-corrected operators);
- :mod:`.moments`: the moment correction (exact on monomials of degree 1-2 or 1-4);
- :mod:`.assembly`: eq. (14), its symmetric variant L = M^-1 W and the corrected weights from
  truncated geodesic balls;
- :mod:`.build`: the builder that :data:`torch_lbo.METHODS` names for ``"eq14*"``.
"""
