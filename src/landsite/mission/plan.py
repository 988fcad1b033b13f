"""What the planner works from and what it hands out: its spec (every number and map it needs, no
simulator and no truth), the capture points it asks for and the sites it weighs.

:class:`PlannerSpec` is built from a configuration by :meth:`PlannerSpec.from_config`;
:func:`survey_level` picks the level a drone surveys from at its altitude; :class:`Capture` and
:class:`Site` are what :class:`landsite.mission.planner.MissionPlanner` plans and declares.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from landsite.belief.decision import SiteModel
from landsite.errors import InputError
from landsite.grid import Grid
from landsite.levels import check_altitudes
from landsite.mission.geometry import CAPTURE_YAW, destination, site_cells, travel_time
from landsite.sensing.camera import Intrinsics


@dataclass(frozen=True)
class PlannerSpec:
    """Everything the planner needs, as plain numbers and arrays (no simulator, no truth).

    Attributes
    ----------
    grid : Grid
    obstacle_height : (rows, cols) float
        Prior DSM heights (m): the planner's obstacle map.
    intrinsics : Intrinsics
    levels : tuple of float
        Altitudes h_1 > ... > h_L (m) under the ceiling; the last is the confirm level.
    level_budget_s : tuple of float
        Flight-time budget of one batch at each level (s).
    kappa, tau_feasible : float
    risk : float
        A site is declared only when its declared probability (``declare_on``) is at least 1 - risk.
    footprint_model : SiteModel
        The map from a site's union bound to P(touchdown footprint safe).
    k : int
        Site edge (cells).
    time_budget_s, energy_budget_j : float
        Totals after which the mission is aborted (s, J).
    destination : (float, float)
        (x, y) m.
    search_radius : float or None
        Radius of the first search region (m); None: the inscribed radius of one survey image.
    widen_factor : float
        Each widening multiplies the radius by this, until the region holds the whole area.
    distance_cost : float
        Seconds of expected flight a metre of distance from the destination is worth (s/m).
    transit_margin : float
        Height (m) kept above the tallest obstacle on a transit or under a capture.
    clearance_radius : float
        Horizontal radius (m) around the drone kept clear of obstacles (drone + margin).
    overlap : float
        Footprint overlap fraction.
    speed_h, speed_v, dwell_s : float
        Horizontal and vertical speeds (m/s) and time per capture (s), for the time estimates.
    level_tolerance : float
        A drone within this of a level (m) surveys from it without climbing (``sensing.level_tolerance``).
    survey_mask : (rows, cols) bool, optional
        Cells worth surveying: those a success at the survey level would make feasible. None: all.
    sensed_tolerance : float
        A sensed surface height raises the obstacle map only where it tops it by more than this (m).
    clear_model : SiteModel or None
        The map from a site's union bound to P(site clear), every cell truly safe at the touchdown
        (None: not measured; P(site clear) is then not given, and ``declare_on`` must be footprint).
    declare_on : {"footprint", "site"}
        Which of the two numbers is declared, ranked by and held to the risk.
    direct_confirm : bool
        A surveyed site whose confirm trial alone would declare it goes to the confirm level next
        (False: every site descends level by level).
    """

    grid: Grid
    obstacle_height: np.ndarray
    intrinsics: Intrinsics
    levels: tuple[float, ...]
    level_budget_s: tuple[float, ...]
    kappa: float
    tau_feasible: float
    risk: float
    footprint_model: SiteModel
    k: int
    time_budget_s: float
    energy_budget_j: float
    destination: tuple[float, float]
    search_radius: float | None
    widen_factor: float
    distance_cost: float
    transit_margin: float
    clearance_radius: float
    overlap: float
    speed_h: float
    speed_v: float
    dwell_s: float
    level_tolerance: float
    survey_mask: np.ndarray | None = None
    sensed_tolerance: float = 0.0
    clear_model: SiteModel | None = None
    declare_on: str = "footprint"
    direct_confirm: bool = True

    def __post_init__(self) -> None:
        g = self.grid
        a = np.asarray(self.obstacle_height, dtype=np.float64)
        if a.shape != g.shape or not np.all(np.isfinite(a)):
            raise InputError(f"obstacle_height must be finite with the grid's shape {g.shape}, got {a.shape}")
        object.__setattr__(self, "obstacle_height", a)
        if self.survey_mask is not None:
            sm = np.asarray(self.survey_mask)
            if sm.shape != g.shape or sm.dtype != bool:
                raise InputError(f"survey_mask must be bool with the grid's shape {g.shape}, got "
                                 f"{sm.dtype} {sm.shape}")
        lv = check_altitudes(self.levels, name="the planner's levels")
        object.__setattr__(self, "levels", lv)
        if len(self.level_budget_s) != len(lv):
            raise InputError(f"level_budget_s needs one value per level ({len(lv)}), got "
                             f"{self.level_budget_s!r}")
        for name in ("kappa", "tau_feasible", "risk"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise InputError(f"{name} must be in (0, 1), got {getattr(self, name)!r}")
        if not isinstance(self.footprint_model, SiteModel):
            raise InputError(f"footprint_model must be a SiteModel, got "
                             f"{type(self.footprint_model).__name__}")
        if self.clear_model is not None and not isinstance(self.clear_model, SiteModel):
            raise InputError(f"clear_model must be a SiteModel or None, got "
                             f"{type(self.clear_model).__name__}")
        if self.declare_on not in DECLARED:
            raise InputError(f"declare_on must be one of {', '.join(DECLARED)}, got {self.declare_on!r}")
        if self.declare_on == "site" and self.clear_model is None:
            raise InputError("declare_on 'site' needs a clear_model (the measured map to P(site clear))")
        if not (isinstance(self.k, int) and self.k >= 1):
            raise InputError(f"site edge k must be a positive integer, got {self.k!r}")
        if self.search_radius is not None and not self.search_radius > 0:
            raise InputError(f"search_radius must be > 0 m or None, got {self.search_radius!r}")
        if not self.widen_factor > 1.0:
            raise InputError(f"widen_factor must be > 1, got {self.widen_factor!r}")
        for name in ("speed_h", "speed_v"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name} must be > 0 m/s, got {getattr(self, name)!r}")
        for name in ("sensed_tolerance", "distance_cost"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"{name} must be a finite number >= 0, got {v!r}")

    @classmethod
    def from_config(cls, cfg, grid: Grid, obstacle_height: np.ndarray, levels,
                    survey_mask: np.ndarray | None = None) -> PlannerSpec:
        """The spec of a :class:`~landsite.config.Config` over ``grid``, flying ``levels``
        (:class:`~landsite.levels.Level` objects, already under the ceiling)."""
        m, fl, cam = cfg.mission, cfg.flight, cfg.camera
        k = site_cells(fl.drone_radius, m.clearance_margin, grid.cell_size)
        footprint, clear = m.site_maps(k)
        return cls(
            grid=grid, obstacle_height=obstacle_height,
            intrinsics=Intrinsics.from_hfov(cam.width, cam.height, math.radians(cam.hfov_deg)),
            levels=tuple(lv.altitude for lv in levels), level_budget_s=tuple(lv.budget_s for lv in levels),
            kappa=m.kappa, tau_feasible=m.tau_feasible, risk=m.risk,
            footprint_model=SiteModel(footprint), k=k,
            time_budget_s=m.time_budget_s, energy_budget_j=m.energy_budget_j,
            destination=destination(cfg, grid), search_radius=m.search_radius,
            widen_factor=m.widen_factor, distance_cost=m.distance_cost_s_per_m,
            transit_margin=m.transit_margin, clearance_radius=fl.drone_radius + m.clearance_margin,
            overlap=m.footprint_overlap, speed_h=fl.max_horizontal_speed, speed_v=fl.max_vertical_speed,
            dwell_s=fl.capture_time, level_tolerance=cfg.sensing.level_tolerance, survey_mask=survey_mask,
            sensed_tolerance=cfg.sensing.obstacle_tolerance,
            clear_model=None if clear is None else SiteModel(clear),
            declare_on=m.declare_on, direct_confirm=m.direct_confirm,
        )

    def probabilities(self, union) -> tuple[np.ndarray, np.ndarray | None]:
        """P(touchdown footprint safe) and P(site clear) of sites of union bound ``union`` (None: the
        latter not measured)."""
        clear = None if self.clear_model is None else self.clear_model.probability(union)
        return self.footprint_model.probability(union), clear

    @property
    def declared_name(self) -> str:
        """The declared probability by name: P(touchdown footprint safe) or P(site clear)."""
        return DECLARED_NAMES[self.declare_on]

    def declared(self, union) -> np.ndarray:
        """The probability :attr:`declare_on` names, of sites of union bound ``union``."""
        model = self.footprint_model if self.declare_on == "footprint" else self.clear_model
        return model.probability(union)

    @property
    def confirm(self) -> int:
        """Index of the confirm level."""
        return len(self.levels) - 1

    def travel_s(self, horizontal_m, vertical_m):
        """Estimated flight time (s) of ``horizontal_m`` m across and ``vertical_m`` m up or down at
        the mission's speeds (:func:`~landsite.mission.geometry.travel_time`; arrays broadcast)."""
        return travel_time(horizontal_m, vertical_m, self.speed_h, self.speed_v)

    def survey_level(self, altitude: float) -> int:
        """The survey level for a drone at ``altitude`` (m) (:func:`survey_level`)."""
        return survey_level(self.levels, altitude, self.level_tolerance)


