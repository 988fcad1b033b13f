"""The conformance check of a simulator adapter (in the spirit of Gymnasium's ``check_env``).

:func:`check_simulator` flies a short episode through an adapter of
:class:`landsite.mission.simulator.Simulator` and raises :class:`~landsite.errors.SimulatorError`
naming the first rule it broke: frames that fit their intrinsics and pose, reports whose clock,
path and energy add up, truth of the right shape (or None from a world without it), the same
episode from the same seed.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np

from landsite.errors import GeometryError, InputError, SimulatorError
from landsite.grid import Grid
from landsite.labels import NUM_CLASSES
from landsite.mission.simulator import FlightReport, TouchdownReport
from landsite.sensing.camera import Frame, Intrinsics
from landsite.world.truth import FOOTPRINT_TESTS, HAZARDS

_METHODS = ("reset", "fly_to", "capture", "land", "truth", "touchdown_truth", "cells_truth", "square_truth",
            "seen_ground", "prior_map")


def _fail(msg: str) -> SimulatorError:
    return SimulatorError(f"simulator conformance: {msg}")


def check_frame(frame, intrinsics: Intrinsics) -> None:
    """Raise :class:`SimulatorError` unless ``frame`` is a well-formed Frame of this camera."""
    if not isinstance(frame, Frame):
        raise _fail(f"capture() must return a Frame, got {type(frame).__name__}")
    if frame.intrinsics != intrinsics:
        raise _fail(f"frame intrinsics {frame.intrinsics} differ from the simulator's {intrinsics}")
    h, w = intrinsics.height, intrinsics.width
    if frame.rgb.shape != (h, w, 3) or frame.rgb.dtype != np.uint8:
        raise _fail(f"frame rgb is {frame.rgb.dtype} {frame.rgb.shape}, expected uint8 {(h, w, 3)}")
    if frame.depth.shape != (h, w) or frame.depth.dtype != np.float32:
        raise _fail(f"frame depth is {frame.depth.dtype} {frame.depth.shape}, expected float32 {(h, w)}")
    valid = np.isfinite(frame.depth)
    if not valid.any():
        raise _fail("frame depth has no valid pixel over the area")
    if np.any(frame.depth[valid] <= 0):
        raise _fail("frame depth must be > 0 m where valid")
    if not math.isclose(frame.altitude, frame.t_world_camera[2, 3], rel_tol=1e-6, abs_tol=1e-6):
        raise _fail(f"frame altitude {frame.altitude} m differs from the camera centre z "
                    f"{frame.t_world_camera[2, 3]} m of its transform")
    med = float(np.median(frame.depth[valid]))
    if not med < 3.0 * max(frame.altitude, 1.0):
        raise _fail(f"median depth {med:.1f} m is implausible at altitude {frame.altitude:.1f} m")


def check_truth(cov, frame: Frame) -> None:
    """Raise :class:`SimulatorError` unless ``cov`` is a valid (C, H, W) coverage of ``frame``.

    Coverage fractions lie in [0, 1] and sum to 1 over classes at every pixel whose ray hit the
    world; where nothing was hit (NaN depth) they sum to 0 or 1.
    """
    h, w = frame.shape
    if not isinstance(cov, np.ndarray) or cov.dtype != np.float32 or cov.shape != (NUM_CLASSES, h, w):
        got = f"{cov.dtype} {cov.shape}" if isinstance(cov, np.ndarray) else type(cov).__name__
        raise _fail(f"truth() must return float32 {(NUM_CLASSES, h, w)}, got {got}")
    if not np.all(np.isfinite(cov)) or cov.min() < -1e-6 or cov.max() > 1.0 + 1e-5:
        raise _fail("truth coverage fractions must be finite and within [0, 1]")
    total = cov.sum(axis=0, dtype=np.float64)
    hit = np.isfinite(frame.depth)
    if np.any(np.abs(total[hit] - 1.0) > 1e-3):
        worst = float(np.max(np.abs(total[hit] - 1.0)))
        raise _fail(f"truth coverage must sum to 1 where the ray hit, off by up to {worst:.3g}")
    miss = total[~hit]
    if np.any((np.abs(miss) > 1e-3) & (np.abs(miss - 1.0) > 1e-3)):
        raise _fail("truth coverage must sum to 0 or 1 where nothing was hit")


def _check_flight(rep, t_before: float, p_from: np.ndarray, p_to: np.ndarray, sim) -> None:
    if not isinstance(rep, FlightReport):
        raise _fail(f"fly_to() must return a FlightReport, got {type(rep).__name__}")
    if rep.collision:
        raise _fail(f"a conformance leg {p_from.tolist()} -> {p_to.tolist()} above the prior's tallest "
                    f"obstacle collided at {rep.collision_at}")
    length = float(np.linalg.norm(p_to - p_from))
    for name in ("time", "distance", "energy", "timestamp"):
        if not math.isfinite(getattr(rep, name)):
            raise _fail(f"FlightReport.{name} = {getattr(rep, name)!r} is not finite")
    if not rep.time > 0 or not rep.energy > 0:
        raise _fail(f"a {length:.1f} m flight must take time and energy, got time={rep.time}, "
                    f"energy={rep.energy}")
    if not 0.5 * length - 1.0 <= rep.distance <= 2.0 * length + 1.0:
        raise _fail(f"a {length:.1f} m leg reported a path of {rep.distance} m")
    if abs(rep.timestamp - (t_before + rep.time)) > 1e-3 + 0.01 * rep.time:
        raise _fail(f"FlightReport.timestamp {rep.timestamp} s != clock before {t_before} s + time "
                    f"{rep.time} s")
    if abs(sim.time - rep.timestamp) > 1e-6 + 1e-9 * rep.timestamp:
        raise _fail(f"simulator clock {sim.time} s differs from the report's timestamp {rep.timestamp} s")
    if np.linalg.norm(np.asarray(sim.position, dtype=float) - p_to) > 0.5:
        raise _fail(f"after fly_to({p_to.tolist()}) the navigation position is {sim.position}")


def _expect(exc_type, fn, what: str) -> None:
    try:
        fn()
    except exc_type:
        return
    except Exception as exc:  # reported as a conformance failure
        raise _fail(f"{what} raised {type(exc).__name__} ({exc}), expected {exc_type.__name__}") from exc
    raise _fail(f"{what} did not raise {exc_type.__name__}")


def _digest(h, *arrays) -> None:
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a))
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(np.nan_to_num(a, nan=-1.0).tobytes() if a.dtype.kind == "f" else a.tobytes())


def _episode(sim, seed: int) -> tuple[str, list[str]]:
    """One scripted mission; returns its digest and the list of checks done."""
    done: list[str] = []
    h = hashlib.sha256()
    sim.reset(seed)
    if sim.time != 0:
        raise _fail(f"reset() must start the clock at 0 s, got {sim.time}")
    grid, k, p0, heights = _check_start(sim)
    done.append("reset, grid, intrinsics, position, prior map")

    f1 = sim.capture()
    check_frame(f1, k)
    cov1 = sim.truth(f1)
    if cov1 is not None:
        check_truth(cov1, f1)
    _digest(h, f1.rgb, f1.depth, f1.t_world_camera, [f1.timestamp], *([] if cov1 is None else [cov1]))
    done.append("capture() frame and truth(frame)")

    p2, rep2 = _check_flights(sim, h, p0, heights)
    done.append("fly_to() bookkeeping (time, distance, energy, clock, position, odometry)")
    _check_second_frame(sim, h, k, f1, cov1, rep2)
    done.append("frame ids and timestamps; truth of an earlier frame is stable")

    _expect(InputError, lambda: sim.fly_to([np.nan, p2[1], p2[2]]), "fly_to with NaN")
    _expect(InputError, lambda: sim.fly_to([p2[0], p2[1]]), "fly_to with 2 components")
    _expect(GeometryError, lambda: sim.fly_to([p2[0], p2[1], -1.0]), "fly_to below ground")
    _expect(InputError, lambda: sim.land([p2[0]]), "land with 1 component")
    done.append("bad inputs raise InputError / GeometryError")

    td = _check_landing(sim, h, p2)
    done.append("land() report; no flight after landing")
    _check_touchdown_truth(sim, h, td)
    done.append("touchdown_truth() verdict on the touchdown footprint only")
    _check_cells_truth(sim, h, grid)
    done.append("cells_truth() of grid cells at a past time")
    _check_seen_ground(sim, h, f1)
    done.append("seen_ground() of a point at a past time")
    return h.hexdigest(), done


def _check_start(sim) -> tuple[Grid, Intrinsics, np.ndarray, np.ndarray]:
    """The grid, intrinsics, start position (3,) m and prior heights (rows, cols) m after reset()."""
    grid, k = sim.grid, sim.intrinsics
    if not isinstance(grid, Grid):
        raise _fail(f"sim.grid must be a Grid, got {type(grid).__name__}")
    if not isinstance(k, Intrinsics):
        raise _fail(f"sim.intrinsics must be Intrinsics, got {type(k).__name__}")
    p0 = np.asarray(sim.position, dtype=np.float64)
    if p0.shape != (3,) or not np.all(np.isfinite(p0)):
        raise _fail(f"sim.position must be 3 finite numbers, got {sim.position!r}")
    if not grid.contains(p0[0], p0[1]):
        raise _fail(f"start position {p0.tolist()} lies outside the area {grid.bounds}")

    prior = sim.prior_map()
    if getattr(prior, "grid", None) != grid:
        raise _fail(f"the prior map's grid {getattr(prior, 'grid', None)} is not the simulator's {grid}")
    heights = np.asarray(getattr(prior, "height", None), dtype=np.float64)
    if heights.shape != grid.shape or not np.all(np.isfinite(heights)):
        raise _fail(f"prior map heights have shape {heights.shape}, expected finite {grid.shape}")
    return grid, k, p0, heights


def _check_flights(sim, h, p0: np.ndarray, heights: np.ndarray) -> tuple[np.ndarray, FlightReport]:
    """A climb above the prior's tallest obstacle and a short leg in the area, and the odometry after
    them; returns where the drone is (3,) m and the second leg's report."""
    x_max = sim.grid.bounds[2]
    z_safe = max(p0[2] + 5.0, float(heights.max(initial=0.0)) + 10.0)
    p1 = np.array([p0[0], p0[1], z_safe])
    t = sim.time
    rep = sim.fly_to(p1)
    _check_flight(rep, t, p0, p1, sim)
    dx = 10.0 if p1[0] + 10.0 <= x_max else -10.0
    p2 = p1 + np.array([dx, 0.0, 0.0])
    t = sim.time
    rep2 = sim.fly_to(p2, 0.5)
    _check_flight(rep2, t, p1, p2, sim)
    _digest(h, [rep.time, rep.distance, rep.energy, rep2.time, rep2.distance, rep2.energy])
    odo = sim.odometry
    if (not isinstance(odo, tuple) or len(odo) != 3 or not all(math.isfinite(v) for v in odo)
            or abs(odo[0] - sim.time) > 1e-9 * max(1.0, sim.time)):
        raise _fail(f"odometry must be (time s, distance m, energy J) with time = the clock {sim.time}, "
                    f"got {odo!r}")
    if odo[1] < rep.distance + rep2.distance - 1e-6 or odo[2] < rep.energy + rep2.energy - 1e-6:
        raise _fail(f"odometry {odo!r} is less than the two legs flown since reset (distance "
                    f"{rep.distance + rep2.distance} m, energy {rep.energy + rep2.energy} J)")
    return p2, rep2


