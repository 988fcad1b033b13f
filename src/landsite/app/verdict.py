"""The evaluator: truth at the true touchdown footprint, and on the declared site (docs/evaluation.md).

Every strategy's flight computer is truth-free (the omniscient floor aside): its record holds the
outcome, the declared site and the true touchdown point the simulator reported, and the verdicts
stay None. They come from here, after the mission ended, through the simulator's evaluator-only
truth access::

    record = Mission(cfg, sim, segmenter, seed=seed).run()
    record = judge(sim, record)

Two verdicts, kept apart:

* **the touchdown** (``site_safe``, and ``failed`` / ``surface_label`` in ``touchdown``): the true
  footprint where the drone came down, judged by :func:`landsite.world.truth.footprint_truth`
  (``touchdown_truth``). A mission is counted unsafe when this is unsafe.
* **the decision** (``site_cells_safe``, ``site_cells_safe_touchdown``, ``site_truly_safe``,
  ``site_cells_failed``): how many of the declared site's k x k cells were truly safe
  (:func:`landsite.world.truth.cells_safe`, ``cells_truth``) when the site was declared, and when
  the drone touched down, and how many failed each truth test when it was declared. A declared
  site that was not wholly safe when it was declared is a false accept of the decision, even when
  the touchdown itself was lucky.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from landsite.errors import InputError


@dataclass(frozen=True)
class TouchdownVerdict:
    """Truth at the true touchdown footprint.

    Attributes
    ----------
    site_safe : bool or None
        Every truth test passed (None: the simulator cannot judge).
    failed : tuple of str
        The failed tests ("inside", "landable", "no_transient", "flat", "clear", or "collision" when
        the landing approach hit the world).
    surface_label : int or None
        Majority true label under the footprint.
    hazards : tuple of str
        The transient hazards on the footprint ("vehicle", "street_furniture", "person").
    offset_m : (dx, dy) float or None
        The true touchdown point minus the true ground the drone aimed at, as its last view before
        the site was declared saw it (m; the navigation error's drift from that view to the
        touchdown, the view's attitude error, the landing's control error). None without a declared
        site or where the simulator cannot tell.
    """

    site_safe: bool | None
    failed: tuple[str, ...] = ()
    surface_label: int | None = None
    hazards: tuple[str, ...] = ()
    offset_m: tuple[float, float] | None = None

    def as_dict(self) -> dict:
        """Plain JSON-able fields."""
        return {"site_safe": self.site_safe, "failed": list(self.failed), "surface_label": self.surface_label,
                "hazards": list(self.hazards),
                "offset_m": None if self.offset_m is None else [round(float(v), 4) for v in self.offset_m]}


@dataclass(frozen=True)
class SiteVerdict:
    """Truth of the declared site's cells.

    Attributes
    ----------
    cells : int
        Cells of the site (k x k), or 1 for a planner's own patch, judged whole.
    safe_at_declaration : int
        Of them, truly safe when the site was declared.
    safe_at_touchdown : int or None
        Truly safe when the drone touched down (None: it did not touch down there).
    failed : dict of str -> int
        When the site was declared, how many of its cells failed each truth test ("inside",
        "landable", "no_transient", "flat", "clear"; only the tests some cell failed).
    hazards : dict of str -> int
        When the site was declared, on how many of its cells each transient hazard lay ("vehicle",
        "street_furniture", "person"; only those on some cell).
    """

    cells: int
    safe_at_declaration: int
    safe_at_touchdown: int | None
    failed: dict = field(default_factory=dict)
    hazards: dict = field(default_factory=dict)

    @property
    def truly_safe(self) -> bool:
        """Every cell of the site was truly safe when it was declared."""
        return self.safe_at_declaration == self.cells


def evaluate_touchdown(sim, record: dict) -> TouchdownVerdict | None:
    """The verdict on a mission's touchdown, or None when the drone never touched down.

    Parameters
    ----------
    sim : Simulator
        The simulator the mission flew (its ``touchdown_truth`` is the truth access).
    record : dict
        The mission record (``Mission.record()`` or a loaded ``mission.json``): its ``touchdown``
        entry (``true``: the touchdown point (x, y, z) m, ``collision``) is judged.
    """
    if not isinstance(record, dict):
        raise InputError(f"record must be a mission record (dict), got {type(record).__name__}")
    td = record.get("touchdown")
    if td is None:
        return None
    if td.get("collision"):
        return TouchdownVerdict(False, ("collision",), None)
    point = td.get("true")
    if point is None or len(point) != 3:
        raise InputError(f"the record's touchdown has no true touchdown point (x, y, z): {td!r}")
    truth = sim.touchdown_truth(tuple(float(v) for v in point))
    if truth is None:
        return TouchdownVerdict(None)
    return TouchdownVerdict(bool(truth.safe), tuple(truth.failed), int(truth.majority_label),
                            tuple(truth.hazards), touchdown_offset(sim, record))


def touchdown_offset(sim, record: dict) -> tuple[float, float] | None:
    """(dx, dy) m: the record's true touchdown point minus the true ground its commanded landing
    point lay on as the drone's last view before the site's ``declared_time_s`` saw it
    (``sim.seen_ground``); None without a declared site or where the simulator cannot tell."""
    site, td = record.get("site"), record["touchdown"]
    if site is None or site.get("declared_time_s") is None:
        return None
    aim = [float(v) for v in td["commanded"]]
    seen = sim.seen_ground(aim[0], aim[1], float(site["declared_time_s"]))
    if seen is None:
        return None
    return float(td["true"][0]) - seen[0], float(td["true"][1]) - seen[1]


def evaluate_site(sim, record: dict) -> SiteVerdict | None:
    """The verdict on the declared site, or None without a declared site (or a simulator that
    cannot judge).

    The site is judged as what its planner declared, at its ``declared_time_s`` and, if the drone
    touched down, at the touchdown's ``time_s``: its ``cells`` ([i, j] of the belief grid: the
    descent's k x k site), or, for a site with a ``patch_half_m``, the square patch of that
    half-size centred on its ``x``, ``y`` (PX4's planner declares its own landing mask, not grid
    cells), judged whole as one unit.
    """
    if not isinstance(record, dict):
        raise InputError(f"record must be a mission record (dict), got {type(record).__name__}")
    site = record.get("site")
    if site is None:
        return None
    try:
        ij = np.asarray(site["cells"], dtype=np.int64).reshape(-1, 2)
        t_declared = float(site["declared_time_s"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"the record's site has no cells and declaration time: {exc!r}") from None
    if ij.size == 0:
        raise InputError("the record's declared site has no cells")
    flat = ij[:, 0] * sim.grid.cols + ij[:, 1]
    if site.get("patch_half_m") is not None:
        centre, half = (float(site["x"]), float(site["y"])), float(site["patch_half_m"])

        def judged(t: float, tests: bool = False):
            return sim.square_truth(*centre, half, t, tests=tests)
    else:
        def judged(t: float, tests: bool = False):
            return sim.cells_truth(flat, t, tests=tests)
    tests = judged(t_declared, tests=True)
    if tests is None:
        return None
    passed = {name: np.asarray(v, dtype=bool) for name, v in tests.items() if name != "hazards"}
    at_declaration = np.logical_and.reduce(list(passed.values()))
    failed = {name: int(np.count_nonzero(~v)) for name, v in passed.items()}
    hazards = dict(Counter(name for names in tests["hazards"] for name in names))
    td = record.get("touchdown")
    at_touchdown = None
    if td is not None and not td.get("collision") and td.get("time_s") is not None:
        at_touchdown = int(np.count_nonzero(judged(float(td["time_s"]))))
    return SiteVerdict(int(at_declaration.size), int(np.count_nonzero(at_declaration)), at_touchdown,
                       {name: n for name, n in failed.items() if n}, hazards)


def with_verdict(record: dict, verdict: TouchdownVerdict | None, site: SiteVerdict | None = None) -> dict:
    """A copy of ``record`` with the verdicts: ``site_safe`` (touchdown), and ``failed`` /
    ``surface_label`` in ``touchdown``; ``site_cells_safe``, ``site_cells_safe_touchdown`` and
    ``site_truly_safe`` (the declared site; None without one)."""
    out = dict(record)
    if verdict is None:
        if record.get("touchdown") is not None:
            raise InputError("the record has a touchdown but no verdict was given")
        out["site_safe"] = None
    else:
        if record.get("touchdown") is None:
            raise InputError("a verdict was given for a record without a touchdown")
        out["site_safe"] = verdict.site_safe
        out["touchdown"] = {**record["touchdown"], **verdict.as_dict()}
    if site is not None and record.get("site") is None:
        raise InputError("a site verdict was given for a record without a declared site")
    out["site_cells_safe"] = None if site is None else site.safe_at_declaration
    out["site_cells_safe_touchdown"] = None if site is None else site.safe_at_touchdown
    out["site_truly_safe"] = None if site is None else site.truly_safe
    out["site_cells_failed"] = None if site is None else dict(site.failed)
    out["site_hazards"] = None if site is None else dict(site.hazards)
    return out


def judge(sim, record: dict) -> dict:
    """``record`` with both verdicts (:func:`evaluate_touchdown`, :func:`evaluate_site`) from ``sim``."""
    return with_verdict(record, evaluate_touchdown(sim, record), evaluate_site(sim, record))
