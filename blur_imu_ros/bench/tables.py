"""Markdown tables and number formatting of the benchmark results."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

DASH = "–"


def markdown_table(headers: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """A GitHub-flavoured markdown table; cells are str()-ed."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def axes(values: Sequence[float] | np.ndarray | None, digits: int = 3) -> str:
    """'x / y / z' of a 3-vector, or a dash when there is none."""
    if values is None:
        return DASH
    return " / ".join(number(v, digits) for v in values)


def number(value: float | None, digits: int = 1, unit: str = "") -> str:
    """A number with ``digits`` decimals (and a unit); values too small for them in e-notation; a dash for
    None/NaN."""
    if value is None or not np.isfinite(value):
        return DASH
    if value != 0 and abs(value) < 0.5 * 10.0**-digits:
        return f"{value:.1e}{unit}"
    return f"{value:.{digits}f}{unit}"


def percent(value: float | None, digits: int = 1) -> str:
    return DASH if value is None or not np.isfinite(value) else f"{100 * value:.{digits}f} %"


def percentile_ms(seconds: Sequence[float], q: float) -> float:
    """The q-th percentile of durations in s, in ms (NaN when empty)."""
    return float(np.percentile(np.asarray(seconds) * 1e3, q)) if len(seconds) else float("nan")
