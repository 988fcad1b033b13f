"""The declared number: the probability that a touchdown on a site is truly safe, given the evidence.

A site is a k x k block of cells; each cell's belief is the paper's Pr(K > kappa | its trials), the
probability that its surface is safe under the calibrated sensor model
(:mod:`landsite.experiments.sensor_fit`). A touchdown near the site's centre is safe when every cell
within the drone's footprint plus its clearance is (docs/calibration.md), and those are the site's
cells, so the union bound

    U = 1 - sum_i (1 - Pr(K_i > kappa))

is a lower bound on the probability of a safe touchdown whatever the dependence between the cells'
errors. How loose it is depends on that dependence and on how the sensor errs, which the calibration
measures: :class:`SiteModel` holds the monotone map g from U to the observed frequency of safe
touchdowns on calibration sites of that U (``mission.site_calibration``; the identity, a pure bound,
until a calibration is loaded). The declared probability is g(U), and a site is declared only when
it reaches 1 - ``mission.risk``.

>>> m = SiteModel([[0.0, 0.0], [0.5, 0.9], [0.9, 0.995], [1.0, 1.0]])
>>> [round(float(p), 4) for p in m.probability(np.array([-3.0, 0.5, 0.8]))]
[0.0, 0.9, 0.9713]
>>> round(m.needed(0.99), 4)
0.8789
"""

from __future__ import annotations

import math

import numpy as np

from landsite.errors import InputError


class SiteModel:
    """The map g from a site's union bound U to its probability of a safe touchdown.

    Parameters
    ----------
    table : sequence of (U, P) pairs
        Knots of a piecewise-linear, non-decreasing map, U increasing and at most 1, P in [0, 1];
        g holds its end values beyond the first and last knot.
    """

    def __init__(self, table) -> None:
        try:
            t = np.asarray(table, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"a site calibration is a list of [U, P] pairs, got {table!r}") from None
        if t.ndim != 2 or t.shape[1] != 2 or t.shape[0] < 2 or not np.all(np.isfinite(t)):
            raise InputError(f"a site calibration needs at least two finite [U, P] pairs, got {table!r}")
        u, p = t[:, 0], t[:, 1]
        if np.any(np.diff(u) <= 0) or u[-1] > 1.0:
            raise InputError(f"site calibration knots U must increase and be at most 1, got {u.tolist()}")
        if np.any(np.diff(p) < 0) or p.min() < 0.0 or p.max() > 1.0:
            raise InputError(f"site calibration probabilities must lie in [0, 1] and not decrease with U, "
                             f"got {p.tolist()}")
        self.u, self.p = u, p

    def probability(self, union_bound) -> np.ndarray:
        """g(U): the probability of a safe touchdown for sites of union bound ``union_bound``."""
        return np.interp(np.asarray(union_bound, dtype=np.float64), self.u, self.p)

    def needed(self, probability: float) -> float:
        """The least U whose g(U) reaches ``probability`` (inf when no U does)."""
        if not self.p[-1] >= probability:
            return math.inf
        k = int(np.argmax(self.p >= probability))
        if k == 0:
            return -math.inf
        (u0, u1), (p0, p1) = self.u[k - 1:k + 1], self.p[k - 1:k + 1]
        return float(u0 + (probability - p0) / (p1 - p0) * (u1 - u0))
