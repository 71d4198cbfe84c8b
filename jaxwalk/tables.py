"""Markdown helpers shared by the case report and the studies' reports (numpy only, no jax)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


def get(d: Any, dotted: str, default: Any = None) -> Any:
    """``d["a"]["b"]`` for ``"a.b"``, or ``default`` where any level is missing or null."""
    for key in dotted.split("."):
        if not isinstance(d, Mapping) or d.get(key) is None:
            return default
        d = d[key]
    return d


def fmt(x: Any, template: str = "{:.4g}") -> str | None:
    """``template.format(x)``, e.g. ``"{:.2f} J"``; None for a missing or non-finite number."""
    if x is None or isinstance(x, bool) or not isinstance(x, (int, float, np.number)):
        return None if x is None else str(x)
    return template.format(x) if np.isfinite(x) else None


def table(
    header: Sequence[str],
    rows: Sequence[Sequence[Any]],
    align: str = "",
    *,
    drop_missing: bool = False,
) -> list[str]:
    """Markdown table lines (``align``: one ``l`` or ``r`` per column); a None cell shows as
    ``-``, and with ``drop_missing`` a row whose last cell is None is left out."""
    rule = ["---:" if a == "r" else "---" for a in (align or "l" * len(header))]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(rule) + " |"]
    for row in rows:
        if not (drop_missing and row[-1] is None):
            lines.append("| " + " | ".join("-" if v is None else str(v) for v in row) + " |")
    return lines + [""]
