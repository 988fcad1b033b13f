"""The evaluator: truth at the true touchdown footprint of a finished mission (DESIGN.md, Truth).

The mission loop (``landsite.mission``) is truth-free: its record holds the outcome, the declared
site and the true touchdown point the simulator reported, and ``site_safe`` stays None. The verdict
comes from here, after the mission ended, through the simulator's evaluator-only truth access
(``touchdown_truth``, which judges the footprint with :func:`landsite.world.truth.footprint_truth`)::

    record = Mission(cfg, sim, segmenter, seed=seed).run()
    record = with_verdict(record, evaluate_touchdown(sim, record))

:func:`with_verdict` writes ``site_safe`` and the failed tests into a copy of the record, which the
CLI then writes to ``mission.json`` once.
"""

from __future__ import annotations

from dataclasses import dataclass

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
    """

    site_safe: bool | None
    failed: tuple[str, ...] = ()
    surface_label: int | None = None

    def as_dict(self) -> dict:
        """Plain JSON-able fields."""
        return {"site_safe": self.site_safe, "failed": list(self.failed), "surface_label": self.surface_label}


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
    return TouchdownVerdict(bool(truth.safe), tuple(truth.failed), int(truth.majority_label))


def with_verdict(record: dict, verdict: TouchdownVerdict | None) -> dict:
    """A copy of ``record`` with the verdict: ``site_safe``, and ``failed`` / ``surface_label`` in
    ``touchdown``."""
    out = dict(record)
    if verdict is None:
        if record.get("touchdown") is not None:
            raise InputError("the record has a touchdown but no verdict was given")
        out["site_safe"] = None
        return out
    if record.get("touchdown") is None:
        raise InputError("a verdict was given for a record without a touchdown")
    out["site_safe"] = verdict.site_safe
    out["touchdown"] = {**record["touchdown"], "site_safe": verdict.site_safe, "failed": list(verdict.failed),
                        "surface_label": verdict.surface_label}
    return out
