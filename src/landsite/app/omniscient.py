"""The omniscient floor: a drone that knows the truth flies straight to the truly safe site nearest
the destination and lands.

It reads truth by design (the simulator's evaluator-only ``cells_truth``), so it lives here, beside
the evaluator; every other strategy is truth-free. Its flight time is the floor each other strategy
is compared to, mission by mission (``omniscient_time_s`` of the evaluation).

The site is the k x k block of cells (k as for every strategy: the drone's footprint plus the
clearance margin) whose every cell is truly safe at the start, nearest the destination by its
centre. The drone flies there at its current altitude, or climbs above the tallest prior obstacle
on the way plus ``mission.transit_margin`` (the transits of :func:`landsite.mission.geometry.transit`),
then descends vertically and touches down. It takes no image.
"""

from __future__ import annotations

import math
import time

import numpy as np

from landsite.mission.geometry import CAPTURE_YAW, destination, site_cells, transit
from landsite.mission.record import MissionRecord, compute_times, config_digest, flight_totals
from landsite.mission.sites import nearest_block
from landsite.world.truth import block_safe


def fly_omniscient(cfg, sim, seed: int) -> dict:
    """Fly the omniscient floor over ``sim`` (freshly reset); return its record's JSON
    (:class:`~landsite.mission.record.MissionRecord`, no verdict yet)."""
    t_start = time.perf_counter()
    g = sim.grid
    m = cfg.mission
    dest = destination(cfg, g)
    k = site_cells(cfg.flight.drone_radius, m.clearance_margin, g.cell_size)
    safe = sim.cells_truth(np.arange(g.size), sim.time).reshape(g.shape)
    site0 = nearest_block(safe, k, g, dest)
    t_plan = time.perf_counter() - t_start
    pos = np.asarray(sim.position, dtype=np.float64)
    trajectory = [[float(sim.time), *pos.tolist()]]
    outcome, site, touchdown, error = "no_site", None, None, None
    decisions = {"truly_safe_cells": int(safe.sum()), "truly_safe_sites": int(block_safe(safe, k).sum())}
    t_fly = time.perf_counter()
    if site0 is not None:
        i0, j0 = site0
        x, y = (float(v) for v in g.cell_centre(i0 + (k - 1) / 2.0, j0 + (k - 1) / 2.0))
        i, j = np.meshgrid(np.arange(i0, i0 + k), np.arange(j0, j0 + k), indexing="ij")
        site = {"i0": i0, "j0": j0, "k": k, "x": x, "y": y, "score": None, "declared_time_s": float(sim.time),
                "cells": [[int(a), int(b)] for a, b in zip(i.ravel(), j.ravel(), strict=True)]}
        decisions["why"] = (f"the truly safe {k} x {k} site nearest the destination, "
                            f"{math.hypot(x - dest[0], y - dest[1]):.1f} m from it")
        heights = sim.prior_map().height
        target = np.array([x, y, pos[2]])
        for wp in transit(pos, target, heights, g, cfg.flight.drone_radius + m.clearance_margin,
                          m.transit_margin):
            rep = sim.fly_to(wp, CAPTURE_YAW)
            trajectory.append([float(rep.timestamp), *[float(v) for v in rep.position]])
            if rep.collision:
                outcome, error = "collision", f"collision at {rep.collision_at}"
                break
        else:
            td = sim.land((x, y))
            trajectory.append([float(td.timestamp), *[float(v) for v in sim.position]])
            touchdown = td.as_record(dest)
            outcome = "collision" if td.collision else "landed"
            if td.collision:
                error = "collision on the landing approach"
    else:
        decisions["why"] = "no truly safe site in the whole area"
    fly_s = time.perf_counter() - t_fly
    return MissionRecord(outcome, int(seed), "truth", config_digest(cfg), dest,
                         flight_totals(sim.odometry, 0), compute_times({"plan": t_plan, "flight": fly_s}),
                         trajectory, site=site, touchdown=touchdown, error=error,
                         decisions=decisions).as_json()
