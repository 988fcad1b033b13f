"""Calibration data: every view a mission would take, at every level, paired with the truth.

:func:`collect_city` flies the levels of a configuration over one square region of a calibration
city, highest first, each covered by a lattice of nadir captures with overlapping footprints (the
way a mission covers a level), and pushes every frame through the mission's own sensing path
(:class:`~landsite.sensing.pipeline.SensingPipeline`: the segmenter, the pixel counts, the level
ledger's view rule and trial rule). Every counted view of every cell is kept -- with its pixel
counts, its outcome, whether it was the cell's best view at that level (the one trial the ledger
commits) -- together with the cell's prior label and whether the cell was truly safe at the moment
of the view, in the drone's frame (``EmbeddedSimulator.view_truth``: the ground the frame's pixels of
the cell truly saw, through the capture's true pose), in two parts: the cell's own surface
(landable, no transient, flat: what a sensor looking at the cell can see) and its clearance from
obstacles (which depends on what stands around it). The flight between captures is real
(transits above the prior DSM at the configured speeds), so people walk and cars drive between
levels as they do during a mission.

Calibration cities have their own seeds (:data:`SEED_START`): missions and evaluations use seeds
below it, BiSeNet's training, validation and test cities ``segmentation.first_city_seed`` (100000)
and above.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from landsite.errors import InputError
from landsite.validate import finite_number

#: First seed of the calibration cities (missions and evaluations use the seeds below).
SEED_START = 50000
#: Fields of a view table (one row per counted view), with their dtypes.
VIEW_FIELDS = {"seed": np.int64, "level": np.int16, "frame": np.int32, "time_s": np.float32,
               "cell": np.int64, "prior_label": np.uint8, "surface": np.bool_, "clear": np.bool_,
               "n_pc": np.int32, "n_p": np.int32, "outcome": np.bool_, "best": np.bool_}


#: Reach (m), points per axis and spacing (m) of the lattice of touchdown points judged around each
#: site's centre.
TOUCHDOWN_REACH_M, TOUCHDOWN_SIDE = 2.5, 21
TOUCHDOWN_SPACING_M = 2 * TOUCHDOWN_REACH_M / (TOUCHDOWN_SIDE - 1)
#: Offsets (m) of the touchdown points judged around each site's centre, x fastest: a 21 x 21 lattice
#: 0.25 m apart out to 2.5 m, so that any measured touchdown spread can be weighed in afterwards (a
#: touchdown beyond the lattice counts as unsafe: landsite.experiments.touchdown.TouchdownModel).
_AXIS = np.linspace(-TOUCHDOWN_REACH_M, TOUCHDOWN_REACH_M, TOUCHDOWN_SIDE)
TOUCHDOWN_OFFSETS = np.array([(dx, dy) for dy in _AXIS for dx in _AXIS])
#: Edges (cells) of the square sites judged: every site size the planner can use (3 x 3 with the
#: default margin, 5 x 5 with the doubled navigation error).
SITE_SIZES = (3, 5)
#: Layout version of a city's calibration data (``.npz``).
CITY_FORMAT = 2
#: Prior labels of the cells a site may be made of (the planner never considers others).
SITE_LABELS = ("sidewalk", "plaza", "grass")
#: Groups of prior labels that share a sensor model: the groups the calibration fits (each site label
#: alone, as the likelihood-ratio test asks) and whose trial rates are compared (:func:`trial_rates`).
#: (Sidewalk and plaza pooled as pavement fit their success frequencies worse: the plaza's trials
#: succeed more often than the sidewalk's.)
GROUPS: dict[str, tuple[str, ...]] = {name: (name,) for name in SITE_LABELS}


@dataclass(frozen=True)
class SiteTable:
    """Every k x k site of landable prior cells in the region, with the truth when a drone that saw
    it last at the end of the flight touches down on it.

    Attributes
    ----------
    seed, i0, j0 : (n,) int
        The city and the site's south-west cell.
    touchdown_safe : (n, P) bool
        :func:`landsite.world.truth.footprint_truth` of a touchdown at the site's centre plus each
        of :data:`TOUCHDOWN_OFFSETS` (P of them).
    clear : (n,) bool
        Every one of the site's k x k cells truly safe (:func:`landsite.world.truth.cells_safe`).
    k : int

    Both truths are judged in the drone's frame at the end of the flight (where its last views put
    the ground) with the world as it is a touchdown delay later (the transients moved on).
    """

    seed: np.ndarray
    i0: np.ndarray
    j0: np.ndarray
    touchdown_safe: np.ndarray
    clear: np.ndarray
    k: int

    FIELDS = ("seed", "i0", "j0", "touchdown_safe", "clear")

    def __len__(self) -> int:
        return int(self.seed.size)

    def subset(self, keep: np.ndarray) -> SiteTable:
        """The sites where ``keep`` (n,) bool holds."""
        return SiteTable(*(getattr(self, f)[keep] for f in self.FIELDS), self.k)

    @classmethod
    def concat(cls, tables: list[SiteTable]) -> SiteTable:
        """One table of several (same k)."""
        if not tables or any(t.k != tables[0].k for t in tables):
            raise InputError("site tables to join must be non-empty and of one site size")
        return cls(*(np.concatenate([getattr(t, f) for t in tables]) for f in cls.FIELDS), tables[0].k)


@dataclass(frozen=True)
class ViewTable:
    """Columns of equal length (:data:`VIEW_FIELDS`), one row per counted view of a cell.

    ``level`` indexes :attr:`altitudes` (m); ``cell`` is a flat id of the city's belief grid;
    ``surface`` and ``clear`` are the cell's truth at ``time_s``; ``best`` marks the view that gave
    the cell its one trial at that level.
    """

    columns: dict[str, np.ndarray]
    altitudes: tuple[float, ...]

    def __len__(self) -> int:
        return int(self.columns["cell"].size)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    @classmethod
    def concat(cls, tables: list[ViewTable]) -> ViewTable:
        """One table of several (same altitudes)."""
        if not tables:
            raise InputError("no view tables to join")
        alts = tables[0].altitudes
        if any(t.altitudes != alts for t in tables):
            raise InputError("view tables of different levels cannot be joined")
        return cls({k: np.concatenate([t.columns[k] for t in tables]) for k in VIEW_FIELDS}, alts)

    def from_level(self, first: int) -> ViewTable:
        """The views of the levels from index ``first`` down, as a table of those levels alone (a
        mission that starts below the first levels never flies them)."""
        if not 0 <= first < len(self.altitudes):
            raise InputError(f"level {first} is not one of the table's {len(self.altitudes)} levels")
        keep = self.columns["level"] >= first
        cols = {k: v[keep] for k, v in self.columns.items()}
        cols["level"] = (cols["level"] - first).astype(self.columns["level"].dtype)
        return ViewTable(cols, self.altitudes[first:])

    def trials(self) -> ViewTable:
        """The rows that are trials: each cell's best view at each level."""
        keep = self.columns["best"]
        return ViewTable({k: v[keep] for k, v in self.columns.items()}, self.altitudes)