def _check_second_frame(sim, h, k: Intrinsics, f1, cov1, rep2) -> None:
    """A frame after the flights: a later id and timestamp, and the first frame's truth unchanged."""
    f2 = sim.capture()
    check_frame(f2, k)
    if not f2.frame_id > f1.frame_id:
        raise _fail(f"frame ids must increase: {f1.frame_id} then {f2.frame_id}")
    if not f2.timestamp >= rep2.timestamp:
        raise _fail(f"frame timestamp {f2.timestamp} s precedes the flight's end {rep2.timestamp} s")
    cov2 = sim.truth(f2)
    if (cov1 is None) != (cov2 is None):
        raise _fail("truth(frame) must be None for every frame or for none")
    if cov2 is not None:
        check_truth(cov2, f2)
        if not np.array_equal(sim.truth(f1), cov1):
            raise _fail("truth(frame) of an earlier frame changed after the drone moved on")
        _digest(h, cov2)
    _digest(h, f2.rgb, f2.depth, f2.t_world_camera, [f2.timestamp])


def _check_landing(sim, h, p2: np.ndarray) -> TouchdownReport:
    """land() at ``p2``'s (x, y): its report, and no flight or capture after it."""
    t = sim.time
    td = sim.land(p2[:2])
    if not isinstance(td, TouchdownReport):
        raise _fail(f"land() must return a TouchdownReport, got {type(td).__name__}")
    if not np.allclose(td.commanded, p2[:2]):
        raise _fail(f"TouchdownReport.commanded {td.commanded} != requested {p2[:2].tolist()}")
    tx, ty, tz = td.touchdown
    if not all(math.isfinite(v) for v in (tx, ty, tz)) or tz < 0 or tz > p2[2]:
        raise _fail(f"touchdown point {td.touchdown} is not between the ground and the drone")
    if abs(math.hypot(tx - p2[0], ty - p2[1]) - td.error) > 1e-6:
        raise _fail(f"TouchdownReport.error {td.error} m is not the distance from {td.commanded} "
                    f"to {td.touchdown}")
    if td.timestamp < t or td.time < 0 or td.energy < 0:
        raise _fail(f"landing bookkeeping is inconsistent: {td}")
    _digest(h, [tx, ty, tz, td.error, td.time, td.energy])
    _expect(SimulatorError, lambda: sim.fly_to(p2), "fly_to after landing")
    _expect(SimulatorError, sim.capture, "capture after landing")
    return td


