"""Numbers for people: quantities with their unit and a prefix that fits, never an exponent.

    >>> quantity(13730.0, "J"), quantity(318.05, "m"), quantity(1204.0, "m")
    ('13.7 kJ', '318 m', '1.2 km')
    >>> quantity(56.68, "s"), quantity(754.0, "s"), quantity(4000.0, "s")
    ('56.7 s', '12 min 34 s', '1 h 07 min')
    >>> number(0.00012345), number(2.5), number(1234567.0), probability(0.991234), quantity(None, "m")
    ('0.000123', '2.5', '1,234,567', '0.9912', '—')
"""

from __future__ import annotations

import math

#: What a missing value (None, NaN) reads as.
MISSING = "—"
#: SI prefixes by power of 1000, for the units that take them here.
_PREFIXES = {0: "", 1: "k", 2: "M", 3: "G"}


def number(value: float, digits: int = 3) -> str:
    """``value`` to ``digits`` significant digits in plain decimals (thousands grouped from 1e4 on,
    trailing zeros dropped); integers as they are."""
    v = float(value)
    if not math.isfinite(v):
        return MISSING
    if v == int(v) and abs(v) < 1e15:
        return f"{int(v):,}" if abs(v) >= 1e4 else str(int(v))
    decimals = max(0, digits - 1 - math.floor(math.log10(abs(v))))
    text = f"{v:,.{decimals}f}" if abs(v) >= 1e4 else f"{v:.{decimals}f}"
    return text.rstrip("0").rstrip(".") if "." in text else text


def probability(value: float | None) -> str:
    """A probability (or the union bound, which may be negative) to four decimals."""
    return MISSING if value is None or not math.isfinite(float(value)) else f"{float(value):.4f}"


def quantity(value: float | None, unit: str) -> str:
    """``value`` in ``unit`` for people: J and m with the prefix that fits (13.7 kJ, 1.2 km), seconds as
    s under 100 s, then minutes and seconds, then hours and minutes; other units after the number."""
    if value is None or not math.isfinite(float(value)):
        return MISSING
    v = float(value)
    if unit == "s":
        if abs(v) < 100:
            return f"{number(v)} s"
        s = round(abs(v))
        sign = "-" if v < 0 else ""
        if s < 3600:
            return f"{sign}{s // 60} min {s % 60} s"
        minutes = round(abs(v) / 60)
        return f"{sign}{minutes // 60} h {minutes % 60:02d} min"
    if unit in ("J", "m"):
        power = 0 if v == 0 else min(max(math.floor(math.log10(abs(v)) / 3), 0), 1 if unit == "m" else 3)
        return f"{number(v / 1000 ** power)} {_PREFIXES[power]}{unit}"
    return f"{number(v)} {unit}".rstrip()