@dataclass(frozen=True)
class TrialRates:
    """A sensor's trial counts per prior-label group and level, split by the cells' surface truth.

    Attributes
    ----------
    groups : tuple of str
        Group names (rows), e.g. the keys of :data:`GROUPS`.
    altitudes : tuple of float
        The levels (m, columns).
    safe, safe_successes : (G, L) int64
        Trials on cells whose surface was truly safe, and how many of them succeeded.
    unsafe, unsafe_successes : (G, L) int64
        The same on cells whose surface was not.
    """

    groups: tuple[str, ...]
    altitudes: tuple[float, ...]
    safe: np.ndarray
    safe_successes: np.ndarray
    unsafe: np.ndarray
    unsafe_successes: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        """(G, L) share of trials that succeed on truly safe cells (NaN where there are none)."""
        return _share(self.safe_successes, self.safe)

    @property
    def false_alarm(self) -> np.ndarray:
        """(G, L) share of trials that succeed on cells that are not safe (NaN where there are none)."""
        return _share(self.unsafe_successes, self.unsafe)

    def standard_errors(self) -> tuple[np.ndarray, np.ndarray]:
        """(G, L) binomial standard errors of :attr:`hit` and :attr:`false_alarm` (trials taken as
        independent, which neighbouring cells of one city are not: a lower bound)."""
        hit, fa = self.hit, self.false_alarm
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.sqrt(hit * (1 - hit) / self.safe), np.sqrt(fa * (1 - fa) / self.unsafe)


