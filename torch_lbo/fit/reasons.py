"""Why each local-fit row ended at its order: the registry of ``row_fallback`` codes and a summary.

Every row of the fit records one int8 code beside its ``row_order`` (``op.row_fallback``): the
reason in the low bits (:data:`REASONS`, code -> name -> meaning) and the flag
:data:`CURVATURE_SCALE` (64) where the row was refitted at the surface's curvature scale
(:mod:`torch_lbo.fit.scale`; the low bits then say why its k-nearest fit ended at order 2, and its
order is m or 2 as resolved at that scale), and the flag :data:`REFEREED` (32) where a coarse row
took the intrinsic row's value on the surface's own height (:mod:`torch_lbo.fit.referee`; its
order and reason are unchanged). A row retried on more neighbours keeps the code of the
fit that was used. :func:`fallback_summary` counts them for a built operator. The tests behind each
reason: docs/local-fit.md, "The method, step by step".
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

__all__ = ["CURVATURE_SCALE", "REASONS", "REFEREED", "Reason", "fallback_summary", "reason_names"]


class Reason(NamedTuple):
    code: int
    name: str
    meaning: str


#: the reasons, by code (``row_fallback & 31``)
REASONS = (
    Reason(0, "none", "kept the requested order m (the boundary order on boundary rows)"),
    Reason(1, "unstable", "order-m weights not finite, or their stability constant above the bound"),
    Reason(2, "inconsistent", "order m disagrees with order 2 (the consistency test, orders_agree)"),
    Reason(3, "unresolved", "order m fits the height no better than order 2 (the resolution test)"),
    Reason(4, "curvature", "order 2 rejected by the curvature bound (eps2 |L2 x| > max_curvature): positive fallback"),
    Reason(5, "order2_unstable", "order-2 weights not finite or not stable: positive fallback"),
    Reason(6, "lonely", "no neighbour, or a stencil of zero extent: a zero row"),
)
NONE, UNSTABLE, INCONSISTENT, UNRESOLVED, CURVATURE, ORDER2_UNSTABLE, LONELY = (r.code for r in REASONS)

#: flag bit: the row was refitted at the curvature scale (its weights are that fit's)
CURVATURE_SCALE = 64

#: flag bit: the referee gave the row the intrinsic row's value on the surface (:mod:`torch_lbo.fit.referee`)
REFEREED = 32

#: the reason's bits of a code (``code & REASON_MASK``), without the flags
REASON_MASK = REFEREED - 1


def reason_names(codes: Any) -> list[str]:
    """The name of each code (``"unresolved+curvature_scale"``, ``"none+refereed"`` where a flag is set)."""
    names = {r.code: r.name for r in REASONS}
    out = []
    for c in np.asarray(codes, dtype=np.int64).ravel().tolist():
        name = names.get(c & REASON_MASK, f"code {c & REASON_MASK}")
        out.append(name + ("+curvature_scale" if c & CURVATURE_SCALE else "") + ("+refereed" if c & REFEREED else ""))
    return out


def _numpy(x: Any) -> np.ndarray:
    return np.asarray(x.detach().cpu() if hasattr(x, "detach") else x)


def fallback_summary(op: Any) -> dict[str, Any]:
    """Share of rows at each order and rows per fallback reason of a built local-fit operator.

    Parameters
    ----------
    op : a :class:`torch_lbo.LocalizedLBO` of method ``"fit"`` (anything with ``row_order`` and
        ``row_fallback``), or a pair ``(row_order, row_fallback)`` of (R,) arrays

    Returns
    -------
    dict with ``rows`` (R), ``order`` ({order: share of rows}, ascending), ``reason`` ({name: rows},
    every name of :data:`REASONS`, in code order) and ``curvature_scale`` (rows refitted at the
    curvature scale, also counted under their reason) and ``refereed`` (rows the referee changed,
    :mod:`torch_lbo.fit.referee`)

    Raises
    ------
    ValueError where ``op`` has no ``row_fallback`` (another method, or a file saved before it)
    """
    if isinstance(op, tuple):
        order, codes = op
    else:
        order, codes = getattr(op, "row_order", None), getattr(op, "row_fallback", None)
    if order is None or codes is None:
        raise ValueError(
            "the operator has no `row_fallback`: only method='fit' records it, and files saved before "
            "it have none (rebuild the operator)"
        )
    order, codes = _numpy(order).astype(np.int64), _numpy(codes).astype(np.int64)
    n = len(order)
    values, counts = np.unique(order, return_counts=True)
    reason = codes & REASON_MASK
    return {
        "rows": n,
        "order": {int(o): float(c) / max(n, 1) for o, c in zip(values, counts, strict=True)},
        "reason": {r.name: int((reason == r.code).sum()) for r in REASONS},
        "curvature_scale": int(((codes & CURVATURE_SCALE) != 0).sum()),
        "refereed": int(((codes & REFEREED) != 0).sum()),
    }
