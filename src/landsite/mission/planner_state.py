"""The planner's saved state: what a resumed mission needs to go on deciding as it would have.

:func:`planner_state` turns a :class:`~landsite.mission.planner.MissionPlanner` into JSON-able
metadata (state, survey level, search ring, batch records, site log, transitions, totals, the batch
being flown) and arrays (the deepest level skipped, rejected sites, every batch's reasons, the
batch's required and left-out cells); :func:`restore_planner` rebuilds it from them for the same
spec, over the restored evidence, and refuses any value that means nothing for that spec (a level
it does not have, a site off the grid), so that a saved state edited with its digests recomputed is
an error rather than a different mission. What the evidence says (exceedance, outlook, the levels
tried) is the evidence store's, saved as its ledger; the obstacle map is saved apart (its raised
cells, :meth:`~landsite.mission.obstacles.ObstacleMap.raised`).
"""

from __future__ import annotations

import math

import numpy as np

from landsite.errors import InputError
from landsite.mission.plan import Capture, PlannerSpec, Site
from landsite.mission.planner import Batch, MissionPlanner
from landsite.mission.states import Reason, State
from landsite.sensing.evidence import EvidenceView


def planner_state(p: MissionPlanner) -> tuple[dict, dict[str, np.ndarray]]:
    """The planner's whole state: JSON-able metadata and arrays (for an atomic save)."""
    b = p.batch
    meta = {
        "state": p.state.value, "started": p.started, "survey": p.survey, "radius": p.radius,
        "ring": p.ring, "records": p.records, "site_log": p.site_log,
        "site": None if p.site is None else p.site.as_dict(), "log": p.log,
        "time_s": p.time_s, "energy_j": p.energy_j, "distance_m": p.distance_m,
        "batch": None if b is None else {
            "level": b.level, "kind": b.kind, "cursor": b.cursor,
            "captures": [c.as_dict() for c in b.captures],
            "site": None if b.site is None else b.site.as_dict()},
    }
    cells = [r[0] for r in p.reasons]
    arrays = {
        "skipped": p.skipped.copy(), "rejected": p.rejected.copy(),
        "reason_batch": np.concatenate([np.full(c.size, n, np.int32) for n, c in enumerate(cells)])
        if cells else np.zeros(0, np.int32),
        "reason_cells": np.concatenate(cells) if cells else np.zeros(0, np.int32),
        "reason_codes": np.concatenate([r[1] for r in p.reasons]) if cells else np.zeros(0, np.int8),
        "batch_required": np.zeros(0, np.int64) if b is None else b.required.astype(np.int64),
    }
    for name in ("budget_cut", "no_viewpoint", "low_gain"):
        arrays[f"batch_{name}"] = (b.left_out[name] if b is not None and b.left_out
                                   else np.zeros((0, 0), bool))
    return meta, arrays