def _share(k: np.ndarray, n: np.ndarray) -> np.ndarray:
    return np.divide(k, n, out=np.full(n.shape, np.nan), where=n > 0)


def trial_rates(views: ViewTable, groups: dict[str, tuple[str, ...]] | None = None) -> TrialRates:
    """Per level and prior-label group, the hit and false-alarm rates of the trials of ``views``.

    Of each cell's trial (its best view at a level, :meth:`ViewTable.trials`) on cells whose prior
    label is in the group: hit = the share that succeed among cells whose surface is truly safe
    (``surface``), false alarm = the share that succeed among the others. The one definition of the
    rates the oracle is fitted to (:mod:`landsite.segmentation.oracle`).

    Parameters
    ----------
    views : ViewTable
    groups : dict of str -> tuple of label names, optional
        Default :data:`GROUPS`.

    >>> cols = {k: np.zeros(4, d) for k, d in VIEW_FIELDS.items()}
    >>> cols["prior_label"][:] = 3                          # sidewalk
    >>> cols["surface"][:] = [True, True, False, False]
    >>> cols["outcome"][:] = [True, False, True, False]
    >>> cols["best"][:] = [True, True, True, False]         # the last view is not a trial
    >>> r = trial_rates(ViewTable(cols, (40.0,)))
    >>> r.hit[0].tolist(), r.false_alarm[0].tolist(), r.unsafe[0].tolist()
    ([0.5], [1.0], [1])
    """
    from landsite.labels import BY_NAME

    groups = GROUPS if groups is None else groups
    if not groups:
        raise InputError("trial_rates needs at least one group of prior labels")
    unknown = sorted({n for names in groups.values() for n in names} - set(BY_NAME))
    if unknown:
        raise InputError(f"rate groups name unknown labels {unknown!r}")
    t = views.trials()
    levels = len(views.altitudes)
    out = np.zeros((4, len(groups), levels), dtype=np.int64)
    for g, names in enumerate(groups.values()):
        mine = np.isin(t["prior_label"], [BY_NAME[n].id for n in names])
        for k, part in enumerate((mine & t["surface"], mine & ~t["surface"])):
            lv = t["level"][part].astype(np.int64)
            out[2 * k, g] = np.bincount(lv, minlength=levels)
            out[2 * k + 1, g] = np.bincount(lv, weights=t["outcome"][part], minlength=levels)
    return TrialRates(tuple(groups), views.altitudes, *out)


def lattice(region: tuple[float, float, float, float], spacing: tuple[float, float]) -> np.ndarray:
    """(n, 2) capture points (m) covering ``region`` (x0, x1, y0, y1) with ``spacing`` (dx, dy),
    row by row in boustrophedon order.

    >>> lattice((0.0, 10.0, 0.0, 4.0), (5.0, 4.0)).tolist()
    [[2.5, 2.0], [7.5, 2.0]]
    """
    x0, x1, y0, y1 = region
    dx, dy = spacing
    if not (dx > 0 and dy > 0 and x1 > x0 and y1 > y0):
        raise InputError(f"a lattice needs a region with x1 > x0, y1 > y0 and spacings > 0, got "
                         f"{region!r} and {spacing!r}")
    nx, ny = max(1, math.ceil((x1 - x0) / dx)), max(1, math.ceil((y1 - y0) / dy))
    xs = x0 + (x1 - x0) * (np.arange(nx) + 0.5) / nx
    ys = y0 + (y1 - y0) * (np.arange(ny) + 0.5) / ny
    rows = [np.column_stack([xs if r % 2 == 0 else xs[::-1], np.full(nx, y)]) for r, y in enumerate(ys)]
    return np.vstack(rows)


