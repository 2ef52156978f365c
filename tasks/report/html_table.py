"""The report's HTML table helpers (one module, imported by the report's sections and its page)."""

from __future__ import annotations

import html
from collections.abc import Sequence
from typing import Any

import numpy as np


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "✔" if v else "✘"
    if isinstance(v, float):
        if not np.isfinite(v):
            return "–"
        if v != 0 and (abs(v) < 1e-3 or abs(v) >= 1e5):
            return f"{v:.3e}"
        return f"{v:.4g}"
    return html.escape("" if v is None else str(v))


def _html_table(rows: Sequence[dict[str, Any]], cols: Sequence[str], headers: Sequence[str] | None = None,
                cls_key: str | None = None, wrap_cols: Sequence[str] = ()) -> str:
    headers = headers or cols
    wide = " class='wide'" if len(cols) > 14 else ""
    out = [f"<table{wide}><thead><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in headers) + "</tr></thead><tbody>"]
    for r in rows:
        cls = f' class="{html.escape(str(r.get(cls_key)))}"' if cls_key and r.get(cls_key) is not None else ""
        out.append(f"<tr{cls}>" + "".join(f"<td class='wrap'>{_fmt(r.get(c))}</td>" if c in wrap_cols
                                          else f"<td>{_fmt(r.get(c))}</td>" for c in cols) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _wrap(table_html: str) -> str:
    """A table in its own horizontally scrolling box (the page never grows wider than the screen)."""
    return f'<div class="tw">{table_html}</div>'
