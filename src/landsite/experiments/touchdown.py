"""The touchdown error, measured: how far each touchdown fell from the ground the drone aimed at.

A drone declares a site after its last view of it, then flies over the site's centre and descends.
Where it comes down, against where that ground truly lies, is its **touchdown offset**
(``touchdown_offset_x_m``, ``touchdown_offset_y_m`` in ``results.parquet``; the evaluator's
:func:`~landsite.app.verdict.touchdown_offset`): the true touchdown point minus the true ground that
the last view before the declaration put at the commanded landing point. It holds what moves the
drone off the ground it judged: the navigation error's drift between that view and the touchdown,
the view's own attitude error (which misplaces the ground it projects), and the landing's control
error. The navigation error's common part does not enter: the drone views, back-projects and lands
in one biased frame.

:func:`spreads` gives, per strategy, the offsets' mean and standard deviation per axis and the
quantiles of their length; :func:`spread_lines` writes them as ``summary.md``'s table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The offset lengths (m) whose exceedance shares the table gives.
BEYOND_M = (0.5, 1.0, 2.0)
#: Quantiles of the offset length the table gives.
QUANTILES = (0.5, 0.9, 0.99)


@dataclass(frozen=True)
class TouchdownSpread:
    """One strategy's touchdown offsets (m).

    Attributes
    ----------
    strategy : str
    offsets : (n, 2) float
        Each judged touchdown's offset (dx, dy) m.
    """

    strategy: str
    offsets: np.ndarray

    @property
    def n(self) -> int:
        """Touchdowns measured."""
        return int(self.offsets.shape[0])

    @property
    def mean_m(self) -> np.ndarray:
        """(2,) mean offset per axis (m)."""
        return self.offsets.mean(axis=0) if self.n else np.full(2, math.nan)

    @property
    def sd_m(self) -> np.ndarray:
        """(2,) standard deviation per axis (m; n - 1 in the denominator)."""
        return self.offsets.std(axis=0, ddof=1) if self.n > 1 else np.full(2, math.nan)

    @property
    def lengths_m(self) -> np.ndarray:
        """(n,) offset lengths (m)."""
        return np.hypot(self.offsets[:, 0], self.offsets[:, 1])

    def quantile_m(self, q: float) -> float:
        """The ``q`` quantile of the offset length (m)."""
        return float(np.quantile(self.lengths_m, q)) if self.n else math.nan

    def beyond(self, r_m: float) -> float:
        """Share of the touchdowns that fell more than ``r_m`` m from the ground aimed at."""
        return float(np.mean(self.lengths_m > r_m)) if self.n else math.nan


def offsets(rows: list[dict], strategy: str) -> np.ndarray:
    """(n, 2) touchdown offsets (m) of ``strategy``'s rows that have one (judged touchdowns on a
    declared site, in a simulator that tells the truth)."""
    pts = [(r["touchdown_offset_x_m"], r["touchdown_offset_y_m"]) for r in rows
           if r["strategy"] == strategy and r.get("touchdown_offset_x_m") is not None
           and r.get("touchdown_offset_y_m") is not None]
    return np.array(pts, dtype=np.float64).reshape(-1, 2)


def spreads(rows: list[dict]) -> list[TouchdownSpread]:
    """One :class:`TouchdownSpread` per strategy with a measured touchdown, in the rows' order."""
    out = []
    for strategy in dict.fromkeys(r["strategy"] for r in rows):
        pts = offsets(rows, strategy)
        if pts.size:
            out.append(TouchdownSpread(strategy, pts))
    return out


def spread_lines(found: list[TouchdownSpread]) -> list[str]:
    """``summary.md``'s section on the touchdown offsets (none without a measured touchdown)."""
    if not found:
        return []
    qs = " | ".join(f"p{round(q * 100)} length" for q in QUANTILES)
    bs = " | ".join(f"beyond {r:g} m" for r in BEYOND_M)
    lines = ["", "## Where the touchdowns fell", "",
             "The true touchdown point against the true ground the drone aimed at, as its last view "
             "before the declaration saw it: the navigation error's drift from that view to the "
             "touchdown, the view's attitude error and the landing's control error (m).", "",
             f"| strategy | touchdowns | mean x, y | sd x, sd y | {qs} | {bs} |",
             "|---|---:|---:|---:|" + "---:|" * (len(QUANTILES) + len(BEYOND_M))]
    for s in found:
        m, sd = s.mean_m, s.sd_m
        spread = "-" if s.n < 2 else f"{sd[0]:.2f}, {sd[1]:.2f}"
        lines.append(f"| {s.strategy} | {s.n} | {m[0]:+.2f}, {m[1]:+.2f} | {spread} | "
                     + " | ".join(f"{s.quantile_m(q):.2f}" for q in QUANTILES) + " | "
                     + " | ".join(f"{s.beyond(r):.1%}" for r in BEYOND_M) + " |")
    return lines