def collect_city(cfg, seed: int, sensor: str, *, region_m: float = 240.0, delay_s: float = 0.0,
                 progress: Callable[[str, dict], None] | None = None
                 ) -> tuple[ViewTable, dict[int, SiteTable]]:
    """Every counted view of one calibration city at every level of ``cfg`` (see the module docstring),
    and, for each site size of :data:`SITE_SIZES`, the truth of touchdowns around every site of its
    region ``delay_s`` s after the flight's last view (:class:`SiteTable`, by k).

    Parameters
    ----------
    cfg : Config
        ``mission.levels`` are the altitudes flown; ``sensing`` gives the view and trial rules;
        ``mission.footprint_overlap`` the overlap of neighbouring footprints.
    seed : int
        The city (and its mission randomness).
    sensor : {"bisenet", "oracle"}
    region_m : float
        Edge of the square region covered (m), placed by the seed inside the city.
    delay_s : float
        Seconds the drone hovers after the last view before the sites are judged: a mission's delay
        between its confirm view and its touchdown, over which the transients move on.
    progress : callable(event, info), optional
        ``("level", {...})`` before each level, ``("frame", {...})`` after each capture.
    """
    from landsite.app.parts import make_segmenter
    from landsite.sim.embedded import EmbeddedSimulator

    report = progress or (lambda event, info: None)
    sim = EmbeddedSimulator(cfg, seed, truth_at_capture=sensor == "oracle")
    pipeline, ledger = _pipeline(make_segmenter(sensor, sim, cfg, seed), sim.grid, cfg)
    labels = np.asarray(sim.prior_map().label, dtype=np.uint8).reshape(-1)
    levels: list[dict[str, np.ndarray]] = []
    views: dict[str, list[np.ndarray]] = {}
    region = None
    for event, n, item in fly_levels(sim, cfg, seed, ledger, region_m, report):
        if event == "region":
            region = item
        elif event == "level":
            views = {k: [] for k in VIEW_FIELDS}
        elif event == "frame":
            counts = pipeline.process(item, n).counts
            cells, n_pc, n_p = counted_views(counts, ledger, item)
            truth = sim.view_truth(item, cells)
            _add_views(views, item, cells, n_pc, n_p, truth.surface, truth.clear, ledger.rho)
            report("frame", {"seed": seed, "level": n + 1, "frame": item.frame_id, "views": int(cells.size)})
        else:  # the level's end
            table = level_table(views, pipeline.close_level().trials, seed, n, labels, sim.grid.size)
            if table is not None:
                levels.append(table)
    views = join_levels(levels, ledger.altitudes)
    seen = sim.flight.bias_at(sim.time)  # the drone's frame of the last views
    if delay_s:
        sim.wait(finite_number("touchdown delay (s)", delay_s))
    return views, {k: _sites(sim, cfg, seed, region, labels, k, seen) for k in SITE_SIZES}


def _pipeline(segmenter, grid, cfg):
    """The mission's sensing path for ``segmenter``, into an evidence store that records the trials
    only: (SensingPipeline, its LevelLedger)."""
    from landsite.sensing.evidence import EvidenceStore
    from landsite.sensing.ledger import LevelLedger
    from landsite.sensing.pipeline import SensingPipeline

    ledger = LevelLedger.from_config(grid, cfg)
    pipeline = SensingPipeline(segmenter, EvidenceStore(ledger), threshold=cfg.sensing.pixel_threshold,
                               tolerance=cfg.sensing.probability_tolerance)
    return pipeline, ledger