def survey_level(levels, altitude: float, tolerance: float) -> int:
    """Index of the survey level among ``levels`` (m, decreasing) for a drone at ``altitude`` (m): the
    highest level it reaches without climbing (within ``tolerance`` m, ``sensing.level_tolerance``:
    a frame there still belongs to the level), else the lowest level (the drone is below every
    level)."""
    for n, h in enumerate(levels):
        if h <= altitude + tolerance:
            return n
    return len(levels) - 1


@dataclass(frozen=True)
class Capture:
    """One capture point: where (m), at which level (index) and why."""

    x: float
    y: float
    z: float
    level: int
    purpose: str  # "survey", "descend", "confirm"

    @property
    def position(self) -> np.ndarray:
        """(3,) m."""
        return np.array([self.x, self.y, self.z])

    @property
    def yaw(self) -> float:
        """Yaw (rad) of the capture."""
        return CAPTURE_YAW

    def as_dict(self) -> dict:
        """Plain JSON-able fields."""
        return {"x": self.x, "y": self.y, "z": self.z, "level": self.level, "purpose": self.purpose}


#: What a descent may declare a site on (``mission.declare_on``), and the probability each names.
DECLARED_NAMES = {"footprint": "P(touchdown footprint safe)", "site": "P(site clear)"}
DECLARED = tuple(DECLARED_NAMES)


