"""The embedded simulator: the procedural city, its ray-cast camera, transients and the flight model.

:class:`EmbeddedSimulator` implements :class:`~landsite.mission.simulator.Simulator` with no external
program. One instance holds one city (``seed``); ``reset(seed)`` starts a mission whose randomness
(navigation error, sensor noise) comes from its own seed, with the transients back at time 0.

* ``wait(seconds)`` hovers in place: the drone waiting for its flight computer, which
  ``flight.processing_latency_s`` charges before each decision that needs a frame.
* ``capture()`` hovers ``flight.capture_time`` s, moves the transients to the current time, refreshes
  the renderer where they moved, renders at the TRUE pose, and returns a Frame that carries the
  navigation's (noisy) pose and transform only.
* ``truth(frame)`` recovers the true pose of that capture from a private record (keyed by
  ``frame_id`` and checked against the frame's transform and timestamp) and returns the renderer's
  class coverage with the transients where they were at that capture.
* ``land(position)`` flies to above ``position`` at the current altitude and descends; its report
  carries the true touchdown point, no verdict.
* ``touchdown_truth(report)`` is TRUTH for the evaluator only: the verdict of
  :mod:`landsite.world.truth` on the true footprint of the last touchdown, with the transients where
  they were at touchdown.
* ``cells_truth(cells, t)`` is TRUTH for the evaluator (and the omniscient strategy) only: the
  verdict of :func:`landsite.world.truth.cells_safe` on belief-grid cells in the drone's frame at
  mission time ``t`` (each cell judged where its ground truly lies, the navigation's position bias
  of that moment away from where the grid puts it), with the transients where they were then.
* ``view_truth(frame, cells)`` is TRUTH for the calibration only: the cells as ``frame`` saw them,
  judged where the frame's pixels of them truly saw the ground (through the capture's true pose),
  with the transients where they were at the capture.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from landsite.config import Config, load_config
from landsite.errors import ConfigError, InputError, SimulatorError
from landsite.grid import Grid
from landsite.labels import label_id
from landsite.mission.simulator import FlightReport, TouchdownReport
from landsite.sensing.camera import Frame, Intrinsics, Mount, camera_to_world
from landsite.validate import finite_number, finite_vector
from landsite.world.city import City
from landsite.world.depth_sensor import DepthSensor
from landsite.world.flight import FlightModel, Leg
from landsite.world.truth import (
    FOOTPRINT_TESTS,
    FootprintTruth,
    RegionTruth,
    cells_region_truth,
    drone_frame_positions,
    footprint_truth,
    ground_in_drone_frame,
    hazards_in,
    region_truth,
)

#: The label a depth sensor gets no return from (``depth.water_dropout``).
WATER = label_id("water")
#: Truth coverages kept for the most recent frames (each is C x H x W float32).
_TRUTH_CACHE = 2


@dataclass(frozen=True)
class _Capture:
    """Private record of one capture: what truth needs, and what identifies the frame."""

    t_true: np.ndarray
    t_nav: np.ndarray
    timestamp: float

    @property
    def nav_to_true(self) -> np.ndarray:
        """(4, 4): where a point the navigation puts at p truly is (T_true inv(T_nav))."""
        return self.t_true @ np.linalg.inv(self.t_nav)


def belief_grid(city: City, cfg: Config) -> Grid:
    """The belief grid over the city area: ``grid.cell_size`` cells from the city's origin.

    Raises :class:`ConfigError` unless a cell is a whole number of texels and the area a whole
    number of cells.
    """
    try:
        return city.grid.coarsen(cfg.grid.cell_size)[0]
    except InputError as exc:
        raise ConfigError(f"grid.cell_size = {cfg.grid.cell_size:g} m does not tile the city: "
                          f"{exc}") from None


class EmbeddedSimulator:
    """The procedural-city simulator (see the module docstring).

    Parameters
    ----------
    cfg : Config, optional
        The whole configuration (defaults if None): ``city``, ``render``, ``camera``, ``grid``,
        ``flight`` and ``truth`` sections are used.
    seed : int
        Seed of the city (``landsite.world.city.load_city``) and of the first mission.
    city : City, optional
        A ready world (e.g. a hand-built one) instead of the seeded city.
    transients : object with ``advance(city, t) -> boxes``, optional
        Moving objects of ``city`` (positions a function of time alone); default
        ``city.transients`` (none for a hand-built city).
    truth_at_capture : bool
        Also compute each capture's truth coverage in the same ray cast, kept for :meth:`truth`
        (for the oracle sensor, which asks for the truth of every frame: one cast instead of two).

    Attributes
    ----------
    city : City, the true world (for tests and the evaluator; never for mission code)
    grid : Grid, the belief grid over the area
    intrinsics : Intrinsics
    mount : Mount, the nadir camera mount
    """

    def __init__(self, cfg: Config | None = None, seed: int = 0, *, city: City | None = None,
                 transients=None, truth_at_capture: bool = False) -> None:
        from landsite.world.render import Renderer

        self.cfg = load_config() if cfg is None else cfg
        if not isinstance(self.cfg, Config):
            raise InputError(f"cfg must be a landsite Config, got {type(self.cfg).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
            raise InputError(f"seed must be an integer, got {seed!r}")
        self.seed = int(seed)
        cache_dir = None  # the layers of a seeded city are cached beside it
        if city is None:
            from landsite.world.cache import cache_dir as world_cache_dir
            from landsite.world.city import load_city

            city = load_city(self.seed, self.cfg)
            cache_dir = world_cache_dir()
        elif not isinstance(city, City):
            raise InputError(f"city must be a landsite City, got {type(city).__name__}")
        self.city = city
        self.transients = city.transients if transients is None else transients
        self.grid = belief_grid(city, self.cfg)
        cam = self.cfg.camera
        self.intrinsics = Intrinsics.from_hfov(cam.width, cam.height, math.radians(cam.hfov_deg))
        self.mount = Mount()
        self.renderer = Renderer(city, self.cfg.render, cache_dir=cache_dir)
        self.truth_at_capture = bool(truth_at_capture)
        self._world_time = 0.0
        self._prior = None
        self._records: dict[int, _Capture] = {}
        self._truths: OrderedDict[int, np.ndarray] = OrderedDict()
        self._touchdown: TouchdownReport | None = None
        self.reset(self.seed)

    # -- state ---------------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Mission clock (s) since the last reset."""
        return self.flight.time

    @property
    def position(self) -> np.ndarray:
        """(3,) the navigation's position (m): where the drone believes it is."""
        return self.flight.commanded.copy()

    @property
    def odometry(self) -> tuple[float, float, float]:
        """(flight time s, path length m, energy J) since the last reset."""
        return self.flight.time, self.flight.distance, self.flight.energy

    @property
    def frames(self) -> int:
        """Number of captures since the last reset."""
        return self._next_id

    def prior_map(self):
        """The operator's prior map (``landsite.prior.PriorMap``) at the belief grid."""
        if self._prior is None:
            from landsite.world.prior_map import operator_prior_map

            self._prior = operator_prior_map(self.city, self.cfg)
        return self._prior

    # -- world time ----------------------------------------------------------------------------

    def _world_at(self, t: float) -> None:
        """Move the transients to time ``t`` (s) and refresh the renderer where they moved."""
        if self.transients is None or t == self._world_time:
            return
        boxes = self.transients.advance(self.city, t)
        self.renderer.update(boxes)
        self._world_time = t

    def _require_flying(self) -> None:
        if self.flight.crashed:
            raise SimulatorError("the drone has crashed; reset the simulator")
        if self.flight.landed:
            raise SimulatorError("the drone has landed; reset the simulator")

    # -- the protocol --------------------------------------------------------------------------

    def reset(self, seed: int) -> None:
        """Start a new mission: clock 0, transients at time 0, drone at the configured start.

        The navigation error and the sensor noise are drawn from ``seed`` alone, so two missions
        from the same seed and the same commands are identical. Raises :class:`GeometryError` if the
        start (``flight.start_x``, ``start_y``, ``start_altitude``; the area centre by default) is
        inside an object.
        """
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
            raise InputError(f"seed must be an integer, got {seed!r}")
        nav_ss, render_ss = np.random.SeedSequence(int(seed)).spawn(2)
        self._render_rng = np.random.default_rng(render_ss)
        self.depth_sensor = DepthSensor(self.cfg.depth, int(seed))
        if self.transients is not None:
            self._world_time = math.nan  # force the transients back to t = 0
        self._world_at(0.0)
        fc = self.cfg.flight
        x_min, y_min, x_max, y_max = self.city.grid.bounds
        x = 0.5 * (x_min + x_max) if fc.start_x is None else fc.start_x
        y = 0.5 * (y_min + y_max) if fc.start_y is None else fc.start_y
        if not self.city.grid.contains(x, y):
            raise ConfigError(f"flight start ({x}, {y}) m lies outside the city area {self.city.grid.bounds}")
        self.flight = FlightModel(self.city, fc, np.random.default_rng(nav_ss), [x, y, fc.start_altitude])
        self._next_id = 0
        self._records.clear()
        self._truths.clear()
        self._touchdown = None

    def _report(self, leg: Leg) -> FlightReport:
        hit = None if leg.collision_at is None else tuple(float(v) for v in leg.collision_at)
        return FlightReport(time=leg.duration, distance=leg.distance, energy=leg.energy,
                            collision=leg.collision, collision_at=hit, timestamp=self.flight.time,
                            position=tuple(float(v) for v in self.flight.commanded))

    def fly_to(self, position, yaw: float | None = None) -> FlightReport:
        """Fly straight to ``position`` (3,) m, turning to ``yaw`` rad (None keeps the heading).

        The true path is checked against the true DSM as it is at the start of the flight; a hit is
        reported (``collision``) and ends the mission. A target at or below the ground raises
        :class:`GeometryError`.
        """
        self._require_flying()
        self._world_at(self.flight.time)
        return self._report(self.flight.fly_to(position, yaw))

    def wait(self, seconds: float) -> FlightReport:
        """Hover in place ``seconds`` s: the drone waiting for its flight computer
        (:mod:`landsite.mission.latency`, ``flight.processing_latency_s``). The clock, the energy,
        the navigation error and the world's transients move on; a collision while hovering is
        reported, as by ``fly_to``."""
        self._require_flying()
        seconds = finite_number("wait (s)", seconds)
        if seconds < 0:
            raise InputError(f"wait must be >= 0 s, got {seconds!r}")
        report = self._report(self.flight.hover(seconds))
        self._world_at(self.flight.time)
        return report

    def place(self, position, yaw: float = 0.0) -> None:
        """Put the drone at the TRUE ``position`` (3,) m with ``yaw`` rad, without flying (CLI, figures).

        Raises :class:`GeometryError` for a position outside the flight envelope (over the area, in
        (0, ``flight.max_altitude``] m) or inside a building or any other object of the DSM.
        """
        self._require_flying()
        self._world_at(self.flight.time)
        p = finite_vector("position", position, 3)
        yaw = finite_number("yaw", yaw)
        self.flight.check_free(p, "camera position")
        self.flight.commanded = p + self.flight.nav.bias
        self.flight.yaw = yaw

    def capture(self) -> Frame:
        """Hover ``flight.capture_time`` s, then capture one RGB-D frame at the current pose.

        The image is rendered at the true pose; the Frame carries the navigation's pose and
        camera-to-world transform, and no truth. Raises :class:`SimulatorError` after a landing or a
        collision (also one while hovering), :class:`GeometryError` for a camera inside an object.
        """
        self._require_flying()
        leg = self.flight.hover(self.cfg.flight.capture_time)
        if leg.collision:
            raise SimulatorError(f"collision while hovering for a capture at {leg.collision_at.tolist()}")
        t = self.flight.time
        self._world_at(t)
        t_true = camera_to_world(self.flight.true_pose(), self.mount)
        cov = None
        if self.truth_at_capture or not self.depth_sensor.exact:  # the depth sensor reads the water
            rgb, depth, cov = self.renderer.render_with_coverage(t_true, self.intrinsics, self._render_rng)
        else:
            rgb, depth = self.renderer.render(t_true, self.intrinsics, self._render_rng)
        if not self.depth_sensor.exact:
            from landsite.world.render import majority_label

            depth = self.depth_sensor.measure(depth, rgb, majority_label(cov) == WATER, self._next_id)
        nav = self.flight.nav_pose()
        t_nav = camera_to_world(nav, self.mount)
        frame = Frame(rgb=rgb, depth=depth, t_world_camera=t_nav, intrinsics=self.intrinsics,
                      timestamp=t, altitude=float(t_nav[2, 3]), pose=nav, mount=self.mount,
                      frame_id=self._next_id)
        self._records[self._next_id] = _Capture(t_true, frame.t_world_camera.copy(), t)
        if cov is not None and self.truth_at_capture:
            self._keep_truth(self._next_id, cov)
        self._next_id += 1
        return frame

    def truth(self, frame: Frame) -> np.ndarray:
        """(C, H, W) float32 true class coverage of the pixels of ``frame`` (evaluator, oracle only).

        Computed at the frame's true pose with the transients where they were at that capture.
        Raises :class:`SimulatorError` for a frame this simulator did not capture since its last reset.
        """
        rec = self._record(frame)
        cached = self._truths.get(frame.frame_id)
        if cached is not None:
            self._truths.move_to_end(frame.frame_id)
            return cached.copy()
        now = self._world_time
        self._world_at(rec.timestamp)
        try:
            cov = self.renderer.coverage(rec.t_true, frame.intrinsics)
        finally:
            self._world_at(now)
        self._keep_truth(frame.frame_id, cov)
        return cov.copy()

    def drone_frame_cell(self, frame: Frame, x: float, y: float) -> int:
        """TRUTH (experiments only): the belief-grid cell (flat id, -1 outside) in which ``frame`` put
        its pixels of the true ground point (x, y) m (:func:`landsite.world.truth.ground_in_drone_frame`)."""
        rec = self._record(frame)
        dx, dy = ground_in_drone_frame(rec.nav_to_true, x, y)
        return int(self.grid.world_to_flat(dx, dy))

    def _record(self, frame: Frame) -> _Capture:
        """The private record of a frame this simulator captured since its last reset."""
        if not isinstance(frame, Frame):
            raise InputError(f"truth needs a Frame, got {type(frame).__name__}")
        rec = self._records.get(frame.frame_id)
        if (rec is None or rec.timestamp != frame.timestamp
                or not np.array_equal(rec.t_nav, frame.t_world_camera)):
            raise SimulatorError(f"frame {frame.frame_id} was not captured by this simulator since its "
                                 "last reset")
        return rec

    def _keep_truth(self, frame_id: int, cov: np.ndarray) -> None:
        self._truths[frame_id] = cov
        while len(self._truths) > _TRUTH_CACHE:
            self._truths.popitem(last=False)

    def land(self, position) -> TouchdownReport:
        """Fly to above ``position`` (x, y) m at the current altitude, descend and touch down.

        The touchdown point is where the navigation error puts the drone. The report holds no verdict
        (the evaluator asks :meth:`touchdown_truth`).
        """
        xy = finite_vector("land position", position, 2)
        self._require_flying()
        self._world_at(self.flight.time)
        t0, d0, e0 = self.odometry
        leg = self.flight.fly_to([xy[0], xy[1], self.flight.commanded[2]])
        if leg.collision:
            cx, cy, cz = (float(v) for v in leg.collision_at)
            t1, d1, e1 = self.odometry
            self._touchdown = TouchdownReport(
                commanded=(float(xy[0]), float(xy[1])), touchdown=(cx, cy, cz),
                error=math.hypot(cx - xy[0], cy - xy[1]), time=t1 - t0, distance=d1 - d0,
                energy=e1 - e0, timestamp=t1, collision=True)
            return self._touchdown
        self._world_at(self.flight.time)
        down = self.flight.descend()
        self._world_at(self.flight.time)
        tx, ty, tz = (float(v) for v in down.end)
        t1, d1, e1 = self.odometry
        self._touchdown = TouchdownReport(
            commanded=(float(xy[0]), float(xy[1])), touchdown=(tx, ty, tz),
            error=math.hypot(tx - xy[0], ty - xy[1]), time=t1 - t0, distance=d1 - d0, energy=e1 - e0,
            timestamp=t1, collision=False)
        return self._touchdown

    def touchdown_truth(self, touchdown) -> FootprintTruth:
        """TRUTH (evaluator only): :func:`landsite.world.truth.footprint_truth` at the last touchdown.

        ``touchdown`` is the report of the last :meth:`land` since the reset, or its true touchdown
        point (x, y, z) m; the footprint is the square of half-size ``flight.drone_radius`` there, with
        the transients where they were at touchdown. Raises :class:`SimulatorError` when the drone has
        not touched down since the reset, when the approach collided (no footprint), or for a point
        that is not the touchdown: this is no general truth oracle.
        """
        td = self._touchdown
        if td is None:
            raise SimulatorError("touchdown_truth: the drone has not landed since the last reset")
        if td.collision:
            raise SimulatorError(f"touchdown_truth: the landing approach collided at {td.touchdown}; "
                                 "there is no touchdown footprint")
        point = touchdown.touchdown if isinstance(touchdown, TouchdownReport) else touchdown
        p = finite_vector("touchdown point", point, 3)
        if not np.allclose(p, td.touchdown, rtol=0.0, atol=1e-9):
            raise SimulatorError(f"touchdown_truth: {p.tolist()} is not the touchdown point "
                                 f"{list(td.touchdown)} of the last landing")
        now = self._world_time
        self._world_at(td.timestamp)
        try:
            return footprint_truth(self.city, td.touchdown[0], td.touchdown[1], self.cfg.flight.drone_radius,
                                   self.cfg.truth)
        finally:
            self._world_at(now)

    def cells_truth(self, cells, timestamp: float, tests: bool = False) -> np.ndarray | dict[str, np.ndarray]:
        """TRUTH (evaluator only): (n,) bool, each belief-grid cell (flat ids) truly safe at time ``t``;
        with ``tests``, each truth test's (n,) bool by name instead (:data:`FOOTPRINT_TESTS`), and
        ``hazards``: per cell, the :data:`~landsite.world.truth.HAZARDS` on it.

        The cells are those of the drone's frame at ``timestamp``: each is judged where its ground
        truly lies then, the navigation's position bias away from where the grid puts it (where the
        drone lands when it aims at it). ``timestamp`` is a mission time (s) since the reset, at most
        the clock now: the transients are put back where they were then. Raises
        :class:`InputError` for a cell outside the grid or a time outside [0, ``time``].
        """
        truth = self._judged("cells_truth", timestamp, lambda to_world: cells_region_truth(
            self.city, self.grid, cells, self.cfg.truth, to_world))
        return _verdicts(truth, tests)

    def square_truth(self, x: float, y: float, half_size: float, timestamp: float, tests: bool = False):
        """TRUTH (evaluator only): the square of half-size ``half_size`` m centred at (``x``, ``y``) m
        of the drone's frame (a planner's own landing patch) at time ``timestamp``, judged as
        :meth:`cells_truth` judges a cell: (1,) bool, or with ``tests`` each test's (1,) bool and the
        hazards."""
        xy = finite_vector("square_truth centre (m)", (x, y), 2)
        half = finite_number("square_truth half_size (m)", half_size)
        if not half > 0:
            raise InputError(f"square_truth: half_size must be > 0 m, got {half!r}")
        truth = self._judged("square_truth", timestamp, lambda to_world: region_truth(
            self.city, *drone_frame_positions(to_world, xy[:1], xy[1:]), half, self.cfg.truth))
        return _verdicts(truth, tests)

    def seen_ground(self, x: float, y: float, timestamp: float) -> tuple[float, float]:
        """TRUTH (evaluator only): the true ground point (x, y) m that the drone's last view at or
        before mission time ``timestamp`` s put at (``x``, ``y``) m of the belief grid's frame: through
        that capture's true and navigation poses (its position bias and attitude error;
        :func:`~landsite.world.truth.drone_frame_positions`), or, before any capture, the navigation's
        position bias then. Where a drone that aimed there after that view should come down.
        Raises :class:`InputError` for a time outside [0, ``time``]."""
        xy = finite_vector("seen_ground point (m)", (x, y), 2)
        t = finite_number("seen_ground timestamp (s)", timestamp)
        if not 0.0 <= t <= self.time + 1e-9:
            raise InputError(f"seen_ground: timestamp {t:g} s is outside the mission so far "
                             f"[0, {self.time:g}] s")
        seen = [rec for rec in self._records.values() if rec.timestamp <= t + 1e-9]
        if seen:
            to_world = max(seen, key=lambda rec: rec.timestamp).nav_to_true
        else:
            to_world = np.eye(4)
            to_world[:3, 3] = -self.flight.bias_at(min(t, self.time))
        px, py = drone_frame_positions(to_world, xy[0], xy[1])
        return float(px), float(py)

    def _judged(self, what: str, timestamp: float, judge) -> RegionTruth:
        """``judge(to_world)`` with the transients where they were at ``timestamp`` and the drone's
        frame of that moment (its navigation bias then)."""
        t = finite_number(f"{what} timestamp (s)", timestamp)
        if not 0.0 <= t <= self.time + 1e-9:
            raise InputError(f"{what}: timestamp {t:g} s is outside the mission so far [0, {self.time:g}] s")
        to_world = np.eye(4)
        to_world[:3, 3] = -self.flight.bias_at(min(t, self.time))
        now = self._world_time
        self._world_at(float(t))
        try:
            return judge(to_world)
        finally:
            self._world_at(now)

    def view_truth(self, frame: Frame, cells) -> RegionTruth:
        """TRUTH (calibration only): the tests of belief-grid cells (flat ids) as ``frame`` saw them.

        Each cell is judged where the frame's pixels of it truly saw the ground: its square moved by
        the capture's true camera-to-world transform times the inverse of the navigation's
        (:func:`landsite.world.truth.drone_frame_positions`), with the transients where they were at
        the capture. Raises :class:`SimulatorError` for a frame this simulator did not capture since
        its last reset.
        """
        rec = self._record(frame)
        now = self._world_time
        self._world_at(rec.timestamp)
        try:
            return cells_region_truth(self.city, self.grid, cells, self.cfg.truth, rec.nav_to_true)
        finally:
            self._world_at(now)


def _verdicts(truth: RegionTruth, tests: bool):
    """``truth``'s verdict (n,) bool, or with ``tests`` each test's (n,) bool and the hazards."""
    if not tests:
        return truth.safe
    return {**{name: getattr(truth, name) for name in FOOTPRINT_TESTS},
            "hazards": [hazards_in(bits) for bits in truth.labels]}