def fly_levels(sim, cfg, seed: int, ledger, region_m: float, report: Callable[[str, dict], None]):
    """Fly the calibration flight of one city (see the module docstring), as a generator of events.

    Yields ``("region", -1, (x0, x1, y0, y1))`` first, then per level ``n`` ``("level", n, altitude)``,
    ``("frame", n, frame)`` after each capture (the simulator waits at the capture until the next
    item is asked for, so truth read then is truth at the capture) and ``("end", n, None)``. The
    flight depends on the city, the seed and the configuration only, never on the sensor.
    """
    from landsite.mission.geometry import CAPTURE_YAW, footprint_size, safe_viewpoints, transit

    grid = sim.grid
    obstacles = np.asarray(sim.prior_map().height, dtype=np.float64)
    m = cfg.mission
    radius = cfg.flight.drone_radius + m.clearance_margin
    x_min, y_min, x_max, y_max = grid.bounds
    if not 0 < region_m <= min(x_max - x_min, y_max - y_min):
        raise InputError(f"region_m = {region_m!r} m must be > 0 and fit in the {x_max - x_min:g} m city")
    rng = np.random.default_rng([seed, 7])
    cx = rng.uniform(x_min + region_m / 2, x_max - region_m / 2)
    cy = rng.uniform(y_min + region_m / 2, y_max - region_m / 2)
    region = (cx - region_m / 2, cx + region_m / 2, cy - region_m / 2, cy + region_m / 2)
    yield "region", -1, region
    pos = np.asarray(sim.position, dtype=np.float64)
    for n, h in enumerate(ledger.altitudes):
        fw, fh = footprint_size(h, sim.intrinsics)
        points = lattice(region, (fw * (1 - m.footprint_overlap), fh * (1 - m.footprint_overlap)))
        clear = safe_viewpoints(obstacles, h, radius, m.transit_margin, grid.cell_size)
        i, j, inside = grid.world_to_cell(points[:, 0], points[:, 1])
        points = points[inside & clear[np.clip(i, 0, grid.rows - 1), np.clip(j, 0, grid.cols - 1)]]
        report("level", {"seed": seed, "level": n + 1, "altitude_m": h, "captures": len(points)})
        yield "level", n, h
        for x, y in points:
            for wp in transit(pos, np.array([x, y, h]), obstacles, grid, radius, m.transit_margin):
                rep = sim.fly_to(wp, CAPTURE_YAW)
                if rep.collision:
                    raise InputError(f"calibration city {seed}: a transit collided at {rep.collision_at}")
            pos = np.asarray(sim.position, dtype=np.float64)
            yield "frame", n, sim.capture()
        yield "end", n, None


def counted_views(counts, ledger, frame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cells of one frame's counts that give a view (N_pc at least the ledger's n_min), with their
    N_pc and N_p. Which cells count depends on the geometry only (N_pc), not on the sensor."""
    counted = counts.n_pc >= ledger.n_min(frame)
    return counts.cells[counted], counts.n_pc[counted], counts.n_p[counted]


def _add_views(views, frame, cells, n_pc, n_p, surface, clear, rho) -> None:
    from landsite.sensing.trials import trial_outcome

    views["frame"].append(np.full(cells.size, frame.frame_id))
    views["time_s"].append(np.full(cells.size, frame.timestamp))
    views["cell"].append(cells)
    views["surface"].append(surface)
    views["clear"].append(clear)
    views["n_pc"].append(n_pc)
    views["n_p"].append(n_p)
    views["outcome"].append(trial_outcome(n_p, n_pc, rho))


def level_table(views, trials, seed: int, n: int, labels: np.ndarray, grid_size: int):
    """One level's view columns (lists of per-frame arrays) as arrays, with ``best`` marked from the
    level's trials; None when no frame was taken."""
    table = {k: np.concatenate(v) if v else np.zeros(0) for k, v in views.items() if v}
    if not table:
        return None
    key = table["frame"].astype(np.int64) * grid_size + table["cell"]
    table["best"] = np.isin(key, trials.frame_ids * grid_size + trials.cells)
    table["seed"] = np.full(key.size, seed)
    table["level"] = np.full(key.size, n)
    table["prior_label"] = labels[table["cell"]]
    return table


def join_levels(levels: list[dict[str, np.ndarray]], altitudes) -> ViewTable:
    """The view table of the per-level tables of :func:`level_table`."""
    cols = {k: (np.concatenate([t[k] for t in levels]) if levels else np.zeros(0)).astype(dtype)
            for k, dtype in VIEW_FIELDS.items()}
    return ViewTable(cols, tuple(altitudes))