@dataclass
class Site:
    """A k x k block of cells: south-west cell (i0, j0), its centre (m), the declared probability
    (``score``: the one ``declare_on`` names), its union bound, its cells' lowest Pr(K > kappa), and
    both probabilities by name: P(touchdown footprint safe) and P(site clear)."""

    i0: int
    j0: int
    k: int
    x: float
    y: float
    score: float
    union_bound: float
    min_exceedance: float
    p_footprint: float
    p_clear: float | None

    def cells(self) -> tuple[np.ndarray, np.ndarray]:
        """(k * k,) row and column indices of the block."""
        i, j = np.meshgrid(np.arange(self.i0, self.i0 + self.k), np.arange(self.j0, self.j0 + self.k),
                           indexing="ij")
        return i.ravel(), j.ravel()

    def touchdown_cells(self, cols: int) -> np.ndarray:
        """Flat indices (grid of ``cols`` columns) of the cells under the touchdown point, the site's
        centre: its centre cell for an odd edge k, the four around the centre for an even one."""
        lo, hi = (self.k - 1) // 2, self.k // 2
        i, j = np.meshgrid(np.arange(self.i0 + lo, self.i0 + hi + 1),
                           np.arange(self.j0 + lo, self.j0 + hi + 1), indexing="ij")
        return (i * cols + j).ravel()

    def as_dict(self) -> dict:
        """Plain JSON-able fields."""
        return {"i0": self.i0, "j0": self.j0, "k": self.k, "x": self.x, "y": self.y, "score": self.score,
                "union_bound": self.union_bound, "min_exceedance": self.min_exceedance,
                "p_footprint": self.p_footprint, "p_clear": self.p_clear}
