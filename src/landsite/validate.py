"""Small argument checks shared across landsite, with errors naming the value: finite numbers and
vectors, the sensor model's rates, and the pinhole camera's field of view.

This module sits at the bottom of the package (it imports only :mod:`landsite.errors` and NumPy), so
that the configuration schema and the domain modules check their values with the same statements.
"""

from __future__ import annotations

import math

import numpy as np

from landsite.errors import GeometryError, InputError


def shown(value, limit: int = 100) -> str:
    """``repr`` of a value for a message, NumPy scalars and arrays as plain Python (``nan``, not
    ``np.float64(nan)``), cut to ``limit`` characters (a message stays one short line).

    >>> shown(np.float64("nan")), shown(np.array([1.5, 2.0])), shown("a")
    ('nan', '[1.5, 2.0]', "'a'")
    >>> shown("x" * 200, limit=12)
    "'xxxx ... x'"
    """
    if isinstance(value, np.ndarray) and value.size > limit:
        value = value.ravel()[:limit]  # never turn a large array into a list to print a few of it
    if isinstance(value, np.generic | np.ndarray):
        value = value.tolist()
    if isinstance(value, list | tuple | dict | set) and len(value) > limit:
        value = type(value)(list(value)[:limit]) if not isinstance(value, dict) else dict(
            list(value.items())[:limit])
    return clipped(repr(value), limit)


def clipped(text: str, limit: int = 120) -> str:
    """``text`` on one line (newlines as spaces), at most ``limit`` characters: a longer one keeps
    its start and its end (where a message says what to do) around ' ... '.

    >>> clipped("line one\\nline two", 14)
    'line o ... two'
    """
    text = " ".join(str(text).splitlines())
    if len(text) <= limit:
        return text
    tail = max((limit - 5) // 3, 0)
    return text[:max(limit - 5 - tail, 0)] + " ... " + text[len(text) - tail:] if tail else text[:limit]


def first_of(problems: list[str], limit: int = 3) -> str:
    """The first ``limit`` of ``problems`` joined by '; ', and how many more there are.

    >>> first_of(["a", "b", "c", "d", "e"], 2)
    'a; b; and 3 more'
    """
    head = "; ".join(problems[:limit])
    more = len(problems) - limit
    return head + (f"; and {more} more" if more > 0 else "")


def finite_number(name: str, value) -> float:
    """``value`` as a finite float, or :class:`InputError` naming ``name`` and the value.

    >>> finite_number("altitude", "12.5")
    12.5
    >>> finite_number("altitude", np.float64("nan"))
    Traceback (most recent call last):
    ...
    landsite.errors.InputError: altitude must be finite, got nan
    """
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {shown(value)}") from None
    if not math.isfinite(f):
        raise InputError(f"{name} must be finite, got {shown(value)}")
    return f


#: Largest edge of an image landsite reads or renders (px): the [camera] section's bound, and a
#: recording's.
MAX_IMAGE_PX = 8192
#: Largest seed (city, mission, calibration, training): seeds are unsigned 32-bit integers, so that
#: every one (and every seed of a range of them) fits each fixed-width column and RNG it reaches.
MAX_SEED = 2**32 - 1


def whole_number(name: str, value, lo: int, hi: int) -> int:
    """``value`` as an int in [lo, hi], or :class:`InputError` naming ``name``, the value and the range
    (a bool, a float or a string is not a whole number).

    >>> whole_number("--workers", 3, 0, 64)
    3
    >>> whole_number("--seed-start", 2**70, 0, MAX_SEED)
    Traceback (most recent call last):
    ...
    landsite.errors.InputError: --seed-start must be an integer in [0, 4294967295], got 1180591620717411303424
    """
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not lo <= value <= hi:
        raise InputError(f"{name} must be an integer in [{lo}, {hi}], got {shown(value, 60)}")
    return int(value)


_AXES = {2: "(x, y)", 3: "(x, y, z)"}


def finite_vector(name: str, value, size: int) -> np.ndarray:
    """``value`` as a finite float64 vector of ``size`` coordinates in metres, or :class:`InputError`."""
    what = f"{size} numbers {_AXES.get(size, '')} in metres".replace("  ", " ")
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be {what}, got {shown(value)}") from None
    if v.shape != (size,):
        raise InputError(f"{name} must be {what}, got shape {v.shape}: {shown(value)}")
    if not np.all(np.isfinite(v)):
        raise InputError(f"{name} must be finite, got {v.tolist()}")
    return v


def check_sensor(theta, hit, false_alarm) -> None:
    """Raise unless theta in [0, 1) and 0 <= false_alarm < hit <= 1, elementwise (NaN rejected).

    >>> check_sensor(0.3, 0.9, 0.1)
    >>> check_sensor(0.0, 0.5, 0.6)
    Traceback (most recent call last):
    ...
    landsite.errors.InputError: false_alarm must satisfy 0 <= false_alarm < hit; got false_alarm=0.6, hit=0.5
    """
    try:
        t, d, f = (np.asarray(v, dtype=np.float64) for v in (theta, hit, false_alarm))
    except (TypeError, ValueError) as exc:
        raise InputError(f"theta, hit and false_alarm must be floats; got {theta!r}, {hit!r}, "
                         f"{false_alarm!r}") from exc
    bad = ~((t >= 0) & (t < 1))
    if np.any(bad):
        raise InputError(f"theta must lie in [0, 1); got {t[bad].flat[0].item() if t.ndim else t.item()!r}")
    bad = ~((d > 0) & (d <= 1))
    if np.any(bad):
        raise InputError(f"hit must lie in (0, 1]; got {d[bad].flat[0].item() if d.ndim else d.item()!r}")
    bad = ~((f >= 0) & (f < d))
    if np.any(bad):
        fb, db = np.broadcast_arrays(f, d)
        raise InputError(
            f"false_alarm must satisfy 0 <= false_alarm < hit; got false_alarm={fb[bad].flat[0].item()!r}, "
            f"hit={db[bad].flat[0].item()!r}"
        )


def focal_from_hfov(width: int, height: int, hfov: float) -> float:
    """Focal length (px) of a square-pixel pinhole camera ``width`` x ``height`` px with a horizontal
    field of view ``hfov`` rad: fx = fy = (width / 2) / tan(hfov / 2) (``docs/conventions.md``).

    Raises :class:`GeometryError` unless hfov is in (0, pi) rad and the size positive integers.

    >>> focal_from_hfov(640, 480, math.pi / 2)
    320.00000000000006
    """
    hfov = finite_number("hfov", hfov)
    if not 0.0 < hfov < math.pi:
        raise GeometryError(f"horizontal field of view must be in (0, pi) rad, got {hfov!r}")
    if (not isinstance(width, int) or not isinstance(height, int) or isinstance(width, bool)
            or isinstance(height, bool) or width <= 0 or height <= 0):
        raise GeometryError(f"image size must be positive integers, got {width!r} x {height!r}")
    return (width / 2.0) / math.tan(hfov / 2.0)