def _sites(sim, cfg, seed: int, region, labels: np.ndarray, k: int, seen: np.ndarray) -> SiteTable:
    """TRUTH of touchdowns at and around every k x k site of landable prior cells inside ``region``,
    and of the site's cells, as the world is now, in the drone's frame of navigation bias ``seen``
    (3,) m (each site where its ground truly lies: that bias away from where the grid puts it)."""
    from landsite.labels import BY_NAME
    from landsite.mission.sites import block_all
    from landsite.world.truth import cells_safe, region_truth

    g = sim.grid
    landable = np.isin(labels.reshape(g.shape), [BY_NAME[n].id for n in SITE_LABELS])
    x0, x1, y0, y1 = region
    cx, cy = g.centres()
    landable &= (cx >= x0) & (cx < x1) & (cy >= y0) & (cy < y1)
    i0, j0 = np.nonzero(block_all(landable, k))
    xs, ys = g.cell_centre(i0 + (k - 1) / 2.0, j0 + (k - 1) / 2.0)
    px = np.atleast_1d(xs)[:, None] + TOUCHDOWN_OFFSETS[None, :, 0] - seen[0]
    py = np.atleast_1d(ys)[:, None] + TOUCHDOWN_OFFSETS[None, :, 1] - seen[1]
    safe = region_truth(sim.city, px, py, cfg.flight.drone_radius, cfg.truth).safe.reshape(px.shape)
    to_world = np.eye(4)
    to_world[:3, 3] = -np.asarray(seen, dtype=np.float64)
    cells = np.flatnonzero(landable)
    cell_safe = np.zeros(g.size, dtype=bool)
    cell_safe[cells] = cells_safe(sim.city, g, cells, cfg.truth, to_world)
    clear = np.nonzero(block_all(cell_safe.reshape(g.shape), k))
    site_clear = np.zeros(g.shape, dtype=bool)
    site_clear[clear] = True
    return SiteTable(np.full(i0.size, seed), i0, j0, safe, site_clear[i0, j0], k)


def save_city(path, views: ViewTable, sites: dict[int, SiteTable], delay_s: float = 0.0) -> None:
    """Write one city's calibration data (``.npz``, no pickle) atomically: its views, its site tables
    by size, and the touchdown delay they were judged at."""
    from landsite.files import atomic_path

    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        tables = {f"site{k}_{f}": getattr(t, f) for k, t in sites.items() for f in SiteTable.FIELDS}
        np.savez_compressed(fh, format=np.array(CITY_FORMAT), altitudes=np.array(views.altitudes),
                            delay_s=np.array(float(delay_s)), sizes=np.array(sorted(sites)), **views.columns,
                            **tables)


def load_city(path) -> tuple[ViewTable, dict[int, SiteTable], float]:
    """Read one city's calibration data written by :func:`save_city`: views, site tables by size, and
    the touchdown delay (s)."""
    from landsite.errors import FileFormatError

    again = "delete it to collect that city again"
    try:
        with np.load(path, allow_pickle=False) as z:
            version = int(z["format"]) if "format" in z.files else 1
            if version == CITY_FORMAT:
                views = ViewTable({k: z[k] for k in VIEW_FIELDS}, tuple(float(a) for a in z["altitudes"]))
                sites = {int(k): SiteTable(*(z[f"site{int(k)}_{f}"] for f in SiteTable.FIELDS), int(k))
                         for k in z["sizes"]}
                delay = float(z["delay_s"])
    except (OSError, ValueError, KeyError, EOFError) as exc:
        raise FileFormatError(f"calibration data {str(path)!r} is unreadable ({exc}); {again}") from None
    if version != CITY_FORMAT:
        raise FileFormatError(f"calibration data {str(path)!r} was collected by another version of landsite "
                              f"(format {version}; this one reads {CITY_FORMAT}); {again}")
    return views, sites, delay
