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
