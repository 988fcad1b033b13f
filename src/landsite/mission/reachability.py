"""Can a site be declared, and only with evidence? (docs/calibration.md, the decision rule)

A site is declared when its declared probability -- P(touchdown footprint safe) or P(site clear), as
``mission.declare_on`` says: g(U) of the union bound U = 1 - sum_i (1 - e_i) over its k x k cells,
e_i = Pr(K_i > kappa), for that number's calibrated map
(:class:`landsite.belief.decision.SiteModel`) -- reaches 1 - ``mission.risk``. With one trial per
cell per level, a cell's exceedance is at best that of a success at every level a mission flies --
from the survey level its start altitude reaches (:func:`landsite.mission.plan.survey_level`) down
to the confirm level -- so the best site any label can give is k x k such cells.
:func:`check_reachability` tabulates, per label, the prior exceedance and the best one those
successes reach (with the configured belief model and the label's sensor rates), and the site
probabilities they make; it refuses a risk that no label can meet (the mission could never land) or
one that a prior alone already meets (the observations would not matter).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from landsite.errors import ConfigError
from landsite.labels import LABELS


@dataclass(frozen=True)
class ReachRow:
    """One label: prior (alpha, beta), prior and best exceedance, the declared site probabilities they
    give, and the best of each of the two numbers."""

    label: str
    alpha: float
    beta: float
    prior_exceedance: float
    best_exceedance: float
    prior_site_probability: float
    best_site_probability: float
    transient: bool
    best_footprint_probability: float
    best_clear_probability: float | None


@dataclass(frozen=True)
class Reachability:
    """The reachability table of a configuration (see the module docstring)."""

    rows: tuple[ReachRow, ...]
    kappa: float
    risk: float
    k: int
    levels: int
    belief: str
    declared: str = "P(touchdown footprint safe)"

    @property
    def best(self) -> ReachRow:
        """The label whose best site is the most probable (transient labels excluded)."""
        return max((r for r in self.rows if not r.transient), key=lambda r: r.best_site_probability)

    @property
    def prior_best(self) -> ReachRow:
        """The label whose prior alone gives the most probable site (transient labels excluded)."""
        return max((r for r in self.rows if not r.transient), key=lambda r: r.prior_site_probability)

    def problems(self) -> list[str]:
        """Why the risk is refused (empty when it is fine)."""
        out = []
        b, p = self.best, self.prior_best
        need = 1.0 - self.risk
        if b.best_site_probability < need:
            out.append(
                f"mission.risk = {self.risk:g} cannot be met: the best site, {self.k} x {self.k} {b.label} "
                f"cells after {self.levels} successes ({self.belief} belief), has {self.declared} "
                f"{b.best_site_probability:.4f} < {need:g}; raise risk, add levels, or calibrate the "
                "sensor and site model (landsite calibrate)")
        if p.prior_site_probability >= need:
            out.append(
                f"mission.risk = {self.risk:g} is met by a prior alone: {self.k} x {self.k} {p.label} "
                f"cells have {self.declared} {p.prior_site_probability:.4f} before any observation; "
                "lower risk")
        return out

    def format(self) -> str:
        """The table as aligned text, with the verdict."""
        head = (f"site reachability: kappa {self.kappa:g}, {self.levels} levels, {self.belief} belief, "
                f"sites of {self.k} x {self.k} cells, declared when {self.declared} >= {1 - self.risk:g}")
        legend = ("  P(touchdown footprint safe): the drone's footprint where it touches down is truly safe; "
                  "P(site clear): every cell of the site is truly safe when it touches down (-: not "
                  "measured); site prior and site best: the declared one, foot best and clear best: each "
                  "at best")
        lines = [head, legend, f"  {'label':<17} {'alpha':>6} {'beta':>6} {'Pr prior':>9} {'Pr best':>9} "
                               f"{'site prior':>11} {'site best':>10} {'foot best':>10} {'clear best':>10}"]
        for r in self.rows:
            clear = "-" if r.best_clear_probability is None else f"{r.best_clear_probability:.4f}"
            note = "  (transient: never in a prior map)" if r.transient else (
                "  can be declared" if r.best_site_probability >= 1 - self.risk else "")
            lines.append(f"  {r.label:<17} {r.alpha:>6g} {r.beta:>6g} {r.prior_exceedance:>9.4f} "
                         f"{r.best_exceedance:>9.4f} {r.prior_site_probability:>11.4f} "
                         f"{r.best_site_probability:>10.4f} {r.best_footprint_probability:>10.4f} "
                         f"{clear:>10}{note}")
        probs = self.problems()
        lines.append("  verdict: " + ("OK" if not probs else "REFUSED: " + "; ".join(probs)))
        return "\n".join(lines)

    def as_dict(self) -> dict:
        """Plain JSON-able data."""
        return {"kappa": self.kappa, "risk": self.risk, "k": self.k, "levels": self.levels,
                "belief": self.belief, "declared": self.declared, "problems": self.problems(),
                "labels": [r.__dict__.copy() for r in self.rows]}


def reachability(cfg, prior_table: Mapping[str, tuple[float, float]]) -> Reachability:
    """The reachability table of ``cfg`` (a :class:`~landsite.config.Config`) with ``prior_table``."""
    from landsite.belief import posterior
    from landsite.belief.decision import SiteModel
    from landsite.levels import levels_of
    from landsite.mission.geometry import site_cells
    from landsite.mission.plan import DECLARED_NAMES, survey_level

    m = cfg.mission
    levels = levels_of(cfg)
    levels = levels[survey_level([lv.altitude for lv in levels], cfg.flight.start_altitude,
                                 cfg.sensing.level_tolerance):]
    n = len(levels)
    k = site_cells(cfg.flight.drone_radius, m.clearance_margin, cfg.grid.cell_size)
    footprint_knots, clear_knots = m.site_maps(k)
    footprint = SiteModel(footprint_knots)
    clear = None if clear_knots is None else SiteModel(clear_knots)
    g = footprint if m.declare_on == "footprint" else clear
    rows = []
    for lab in LABELS:
        if lab.name not in prior_table:
            raise ConfigError(f"the prior table has no row for label {lab.name!r}")
        a, b = (float(v) for v in prior_table[lab.name])
        rates = [lv.rates_of(lab.name) for lv in levels]
        e0 = float(posterior(a, b, []).exceedance(m.kappa))
        e_best = float(posterior(a, b, [1] * n, [r.theta for r in rates], [r.hit for r in rates],
                                 [r.false_alarm for r in rates]).exceedance(m.kappa))
        u0, u_best = 1.0 - k * k * (1.0 - e0), 1.0 - k * k * (1.0 - e_best)
        rows.append(ReachRow(lab.name, a, b, e0, e_best, float(g.probability(u0)),
                             float(g.probability(u_best)), bool(lab.transient),
                             float(footprint.probability(u_best)),
                             None if clear is None else float(clear.probability(u_best))))
    return Reachability(tuple(rows), m.kappa, m.risk, k, n, m.belief, DECLARED_NAMES[m.declare_on])


def check_reachability(cfg, prior_table: Mapping[str, tuple[float, float]] | None = None) -> Reachability:
    """The reachability table; :class:`ConfigError` if the risk cannot be met or is met by a prior alone.

    ``prior_table`` defaults to the configuration's (``landsite.prior`` defaults overlaid by
    ``[prior.table]``).
    """
    if prior_table is None:
        from landsite.prior import prior_table as full_table

        prior_table = full_table(cfg.prior.table)
    table = reachability(cfg, prior_table)
    probs = table.problems()
    if probs:
        raise ConfigError("; ".join(probs) + "\n" + table.format())
    return table