@dataclass(frozen=True)
class TouchdownModel:
    """Where a calibration's touchdowns fall around the ground aimed at: the offsets measured on
    flown missions (:func:`measured`), or a Gaussian of ``sigma_m`` per axis (:func:`gaussian`).

    :meth:`weights` puts it on the calibration's touchdown lattice
    (:data:`~landsite.experiments.calibration_data.TOUCHDOWN_OFFSETS`): each point's share of the
    touchdowns, the lattice's square of ``TOUCHDOWN_SPACING_M`` around it; a touchdown beyond the
    lattice has no point and counts as unsafe (the weights sum to less than 1 by its share).
    """

    offsets: np.ndarray | None = None
    sigma_m: float | None = None
    source: str = ""

    def __post_init__(self) -> None:
        from landsite.errors import InputError

        if (self.offsets is None) == (self.sigma_m is None):
            raise InputError("a touchdown model is measured offsets or a Gaussian's sigma, one of the two")
        if self.offsets is not None:
            pts = np.asarray(self.offsets, dtype=np.float64)
            if pts.ndim != 2 or pts.shape[1] != 2 or not pts.shape[0] or not np.isfinite(pts).all():
                raise InputError(f"measured touchdown offsets must be a non-empty (n, 2) array of finite "
                                 f"metres, got shape {pts.shape}")
            object.__setattr__(self, "offsets", pts)
        elif not (math.isfinite(self.sigma_m) and self.sigma_m > 0):
            raise InputError(f"the touchdown error must be > 0 m, got {self.sigma_m!r}")

    def weights(self) -> np.ndarray:
        """(P,) weights of the calibration's touchdown lattice."""
        from scipy import stats

        from landsite.experiments.calibration_data import (
            TOUCHDOWN_OFFSETS,
            TOUCHDOWN_REACH_M,
            TOUCHDOWN_SIDE,
            TOUCHDOWN_SPACING_M,
        )

        side = TOUCHDOWN_SIDE
        if self.offsets is None:
            half = 0.5 * TOUCHDOWN_SPACING_M
            mass = (stats.norm.cdf((TOUCHDOWN_OFFSETS + half) / self.sigma_m)
                    - stats.norm.cdf((TOUCHDOWN_OFFSETS - half) / self.sigma_m))
            return mass[:, 0] * mass[:, 1]
        idx = np.rint((self.offsets + TOUCHDOWN_REACH_M) / TOUCHDOWN_SPACING_M).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < side), axis=1)
        flat = idx[inside, 1] * side + idx[inside, 0]  # the lattice runs x fastest
        return np.bincount(flat, minlength=side * side) / float(self.offsets.shape[0])

    def as_dict(self) -> dict:
        """Plain JSON-able fields (a calibration's provenance)."""
        if self.offsets is None:
            return {"kind": "gaussian", "sigma_m": self.sigma_m, "source": self.source}
        return {"kind": "measured", "offsets_m": np.round(self.offsets, 4).tolist(), "source": self.source}

    @classmethod
    def from_dict(cls, d: dict) -> TouchdownModel:
        """The model of :meth:`as_dict`'s data."""
        if d.get("kind") == "gaussian":
            return cls(sigma_m=float(d["sigma_m"]), source=str(d.get("source", "")))
        return cls(offsets=np.asarray(d["offsets_m"], dtype=np.float64), source=str(d.get("source", "")))

    def describe(self) -> str:
        """One line: what the model is."""
        if self.offsets is None:
            return f"Gaussian, {self.sigma_m:g} m per axis"
        sd = self.offsets.std(axis=0, ddof=1) if self.offsets.shape[0] > 1 else np.zeros(2)
        r = np.hypot(self.offsets[:, 0], self.offsets[:, 1])
        return (f"measured on {self.offsets.shape[0]} touchdowns (sd {sd[0]:.2f} m, {sd[1]:.2f} m; "
                f"p99 length {np.quantile(r, 0.99):.2f} m)" + (f": {self.source}" if self.source else ""))


def measured(rows: list[dict], strategy: str = "ours", source: str = "") -> TouchdownModel:
    """The :class:`TouchdownModel` of ``strategy``'s measured touchdown offsets in evaluation rows."""
    from landsite.errors import InputError

    pts = offsets(rows, strategy)
    if not pts.size:
        raise InputError(f"the evaluation has no measured touchdown of strategy {strategy!r} (rows with "
                         "touchdown_offset_x_m: landsite evaluate measures them)")
    return TouchdownModel(offsets=pts, source=source)
