"""The paper's experiments of section 4 (``landsite experiment altitude-trials | single-altitude``).

* **Altitude-based Bernoulli trials** (section 4.2, figure 14): a phone booth on a sidewalk is
  observed from straight above at 10, 20, ..., 200 m, and at each altitude the one cell the booth
  occupies (partly) gets one trial. Unresolved from high up, the booth cell should look landable (a
  success, which is a miss); lower down the booth is seen and the trial fails. A control cell of
  the same ground beside each booth, seen in the same frames, shows what the sensor says there
  without a booth.
  :func:`altitude_trials` runs it over the booths of seeded cities (or any simulators given) and
  returns the JSON document: ``altitudes``, ``success_frequency`` per sensor and every raw trial.
* **A single-altitude Bayesian update** (section 4.1, figures 10-11): nadir frames in a lawnmower
  over part of a city at one altitude go through the mission's sensing path with a one-level
  ledger, the level is closed, and each cell it saw is updated exactly once.
  :func:`single_altitude` returns the prior and posterior Pr(K > kappa) maps and their statistics.

Each trial is taken exactly as a mission takes it: the segmenter's P, the pipeline's pixel counts
(:func:`landsite.sensing.trials.count_cells`), the ledger's view rule (N_pc >= n_min_fraction x the
expected pixels) and trial rule (H = 1 iff N_p / N_pc > rho), through
:meth:`landsite.sensing.pipeline.SensingPipeline.check` and ``close_level``; nothing here restates
them. The experiments read truth (which booth stands where, which cells are truly safe); the flight
computer's sensing code they drive does not.

Seeds start at :data:`DEFAULT_SEED_START`, apart from the small seeds of missions and tests and
from the training cities of the segmenter (``segmentation.first_city_seed``, 100000 and up).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from landsite.errors import GeometryError, InputError

#: First city seed of the paper's experiments (missions and tests use small seeds, training 100000+).
DEFAULT_SEED_START = 20000
#: Altitudes of figure 14 (m): 10 to 200 in 10 m steps.
DEFAULT_ALTITUDES: tuple[float, ...] = tuple(float(h) for h in range(10, 201, 10))
#: Phone-booth cells of figure 14.
DEFAULT_BOOTHS = 31
#: Trial outcomes as the JSON documents spell them (1, 0, -1 of ``LevelLedger.view_outcomes``).
OUTCOME_NAMES = {1: "success", 0: "failure", -1: "no_view"}

Progress = Callable[[str, dict], None]


def check_camera_altitudes(altitudes, what: str = "--altitudes") -> tuple[float, ...]:
    """Altitudes (m) as floats: finite, in (0, 1000], strictly increasing; :class:`InputError` otherwise."""
    try:
        values = tuple(float(h) for h in altitudes)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be numbers (m), got {altitudes!r}") from None
    if not values:
        raise InputError(f"{what} must name at least one altitude")
    for h in values:
        if not (math.isfinite(h) and 0.0 < h <= 1000.0):
            raise InputError(f"{what}: altitude {h!r} m is out of range: allowed (0, 1000] m")
    if any(b <= a for a, b in itertools.pairwise(values)):
        raise InputError(f"{what} must be strictly increasing, got {list(values)!r}")
    return values


def _check_count(name: str, value, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise InputError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def sensing_pipeline(segmenter, sim, cfg, levels=None):
    """The mission's sensing pipeline over ``sim``'s belief grid, its beliefs seeded from the prior map.

    ``levels`` (:class:`~landsite.levels.Level` sequence) replaces the mission's levels
    (:meth:`EvidenceStore.from_config`); the belief holds one trial per level.
    """
    from landsite.belief.belief_grid import BeliefGrid
    from landsite.levels import levels_of
    from landsite.prior import prior_layers, prior_table
    from landsite.sensing.evidence import EvidenceStore
    from landsite.sensing.pipeline import SensingPipeline

    prior = sim.prior_map()
    alpha, beta, _ = prior_layers(prior.label, prior.height, prior_table(cfg.prior.table))
    levels = levels_of(cfg) if levels is None else tuple(levels)
    evidence = EvidenceStore.from_config(sim.grid, cfg, BeliefGrid(alpha, beta, n_max=len(levels)),
                                         prior_label=prior.label, levels=levels)
    return SensingPipeline.from_config(segmenter, evidence, cfg)


def cell_trial(pipeline, frame, cell: int) -> tuple[int, int, int]:
    """What one frame says of one cell (flat id), by the pipeline's own rules, recording nothing.

    Returns (outcome, N_pc, N_p): outcome 1 success, 0 failure, -1 no view that counts
    (:meth:`~landsite.sensing.pipeline.SensingPipeline.check`); the counts are 0 when the frame
    missed the cell.
    """
    outcome, update = pipeline.check(frame, np.array([cell], np.int64))
    counts = update.counts
    pos = int(np.searchsorted(counts.cells, cell))
    if pos < counts.cells.size and counts.cells[pos] == cell:
        return int(outcome[0]), int(counts.n_pc[pos]), int(counts.n_p[pos])
    return int(outcome[0]), 0, 0


# --------------------------------------------------------------------------------------------
# Altitude-based trials (figure 14)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BoothCell:
    """A phone booth, the belief-grid cell chosen for it, and a control cell beside it.

    Attributes
    ----------
    box : (r0, r1, c0, c1) int
        The booth's texel box (half-open).
    cell : (i, j) int
        The cell: of those the booth covers whose other texels are all truly landable ground, the
        one it covers most (the lowest flat id on a tie).
    coverage : float
        Share of the cell's texels under the booth, in (0, 1].
    centre : (x, y) float
        The cell's centre (m), where the camera is put.
    control : (i, j) int or None
        The nearest cell within :data:`CONTROL_RADIUS` cells, not touching ``cell``, all of whose
        texels are landable ground of the label around the booth (the same sidewalk without a
        booth), seen in the same frames: what the sensor says of that ground without the booth.
        None when there is none.
    """

    box: tuple[int, int, int, int]
    cell: tuple[int, int]
    coverage: float
    centre: tuple[float, float]
    control: tuple[int, int] | None


#: Farthest a booth's control cell may be from the booth's cell (cells, along each axis).
CONTROL_RADIUS = 3


def booth_cells(city, grid) -> tuple[list[BoothCell], int]:
    """TRUTH: the phone booths of ``city`` with their cells on ``grid`` (a coarsening of the city's).

    A booth with no cell whose other texels are all landable (kerb or road, another object, a tree or
    a person in it) is left out. Returns the booth cells, in the order the booths were placed, and
    how many were left out.
    """
    from landsite.labels import LANDABLE

    cells, k = city.grid.coarsen(grid.cell_size)
    if cells != grid:
        raise InputError(f"grid {grid} is not a coarsening of the city's {city.grid}")
    blocks = city.label.reshape(grid.rows, k, grid.cols, k)
    low, high = blocks.min(axis=(1, 3)), blocks.max(axis=(1, 3))
    uniform = np.where((low == high) & LANDABLE[low], low.astype(np.int16), np.int16(-1))
    out, skipped = [], 0
    for r0, r1, c0, c1 in city.object_boxes("phone_booth").tolist():
        best = None
        for i in range(r0 // k, (r1 - 1) // k + 1):
            for j in range(c0 // k, (c1 - 1) // k + 1):
                rs, cs = slice(i * k, (i + 1) * k), slice(j * k, (j + 1) * k)
                booth = np.zeros((k, k), bool)
                booth[max(r0 - i * k, 0):r1 - i * k, max(c0 - j * k, 0):c1 - j * k] = True
                ground = city.label[rs, cs][~booth]
                if not LANDABLE[ground].all():
                    continue
                n = int(booth.sum())
                if best is None or n > best[0]:
                    best = (n, i, j, int(np.bincount(ground).argmax()))
        if best is None:
            skipped += 1
            continue
        n, i, j, ground = best
        x, y = grid.cell_centre(i, j)
        out.append(BoothCell((r0, r1, c0, c1), (i, j), n / (k * k), (float(x), float(y)),
                             _control(uniform, i, j, ground)))
    return out, skipped


def _control(uniform: np.ndarray, i: int, j: int, ground: int) -> tuple[int, int] | None:
    """The nearest cell to (i, j) that does not touch it, within :data:`CONTROL_RADIUS`, and is all
    ``ground`` (``uniform``: each cell's one landable label, -1 if none), the lowest flat id on a
    tie; None if none is. Not touching the booth's cell, no pixel of the booth (a wall on the cell
    edge, the blur of its outline) can fall in it."""
    r = CONTROL_RADIUS
    i0, j0 = max(i - r, 0), max(j - r, 0)
    win = uniform[i0:i + r + 1, j0:j + r + 1] == ground
    win[max(i - 1 - i0, 0):i + 2 - i0, max(j - 1 - j0, 0):j + 2 - j0] = False
    ii, jj = np.nonzero(win)
    if not ii.size:
        return None
    d = (ii + i0 - i) ** 2 + (jj + j0 - j) ** 2
    k = int(np.argmin(d))  # row-major order: the lowest flat id among the nearest
    return int(ii[k] + i0), int(jj[k] + j0)


@dataclass(frozen=True)
class Trial:
    """One trial of a cell: ``kind`` "booth" (the booth's cell) or "control" (its control cell);
    ``outcome`` 1 success, 0 failure, -1 no view; its pixel counts."""

    sensor: str
    kind: str
    seed: int
    cell: tuple[int, int]
    altitude: float
    outcome: int
    n_pc: int
    n_p: int

    def as_dict(self) -> dict:
        return {"sensor": self.sensor, "kind": self.kind, "seed": self.seed, "cell": list(self.cell),
                "altitude": self.altitude, "outcome": OUTCOME_NAMES[self.outcome], "n_pc": self.n_pc,
                "n_p": self.n_p}


def booth_trials(sim, pipelines: dict, booth: BoothCell, altitudes: Sequence[float]) -> list[Trial] | None:
    """Put the camera straight above the booth's cell at each altitude (lowest first), capture, and
    take the trials of the booth's cell and of its control cell with every pipeline (sensor name
    -> pipeline), from the same frame. With navigation noise the cells are those of the drone's
    frame that hold the ground of the cells' centres in that frame
    (``EmbeddedSimulator.drone_frame_cell``).

    Returns None, having captured nothing, when the camera cannot be put at the lowest altitude
    (inside the booth or another object); an altitude above the lowest is then free as well
    (the city is 2.5-D: whatever stands under the camera stands on the ground).
    """
    from landsite.mission.geometry import CAPTURE_YAW

    cols = sim.grid.cols
    cells = [("booth", booth.cell)] + ([("control", booth.control)] if booth.control else [])
    centres = [(kind, sim.grid.cell_centre(i, j)) for kind, (i, j) in cells]
    out = []
    for n, h in enumerate(altitudes):
        try:
            sim.place([booth.centre[0], booth.centre[1], float(h)], CAPTURE_YAW)
        except GeometryError:
            if n == 0:
                return None
            raise
        frame = sim.capture()
        seen = [(kind, sim.drone_frame_cell(frame, float(x), float(y))) for kind, (x, y) in centres]
        for sensor, pipeline in pipelines.items():
            for kind, cell in seen:  # a cell the frame put outside the grid has no view
                outcome, n_pc, n_p = cell_trial(pipeline, frame, cell) if cell >= 0 else (-1, 0, 0)
                ij = divmod(cell, cols) if cell >= 0 else (-1, -1)
                out.append(Trial(sensor, kind, sim.seed, ij, float(h), outcome, n_pc, n_p))
    return out


def success_frequency(trials: Iterable[Trial], sensor: str, altitudes: Sequence[float],
                      kind: str = "booth") -> tuple[list[float | None], list[int]]:
    """Per altitude, the share of ``sensor``'s trials of cells of ``kind`` with a view that succeeded
    (None without any), and how many trials had a view."""
    trials = [t for t in trials if t.sensor == sensor and t.kind == kind]
    freq, views = [], []
    for h in altitudes:
        got = [t.outcome for t in trials if t.altitude == h and t.outcome >= 0]
        views.append(len(got))
        freq.append(sum(got) / len(got) if got else None)
    return freq, views


def seeded_simulators(cfg, seed_start: int, *, truth_at_capture: bool) -> Iterator:
    """Embedded simulators of the cities ``seed_start``, ``seed_start + 1``, ... (built lazily)."""
    from landsite.sim.embedded import EmbeddedSimulator

    seed = _check_count("--seed-start", seed_start, 0)
    while True:
        yield EmbeddedSimulator(cfg, seed, truth_at_capture=truth_at_capture)
        seed += 1


def _altitude_trials_document(cfg, sensors: list[str], altitudes, chosen: list, trials: list, seeds: list,
                              left_out: dict, weights: str | None) -> dict:
    """``altitude_trials.json`` of the booths ``chosen`` ((seed, booth) pairs) and their ``trials``."""
    from landsite.mission.record import config_digest

    freq = {s: success_frequency(trials, s, altitudes) for s in sensors}
    control = {s: success_frequency(trials, s, altitudes, "control") for s in sensors}
    s = cfg.sensing
    return {
        "experiment": "altitude-trials", "figure": "paper figure 14",
        "sensors": sensors, "altitudes": list(altitudes),
        "success_frequency": {k: v[0] for k, v in freq.items()},
        "views": {k: v[1] for k, v in freq.items()},
        "control_success_frequency": {k: v[0] for k, v in control.items()},
        "control_views": {k: v[1] for k, v in control.items()},
        "booths": [{"seed": seed, "cell": list(b.cell), "x": b.centre[0], "y": b.centre[1],
                    "booth_box_texels": list(b.box), "coverage": b.coverage,
                    "control_cell": None if b.control is None else list(b.control)}
                   for seed, b in chosen],
        "trials": [t.as_dict() for t in trials],
        "seeds": seeds, "left_out": left_out,
        "navigation_noise": bool(cfg.flight.navigation_noise),
        "rule": {"pixel_threshold": s.pixel_threshold, "rho": s.rho, "n_min_fraction": s.n_min_fraction},
        "config_digest": config_digest(cfg), "weights_sha256": weights,
    }


def altitude_trials(cfg, simulators: Iterable, sensors: Sequence[str], *, booths: int = DEFAULT_BOOTHS,
                    altitudes: Sequence[float] = DEFAULT_ALTITUDES, max_cities: int = 50,
                    progress: Progress | None = None) -> dict:
    """Figure 14 over the booths of ``simulators`` until ``booths`` booth cells have been observed.

    Parameters
    ----------
    cfg : Config
        The configuration the simulators were built with (sensing rules, segmenters).
    simulators : iterable of EmbeddedSimulator
        Cities to take booths from, in order (e.g. :func:`seeded_simulators`); the oracle needs them
        built with ``truth_at_capture=True`` for speed (it works either way).
    sensors : sequence of {"bisenet", "oracle"}
        Each frame is segmented by every sensor (the same frames for all).
    booths : int
        Booth cells to observe (>= 1).
    altitudes : sequence of float
        Camera altitudes (m), increasing.
    max_cities : int
        Give up (:class:`InputError`) when this many cities have not given enough booths.
    progress : callable(event, info), optional
        ``("booth", {done, total, seed, cell, outcomes})`` per booth (outcomes: sensor -> one
        character per altitude, ``+`` success, ``-`` failure, ``.`` no view) and ``("city", {seed,
        booths, observed, no_clean_cell, camera_blocked})`` per city.

    Returns
    -------
    dict
        The ``altitude_trials.json`` document: ``altitudes``, ``success_frequency`` and ``views``
        (sensor -> one value per altitude: the booth cells), the same of the control cells
        (``control_success_frequency``, ``control_views``), ``booths``, ``trials`` (every raw trial:
        sensor, kind, seed, cell, altitude, outcome, N_pc, N_p) and how the run was made.
    """
    from landsite.app.parts import SENSORS, make_segmenter

    sensors = list(dict.fromkeys(sensors))
    if not sensors or any(s not in SENSORS for s in sensors):
        raise InputError(f"sensors must be some of {', '.join(SENSORS)}, got {sensors!r}")
    booths = _check_count("--booths", booths)
    max_cities = _check_count("max_cities", max_cities)
    altitudes = check_camera_altitudes(altitudes)
    report = progress or (lambda event, info: None)
    chosen, trials, seeds, weights, cities = [], [], [], None, iter(simulators)
    left_out = {"no_clean_cell": 0, "camera_blocked": 0}
    while len(chosen) < booths:  # the next city is built only when it is needed
        if len(seeds) >= max_cities:
            raise InputError(f"{max_cities} cities gave only {len(chosen)} of the {booths} booth cells "
                             "asked for (city.phone_booths_per_km2, city.size_m)")
        sim = next(cities, None)
        if sim is None:
            break
        cells, no_cell = booth_cells(sim.city, sim.grid)
        left_out["no_clean_cell"] += no_cell
        pipelines = {}
        for s in sensors:
            seg = make_segmenter(s, sim, cfg, sim.seed)
            weights = seg.sha256 if s == "bisenet" else weights
            pipelines[s] = sensing_pipeline(seg, sim, cfg)
        kept = blocked = 0
        for booth in cells:
            if len(chosen) >= booths:
                break
            got = booth_trials(sim, pipelines, booth, altitudes)
            if got is None:
                blocked += 1
                continue
            kept += 1
            chosen.append((sim.seed, booth))
            trials += got
            marks = {s: "".join("+-."[(1, 0, -1).index(t.outcome)] for t in got
                                if t.sensor == s and t.kind == "booth") for s in sensors}
            report("booth", {"done": len(chosen), "total": booths, "seed": sim.seed,
                             "cell": list(booth.cell), "outcomes": marks})
        seeds.append(sim.seed)
        left_out["camera_blocked"] += blocked
        report("city", {"seed": sim.seed, "booths": len(cells) + no_cell, "observed": kept,
                        "no_clean_cell": no_cell, "camera_blocked": blocked})
    if len(chosen) < booths:
        raise InputError(f"the cities gave only {len(chosen)} of the {booths} booth cells asked for")
    return _altitude_trials_document(cfg, sensors, altitudes, chosen, trials, seeds, left_out, weights)


# --------------------------------------------------------------------------------------------
# A single-altitude update (figures 10-11)
# --------------------------------------------------------------------------------------------


def lawnmower(bounds: Sequence[float], footprint: tuple[float, float], overlap: float) -> np.ndarray:
    """Capture centres (n, 2) m whose footprints cover ``bounds`` (x_min, y_min, x_max, y_max).

    ``footprint`` is (east-west, north-south) m; neighbouring footprints overlap by at least
    ``overlap`` of a footprint. Rows run south to north, alternately west-east and east-west.

    >>> lawnmower((0.0, 0.0, 300.0, 300.0), (200.0, 150.0), 0.2).tolist()[:3]
    [[100.0, 75.0], [200.0, 75.0], [200.0, 150.0]]
    """
    x_min, y_min, x_max, y_max = (float(v) for v in bounds)
    if not (x_max > x_min and y_max > y_min):
        raise InputError(f"area bounds {tuple(bounds)!r} are empty")
    if not 0.0 <= overlap < 1.0:
        raise InputError(f"footprint overlap must be in [0, 1), got {overlap!r}")

    def axis(lo: float, hi: float, size: float) -> np.ndarray:
        if hi - lo <= size:
            return np.array([(lo + hi) / 2.0])
        n = math.ceil((hi - lo - size) / (size * (1.0 - overlap)) - 1e-9) + 1
        return np.linspace(lo + size / 2.0, hi - size / 2.0, n)

    xs, ys = axis(x_min, x_max, footprint[0]), axis(y_min, y_max, footprint[1])
    return np.array([[x, y] for r, y in enumerate(ys) for x in (xs if r % 2 == 0 else xs[::-1])])


@dataclass(frozen=True)
class SingleAltitude:
    """The result of :func:`single_altitude`: maps on the whole belief grid and the statistics.

    Attributes
    ----------
    grid : Grid
    prior, posterior : (rows, cols) float64
        Pr(K > kappa) before and after the level (cells without a trial are unchanged).
    outcomes : (rows, cols) int8
        The trial of each cell: 1 success, 0 failure, -1 none.
    stats : dict
        The ``single_altitude.json`` document.
    """

    grid: object
    prior: np.ndarray
    posterior: np.ndarray
    outcomes: np.ndarray
    stats: dict


def check_single_altitude(altitude, area_m, belief: str) -> float:
    """The altitude (m) of :func:`single_altitude` after checking its arguments; :class:`InputError`
    names a bad one."""
    (h,) = check_camera_altitudes([altitude], "--altitude")
    if not (isinstance(area_m, int | float) and math.isfinite(area_m) and area_m > 0):
        raise InputError(f"--area must be a length > 0 m, got {area_m!r}")
    if belief not in ("binomial", "gbd"):
        raise InputError(f"--belief must be binomial or gbd, got {belief!r}")
    return h


def single_altitude(cfg, sim, segmenter, *, altitude: float = 100.0, area_m: float = 300.0,
                    belief: str = "binomial", sensor: str = "", progress: Progress | None = None
                    ) -> SingleAltitude:
    """Figures 10-11: nadir frames at one ``altitude`` over a square of ``area_m`` m around the area
    centre, one level, each cell updated once.

    The frames go through :func:`sensing_pipeline` with a one-level ledger at ``altitude``; the
    level's sensor model is the paper's conjugate update (theta 0, hit 1, false alarm 0) for
    ``belief="binomial"``, or, for "gbd", that of the mission level nearest ``altitude``. Waypoints
    where the camera would be inside an object are left out (counted). ``progress`` gets
    ``("frame", {done, total, x, y})``.
    """
    from landsite.labels import BY_ID
    from landsite.levels import Level, Rates, levels_of
    from landsite.mission.geometry import CAPTURE_YAW, footprint_size
    from landsite.mission.record import config_digest

    h = check_single_altitude(altitude, area_m, belief)
    m = cfg.mission
    if belief == "binomial":
        level = Level(h, m.level_budget_s[0], Rates(0.0, 1.0, 0.0))
    else:
        nearest = min(levels_of(cfg), key=lambda lv: abs(lv.altitude - h))
        level = Level(h, nearest.budget_s, nearest.rates, nearest.groups)
    pipeline = sensing_pipeline(segmenter, sim, cfg, levels=[level])
    grid, bel, kappa = sim.grid, pipeline.belief, m.kappa
    prior = bel.exceedance(kappa)
    gx0, gy0, gx1, gy1 = grid.bounds
    cx, cy, half = (gx0 + gx1) / 2.0, (gy0 + gy1) / 2.0, area_m / 2.0
    area = (max(gx0, cx - half), max(gy0, cy - half), min(gx1, cx + half), min(gy1, cy + half))
    points = lawnmower(area, footprint_size(h, sim.intrinsics), m.footprint_overlap)
    report = progress or (lambda event, info: None)
    frames = blocked = between = 0
    for n, (x, y) in enumerate(points):
        try:
            sim.place([x, y, h], CAPTURE_YAW)
        except GeometryError:
            blocked += 1
            continue
        update = pipeline.process(sim.capture(), 0)
        frames += 1
        between += update.level is None
        report("frame", {"done": n + 1, "total": len(points), "x": float(x), "y": float(y)})
    if pipeline.ledger.open_level is None:
        raise GeometryError(f"no frame at {h:g} m gave a view (every waypoint blocked or between "
                            "levels): nothing to update")
    trials = pipeline.close_level().trials
    posterior = bel.exceedance(kappa)
    outcomes = bel.last_outcomes()
    cells = trials.cells
    truly_safe = sim.cells_truth(cells, sim.time)
    by_label = _by_prior_label(sim.prior_map().label.reshape(-1)[cells], trials, truly_safe, prior, posterior)
    r = level.rates
    tau = m.tau_feasible
    stats = {
        "experiment": "single-altitude", "figure": "paper figures 10-11", "seed": sim.seed,
        "sensor": sensor, "altitude": h, "kappa": kappa, "belief": belief,
        "sensor_model": {"theta": r.theta, "hit": r.hit, "false_alarm": r.false_alarm,
                         "groups": {name: {"labels": [BY_ID[i].name for i in ids], "theta": g.theta,
                                           "hit": g.hit, "false_alarm": g.false_alarm}
                                    for name, ids, g in level.groups}},
        "area_m": list(area), "waypoints": len(points), "frames": frames,
        "waypoints_blocked": blocked, "frames_between_levels": between,
        "cells_updated": len(trials), "successes": int(trials.outcomes.sum()),
        "failures": int((~trials.outcomes).sum()),
        "max_trials_per_cell": int(bel.trial_counts().max()),
        "successes_truly_safe": int((truly_safe & trials.outcomes).sum()),
        "failures_truly_safe": int((truly_safe & ~trials.outcomes).sum()),
        "prior_exceedance_mean": float(prior.reshape(-1)[cells].mean()),
        "posterior_exceedance_mean": float(posterior.reshape(-1)[cells].mean()),
        "feasible_before": int((prior.reshape(-1)[cells] >= tau).sum()),
        "feasible_after": int((posterior.reshape(-1)[cells] >= tau).sum()),
        "tau_feasible": tau, "by_prior_label": by_label,
        "navigation_noise": bool(cfg.flight.navigation_noise), "config_digest": config_digest(cfg),
        "weights_sha256": segmenter.sha256 if sensor == "bisenet" else None,
    }
    return SingleAltitude(grid, prior, posterior, outcomes, stats)


def _by_prior_label(labels: np.ndarray, trials, truly_safe: np.ndarray, prior: np.ndarray,
                    posterior: np.ndarray) -> dict:
    """The single-altitude figures per prior label of the tried cells (``labels`` (n,), aligned with
    ``trials.cells``): cells, successes, truly safe, mean exceedance before and after."""
    from landsite.labels import BY_ID

    cells = trials.cells
    out = {}
    for lab in np.unique(labels):
        sel = labels == lab
        out[BY_ID[int(lab)].name] = {
            "cells": int(sel.sum()), "successes": int(trials.outcomes[sel].sum()),
            "truly_safe": int(truly_safe[sel].sum()),
            "prior_exceedance_mean": float(prior.reshape(-1)[cells[sel]].mean()),
            "posterior_exceedance_mean": float(posterior.reshape(-1)[cells[sel]].mean()),
        }
    return out


def observed_window(outcomes: np.ndarray, margin: int = 5) -> tuple[slice, slice]:
    """(rows, cols) slices of the cells that had a trial (``outcomes`` >= 0), grown by ``margin``
    cells and clipped to the grid; the whole grid when none had."""
    rows, cols = np.nonzero(np.asarray(outcomes) >= 0)
    if not rows.size:
        return slice(None), slice(None)
    r, c = np.asarray(outcomes).shape
    return (slice(max(int(rows.min()) - margin, 0), min(int(rows.max()) + margin + 1, r)),
            slice(max(int(cols.min()) - margin, 0), min(int(cols.max()) + margin + 1, c)))


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------


#: The files of ``landsite experiment altitude-trials`` and ``single-altitude``.
ALTITUDE_TRIALS_FILES = ("altitude_trials.json", "altitude_trials.png")
SINGLE_ALTITUDE_FILES = ("single_altitude.json", "single_altitude.png")


def write_altitude_trials(doc: dict, out: str | Path) -> dict[str, Path]:
    """Write ``altitude_trials.json`` (the document of :func:`altitude_trials`) and
    ``altitude_trials.png`` (figure 14, every sensor on one plot) into ``out``, atomically."""
    from landsite.files import write_json_atomic
    from landsite.report.experiments import plot_altitude_trials
    from landsite.report.plots import save_figure

    out = Path(out)
    fig = plot_altitude_trials(doc["altitudes"], doc["success_frequency"], doc["views"],
                               doc["control_success_frequency"])
    json_name, png_name = ALTITUDE_TRIALS_FILES
    return {"json": write_json_atomic(out / json_name, doc), "png": save_figure(fig, out / png_name)}


def write_single_altitude(result: SingleAltitude, out: str | Path) -> dict[str, Path]:
    """Write ``single_altitude.json`` (the statistics) and ``single_altitude.png`` (prior and posterior
    maps and the trials, over the cells flown) into ``out``, atomically."""
    from landsite.files import write_json_atomic
    from landsite.grid import Grid
    from landsite.report.experiments import plot_single_altitude
    from landsite.report.plots import save_figure

    out = Path(out)
    rows, cols = observed_window(result.outcomes)
    g = result.grid
    r0, c0 = rows.start or 0, cols.start or 0
    window = Grid(g.x0 + c0 * g.cell_size, g.y0 + r0 * g.cell_size, g.cell_size,
                  len(range(*rows.indices(g.rows))), len(range(*cols.indices(g.cols))), g.crs)
    s = result.stats
    fig = plot_single_altitude(result.prior[rows, cols], result.posterior[rows, cols],
                               result.outcomes[rows, cols], window, s["kappa"], s["altitude"])
    json_name, png_name = SINGLE_ALTITUDE_FILES
    return {"json": write_json_atomic(out / json_name, s), "png": save_figure(fig, out / png_name)}