def _check_touchdown_truth(sim, h, td: TouchdownReport) -> None:
    """touchdown_truth() of the touchdown (where the world has truth): a verdict of the footprint only."""
    tx, ty, tz = td.touchdown
    verdict = sim.touchdown_truth(td)
    if verdict is not None:
        safe, failed = getattr(verdict, "safe", None), getattr(verdict, "failed", None)
        if not isinstance(safe, bool):
            raise _fail(f"touchdown_truth(...).safe must be a bool, got {safe!r}")
        if not isinstance(failed, tuple) or not all(isinstance(f, str) for f in failed) or (
                safe and failed) or (not safe and not failed):
            raise _fail(f"touchdown_truth(...).failed must name the failed tests (none when safe), got "
                        f"{failed!r} with safe = {safe}")
        if not isinstance(getattr(verdict, "majority_label", None), int):
            raise _fail(f"touchdown_truth(...).majority_label must be an int, got "
                        f"{getattr(verdict, 'majority_label', None)!r}")
        if sim.touchdown_truth(td.touchdown) != verdict:
            raise _fail("touchdown_truth(report) and touchdown_truth(report.touchdown) differ")
        _digest(h, [safe, verdict.majority_label])
        elsewhere = (tx + 7.0, ty, tz)
        _expect(SimulatorError, lambda: sim.touchdown_truth(elsewhere),
                "touchdown_truth of a point that is not the touchdown")


