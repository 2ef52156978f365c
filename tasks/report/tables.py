"""Numbers in the report's tables: one precision per quantity.

Paper C's Table 4 prints each quantity with one number of decimals for every cycle. Formatting each cell to
four significant digits on its own printed "31" beside "29.77" (issue 36). :func:`one_precision_per_column`
gives every value of a quantity the decimals that show its largest magnitude to ``digits`` significant digits:
31.0 and 29.77 print as 31.00 and 29.77.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any


def decimals_for(values: Sequence[float], digits: int = 4) -> int:
    """Decimals that show the largest |value| to ``digits`` significant digits (0 for 1000 and up)."""
    finite = [abs(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]
    top = max(finite, default=0.0)
    if top == 0.0:
        return digits - 1
    return max(0, digits - 1 - math.floor(math.log10(top)))


def one_precision_per_column(rows: Sequence[dict[str, Any]], keys: Sequence[str],
                             digits: int = 4) -> list[dict[str, Any]]:
    """``rows`` with the float values of each key in ``keys`` as text, all with that key's decimals
    (:func:`decimals_for`); other values (text, None, whole numbers of integer columns) as they are."""
    out = [dict(r) for r in rows]
    for k in keys:
        vals = [r.get(k) for r in rows]
        if not any(isinstance(v, float) for v in vals):
            continue
        nd = decimals_for([v for v in vals if v is not None], digits)
        for r, v in zip(out, vals):
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                r[k] = f"{v:.{nd}f}"
    return out


__all__ = ["decimals_for", "one_precision_per_column"]