def restore_planner(spec: PlannerSpec, meta: dict, arrays: dict[str, np.ndarray],
                    evidence: EvidenceView) -> MissionPlanner:
    """Rebuild a planner saved by :func:`planner_state` (same spec) over ``evidence`` (the restored
    store's view); :class:`InputError` names what in a saved state is missing, of the wrong shape,
    or means nothing for ``spec``."""
    p = MissionPlanner(spec, evidence)
    g = spec.grid
    try:
        p.state = State(meta["state"])
        p.started = bool(meta["started"])
        p.survey, p.radius, p.ring = int(meta["survey"]), float(meta["radius"]), int(meta["ring"])
        p.records, p.site_log, p.log = list(meta["records"]), list(meta["site_log"]), list(meta["log"])
        p.site = None if meta["site"] is None else Site(**meta["site"])
        p.time_s, p.energy_j, p.distance_m = (float(meta[k])
                                              for k in ("time_s", "energy_j", "distance_m"))
        for name, dt, shape in (("skipped", np.int8, g.shape), ("rejected", bool, p.rejected.shape)):
            a = np.asarray(arrays[name])
            if a.shape != shape or a.dtype != dt:
                raise InputError(f"saved planner array {name!r} has {a.dtype} {a.shape}, expected "
                                 f"{np.dtype(dt)} {shape}")
        p.skipped, p.rejected = arrays["skipped"].copy(), arrays["rejected"].copy()
        rb, rc, rd = (np.asarray(arrays[k]) for k in ("reason_batch", "reason_cells", "reason_codes"))
        if not (rb.shape == rc.shape == rd.shape) or (rb.size and (rb.max() >= len(p.records) or
                                                                    rc.min() < 0 or rc.max() >= g.size)):
            raise InputError("saved planner reasons are inconsistent with its batches and grid")
        p.reasons = [(rc[rb == n].astype(np.int32), rd[rb == n].astype(np.int8))
                     for n in range(int(rb.max()) + 1 if rb.size else 0)]
        b = meta["batch"]
        if b is not None:
            left = {name: np.asarray(arrays[f"batch_{name}"], dtype=bool)
                    for name in ("budget_cut", "no_viewpoint", "low_gain")}
            p.batch = Batch(int(b["level"]), str(b["kind"]), [Capture(**c) for c in b["captures"]],
                            int(b["cursor"]), None if b["site"] is None else Site(**b["site"]),
                            np.asarray(arrays["batch_required"], dtype=np.int64),
                            left if left["budget_cut"].shape == g.shape else {})
        _check_restored(p)
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"saved planner state is incomplete or corrupt: {exc!r}") from None
    return p


def _check_restored(p: MissionPlanner) -> None:
    """Raise :class:`InputError` unless a restored planner's values mean something for its spec:
    levels within the spec's, times and distances finite and >= 0, sites and captures inside the
    grid, reasons of :class:`Reason` (a saved state whose digest was recomputed after an edit is
    refused here)."""
    s, g = p.spec, p.spec.grid
    n = len(s.levels)

    def bad(what: str) -> None:
        raise InputError(f"saved planner state: {what}")

    arr = p.skipped
    if arr.size and not (int(arr.min()) >= -1 and int(arr.max()) < n):
        bad(f"'skipped' holds level {int(arr.max() if arr.max() >= n else arr.min())}, the spec has "
            f"levels 0..{n - 1} (-1: none)")
    if not 0 <= p.survey < n or p.ring < 0:
        bad(f"survey level {p.survey} or ring {p.ring} outside the spec's {n} levels")
    for name, v in (("radius", p.radius), ("time_s", p.time_s), ("energy_j", p.energy_j),
                    ("distance_m", p.distance_m)):
        if not (math.isfinite(v) and v >= 0):
            bad(f"{name!r} is {v!r}, not a finite number >= 0")
    codes = {int(r) for r in Reason}
    for _, reason in p.reasons:
        if reason.size and not set(np.unique(reason).tolist()) <= codes:
            bad("a reason code is not one of landsite.mission.states.Reason")
    sites = [p.site] + ([p.batch.site] if p.batch is not None else [])
    for site in sites:
        if site is None:
            continue
        if (site.k != s.k or not (0 <= site.i0 < p.rejected.shape[0] and 0 <= site.j0 < p.rejected.shape[1])
                or not all(math.isfinite(v) for v in (site.x, site.y, site.union_bound))
                or not all(0.0 <= v <= 1.0 for v in (site.score, site.min_exceedance, site.p_footprint,
                                                     0.0 if site.p_clear is None else site.p_clear))):
            bad(f"site {site.as_dict()} does not lie on the grid or its probabilities are not in [0, 1]")
    if p.batch is not None:
        b = p.batch
        if not (0 <= b.level < n and 0 <= b.cursor <= len(b.captures)) or b.kind not in (
                "survey", "descend", "confirm"):
            bad(f"batch (level {b.level}, kind {b.kind!r}, cursor {b.cursor}) does not fit the spec")
        for c in b.captures:
            if not (all(math.isfinite(v) for v in (c.x, c.y, c.z)) and 0 <= c.level < n and c.z > 0):
                bad(f"capture {c.as_dict()} is not a point above the ground at a level of the spec")
        if b.required.size and (b.required.min() < 0 or b.required.max() >= g.size):
            bad("a required cell of the batch lies outside the grid")