def _check_seen_ground(sim, h, frame: Frame) -> None:
    """seen_ground() of the point under the first frame, at its time (where the world has truth)."""
    x, y = (float(v) for v in frame.t_world_camera[:2, 3])
    seen = sim.seen_ground(x, y, frame.timestamp)
    if seen is None:
        return
    if len(seen) != 2 or not all(isinstance(v, float) and math.isfinite(v) for v in seen):
        raise _fail(f"seen_ground(x, y, t) must return two finite floats (m) or None, got {seen!r}")
    if math.hypot(seen[0] - x, seen[1] - y) > 10.0:
        raise _fail(f"seen_ground({x:g}, {y:g}) put the ground under the camera {seen!r} away from it")
    _digest(h, np.asarray(seen))
    _expect(InputError, lambda: sim.seen_ground(x, y, sim.time + 1.0), "seen_ground of a future time")


def _check_cells_truth(sim, h, grid: Grid) -> None:
    """cells_truth() of a few grid cells at a past time (where the world has truth)."""
    probe = np.array([0, grid.size // 2, grid.size - 1], dtype=np.int64)
    cells = sim.cells_truth(probe, 0.0)
    if cells is not None:
        if not isinstance(cells, np.ndarray) or cells.dtype != bool or cells.shape != probe.shape:
            got = f"{cells.dtype} {cells.shape}" if isinstance(cells, np.ndarray) else type(cells).__name__
            raise _fail(f"cells_truth(cells, t) must return bool {probe.shape} or None, got {got}")
        if not np.array_equal(sim.cells_truth(probe[::-1], 0.0), cells[::-1]):
            raise _fail("cells_truth depends on the order of the cells asked")
        tests = sim.cells_truth(probe, 0.0, tests=True)
        if not isinstance(tests, dict) or tuple(tests) != (*FOOTPRINT_TESTS, "hazards"):
            got = list(tests) if isinstance(tests, dict) else type(tests).__name__
            raise _fail(f"cells_truth(cells, t, tests=True) must give the tests {FOOTPRINT_TESTS} and the "
                        f"hazards by name, got {got}")
        if len(tests["hazards"]) != probe.size or not all(set(h) <= set(HAZARDS) for h in tests["hazards"]):
            raise _fail(f"cells_truth's hazards must name some of {HAZARDS} for each cell")
        if not np.array_equal(np.logical_and.reduce([np.asarray(tests[t], bool) for t in FOOTPRINT_TESTS]),
                              cells):
            raise _fail("cells_truth's tests do not make up its verdict: a cell is safe when it passes "
                        "them all")
        # a grid cell's own square is judged as the cell
        i, j = divmod(int(probe[1]), grid.cols)
        x, y = grid.cell_centre(i, j)
        square = sim.square_truth(float(x), float(y), 0.5 * grid.cell_size, 0.0)
        if square is None or np.asarray(square).shape != (1,) or bool(square[0]) != bool(cells[1]):
            raise _fail(f"square_truth of cell {probe[1]}'s own square gave {square!r}, cells_truth "
                        f"{bool(cells[1])}")
        _digest(h, cells)
        _expect(InputError, lambda: sim.cells_truth([grid.size], 0.0),
                "cells_truth of a cell outside the grid")
        _expect(InputError, lambda: sim.cells_truth(probe, sim.time + 1.0), "cells_truth of a future time")


def check_simulator(sim, seed: int = 0) -> list[str]:
    """Conformance check of a simulator adapter; returns the list of checks passed.

    Runs a short scripted mission twice from ``reset(seed)`` (two captures, a climb above the
    prior's tallest obstacle, a short horizontal leg, bad inputs, a landing) and checks frame shapes
    and dtypes, truth shape and sums (when the simulator has truth), ``fly_to`` bookkeeping, the
    landing report, the touchdown verdict of ``touchdown_truth`` (asked only of the touchdown
    point), and that the two runs are identical (determinism of ``reset(seed)``). Raises
    :class:`~landsite.errors.SimulatorError` naming the first broken rule.
    """
    missing = [m for m in _METHODS if not callable(getattr(sim, m, None))]
    missing += [a for a in ("grid", "intrinsics", "time", "position") if not hasattr(sim, a)]
    if missing:
        raise _fail(f"{type(sim).__name__} lacks {', '.join(missing)}")
    first, done = _episode(sim, seed)
    second, _ = _episode(sim, seed)
    if first != second:
        raise _fail(f"two missions from reset({seed}) differ: reset(seed) is not deterministic")
    done.append("reset(seed) is deterministic")
    return done
