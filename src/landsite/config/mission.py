"""The sections of the mission: camera, grid, prior, prior map, truth, flight, mission, sensing."""

from __future__ import annotations

import itertools
import math
from typing import Literal

from pydantic import (
    field_validator,
    model_validator,
)

from landsite.config.base import _SHIPPED, Section, param
from landsite.errors import ConfigError, InputError
from landsite.labels import BY_NAME
from landsite.levels import check_altitudes
from landsite.validate import MAX_IMAGE_PX, check_sensor


class CameraConfig(Section):
    """The downward RGB-D camera (pinhole, square pixels, centred principal point)."""

    width: int = param(640, "px", "image width", ge=16, le=MAX_IMAGE_PX)
    height: int = param(480, "px", "image height", ge=16, le=MAX_IMAGE_PX)
    hfov_deg: float = param(90.0, "deg", "horizontal field of view of the camera", gt=0, lt=180)


class GridConfig(Section):
    """The belief grid laid over the area."""

    cell_size: float = param(2.0, "m", "edge of one square grid cell", gt=0, le=100)


class PriorConfig(Section):
    """The prior map: per-label Beta(alpha, beta) overriding landsite.prior.default_prior_table()."""

    table: dict[str, tuple[float, float]] = param(
        {k: tuple(v) for k, v in _SHIPPED["prior"]["table"].items()}, "", "label name -> [alpha, beta] "
        "(both > 0) overriding the paper's prior of that label (landsite.prior; default: the shipped "
        "calibration's Pr(safe) per label, as the two-point Beta prior of docs/calibration.md)")

    @field_validator("table", mode="before")
    @classmethod
    def _pairs(cls, table):
        """TOML and JSON write a pair as an array: [alpha, beta] -> (alpha, beta)."""
        if isinstance(table, dict):
            return {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
        return table

    @field_validator("table")
    @classmethod
    def _check_table(cls, table: dict[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
        for name, (a, b) in table.items():
            if name not in BY_NAME:
                raise ValueError(f"unknown label name {name!r}; known labels: {', '.join(BY_NAME)}")
            if not all(math.isfinite(v) and v > 0 for v in (a, b)):
                raise ValueError(f"prior of label {name!r} = [{a!r}, {b!r}]: alpha and beta must be "
                                 "finite and > 0")
        return table


class PriorMapConfig(Section):
    """The operator's prior map (landsite.world.prior_map): misregistration and generalisation.

    Besides its staleness (``city.stale_share``); the defaults (all 0) leave the map unchanged."""

    offset_x_m: float = param(0.0, "m", "misregistration: the map's content is shifted this far east "
                              "of the truth (rounded to whole city.texel_m texels; labels and heights)",
                              ge=-100, le=100)
    offset_y_m: float = param(0.0, "m", "misregistration: the map's content is shifted this far north "
                              "of the truth (rounded to whole city.texel_m texels; labels and heights)",
                              ge=-100, le=100)
    generalise_width_m: float = param(0.0, "m", "generalisation: features of open ground (sidewalk, "
                                      "plaza, grass, water) narrower than this are absorbed by their "
                                      "surroundings, as on an operator's map (park paths, planted edges "
                                      "of parking lots, pond shores; 0: none)", ge=0, le=50)
    generalise_area_m2: float = param(0.0, "m^2", "generalisation: features of open ground smaller "
                                      "than this are absorbed by their surroundings (pools, fountains, "
                                      "small lawns; 0: none)", ge=0, le=1e5)


class TruthConfig(Section):
    """Ground truth of "safe to land" (landsite.world.truth): flatness and clearance thresholds."""

    flatness: float = param(0.2, "m", "largest height range (max - min) of the surface inside a safe "
                            "cell or touchdown footprint", ge=0, le=10)
    clearance: float = param(1.0, "m", "smallest horizontal gap between a safe cell or footprint and a "
                             "building, tree, construction or tall object", ge=0, le=50)
    tall_object_height: float = param(2.0, "m", "texels at least this tall need the clearance whatever "
                                      "their label (lamp posts, phone booths, trucks)", gt=0, le=100)


class FlightConfig(Section):
    """The drone's flight: speed limits, power model, navigation error, collision check."""

    max_horizontal_speed: float = param(10.0, "m/s", "horizontal speed limit", gt=0, le=50)
    max_vertical_speed: float = param(3.0, "m/s", "climb and descent speed limit", gt=0, le=20)
    max_yaw_rate_deg: float = param(90.0, "deg/s", "yaw rate limit", gt=0, le=1000)
    hover_power: float = param(250.0, "W", "electrical power in hover", ge=0, le=1e5)
    forward_power_linear: float = param(4.0, "W/(m/s)", "extra power per m/s of horizontal speed",
                                        ge=0, le=1e4)
    forward_power_cubic: float = param(0.05, "W/(m/s)^3", "extra power per (m/s)^3 of horizontal "
                                       "speed (parasitic drag)", ge=0, le=1e3)
    climb_power: float = param(60.0, "W/(m/s)", "extra power per m/s of climb (m g / efficiency); "
                               "descent recovers nothing", ge=0, le=1e4)
    drone_radius: float = param(0.5, "m", "horizontal radius of the drone (rotor tips): collision "
                                "check and touchdown footprint half-size", gt=0, le=10)
    collision_step: float = param(0.1, "m", "sampling step of the collision check along a segment "
                                  "(at most half a texel is used)", gt=0, le=10)
    navigation_noise: bool = param(True, "", "simulate GNSS bias and attitude error (false: the "
                                   "navigation is exact)")
    gnss_sigma: float = param(1.0, "m", "stationary standard deviation of the GNSS bias, per "
                              "horizontal axis", ge=0, le=100)
    gnss_sigma_vertical: float = param(0.5, "m", "stationary standard deviation of the vertical "
                                       "position bias", ge=0, le=100)
    gnss_tau: float = param(300.0, "s", "correlation time of the Gauss-Markov GNSS bias", gt=0, le=1e6)
    attitude_sigma_deg: float = param(0.3, "deg", "standard deviation of the attitude estimate error "
                                      "per axis, drawn per capture", ge=0, le=10)
    capture_time: float = param(0.2, "s", "hover time spent on one capture", ge=0, le=60)
    processing_latency_s: float = param(
        0.12, "s", "the flight computer's time from a capture to the decision it feeds: the embedded "
        "simulator hovers the drone where a decision waits for frames (0: free); default the shipped "
        "pipeline's median capture to decision on 2 cores (python -m benchmarks pipeline)", ge=0, le=60)
    start_altitude: float = param(100.0, "m", "altitude of the drone at reset", gt=0, le=1000)
    max_altitude: float = param(500.0, "m", "ceiling of the flight envelope: no position (start, "
                                "waypoint, capture) may be higher", gt=0, le=10000)
    start_x: float | None = param(None, "m", "x of the drone at reset (unset: the area centre)")
    start_y: float | None = param(None, "m", "y of the drone at reset (unset: the area centre)")


class MissionConfig(Section):
    """The multi-resolution mission (landsite.mission): levels, thresholds, site size, budgets, region."""

    levels: list[float] = param(
        _SHIPPED["mission"]["levels"], "m", "altitudes of the levels, strictly decreasing; "
        "the last is the confirm level, low enough to resolve the smallest hazard; levels above "
        "ceiling_m are not flown")
    ceiling_m: float = param(120.0, "m", "highest altitude a level may be flown at (regulations: 120 m "
                             "in most countries)", gt=0, le=10000)
    hazard_size: float = param(1.0, "m", "edge of the smallest hazard the confirm level must resolve",
                               gt=0, le=100)
    hazard_pixels: float = param(8.0, "px", "pixels across the smallest hazard at the confirm level",
                                 gt=0, le=1000)
    kappa: float = param(0.5, "", "fitness threshold: the belief is about Pr(K > kappa)", gt=0, lt=1)
    tau_feasible: float = param(0.5, "", "a cell stays a candidate while Pr(K > kappa) >= tau_feasible",
                                gt=0, lt=1)
    risk: float = param(0.01, "", "the largest accepted chance that a declared site fails what "
                        "declare_on promises: a site is declared only when that probability reaches "
                        "1 - risk (0.01: at most 1 failure in 100 declared)", gt=0, lt=1)
    declare_on: Literal["footprint", "site"] = param(
        "footprint", "", "what the risk applies to: footprint (P(touchdown footprint safe): the drone's "
        "footprint where it touches down is truly safe) or site (P(site clear): every cell of the "
        "k x k site is truly safe when it touches down)")
    site_calibration: dict[int, list[list[float]]] = param(
        _SHIPPED["mission"]["site_calibration"], "", "site edge k (cells) -> [U, P] knots of "
        "the measured map g from a k x k site's union bound U = 1 - sum_i (1 - Pr(K_i > kappa)) over "
        "its cells to P(touchdown footprint safe) (landsite calibrate fits k = 3 and 5; a site size "
        "without a map is refused; {3 = [[-8, 0], [1, 1]]}: U itself, a bound under any dependence)")
    clear_calibration: dict[int, list[list[float]]] | None = param(
        _SHIPPED["mission"].get("clear_calibration"), "", "site edge k (cells) -> [U, P] "
        "knots of the measured map from a k x k site's union bound U to P(site clear), every cell truly "
        "safe at the touchdown (landsite calibrate; unset, or no map for the site size: not measured, "
        "so P(site clear) is not given and declare_on must be footprint)")
    clearance_margin: float = param(2.2, "m", "margin around the drone's footprint in a site (at least "
                                    "2 sigma of the ground-projection error at the confirm level)",
                                    ge=0, le=100)
    level_budget_s: list[float] = param(
        [60.0], "s", "flight-time budget of one batch at each level once over its best candidate (one "
        "per level, or one value for all): the ranked cells that do not fit stay on the frontier")
    time_budget_s: float = param(1200.0, "s", "total flight time after which the mission is aborted",
                                 gt=0, le=1e6)
    energy_budget_j: float = param(4.0e5, "J", "total energy after which the mission is aborted",
                                   gt=0, le=1e9)
    destination_x: float | None = param(None, "m", "x of the destination (unset: the area centre)")
    destination_y: float | None = param(None, "m", "y of the destination (unset: the area centre)")
    search_radius: float | None = param(None, "m", "radius of the first search region around the "
                                        "destination (unset: as wide as one survey image)", gt=0)
    widen_factor: float = param(2.0, "", "when no candidate is left in the search region its radius is "
                                "multiplied by this, until it holds the whole area", gt=1, le=100)
    distance_cost_s_per_m: float = param(0.5, "s/m", "seconds of expected flight time a metre of "
                                         "distance from the destination is worth when candidate sites "
                                         "are ranked (docs/descent.md)", ge=0, le=1000)
    transit_margin: float = param(10.0, "m", "transits fly this far above the tallest prior obstacle "
                                  "on the segment", ge=0, le=500)
    footprint_overlap: float = param(0.2, "", "overlap of neighbouring image footprints, as a fraction "
                                     "of the footprint", ge=0, lt=0.9)
    direct_confirm: bool = param(
        True, "", "a surveyed site whose confirm trial alone would declare it goes to its confirm view "
        "next, the levels between left out (false: every site descends level by level, as the paper's "
        "descent does)")
    belief: Literal["gbd", "binomial"] = param(
        "gbd", "", "belief model: gbd (correlated trials across levels with the sensing section's "
        "theta, hit and false-alarm rates) or binomial (the paper's conjugate Beta-Binomial update: "
        "independent, error-free trials, theta 0, hit 1, false alarm 0)")

    @field_validator("levels")
    @classmethod
    def _check_levels(cls, levels: list[float]) -> list[float]:
        return list(check_altitudes(levels))

    @field_validator("site_calibration", "clear_calibration", mode="before")
    @classmethod
    def _site_edges(cls, maps, info):
        """TOML keys are strings: a table's keys, the site edges, as whole numbers."""
        if not isinstance(maps, dict):
            return maps
        out = {}
        for key, table in maps.items():
            if isinstance(key, str) and key.strip().isdigit():
                key = int(key)
            if isinstance(key, bool) or not isinstance(key, int):
                raise ValueError(f"mission.{info.field_name}: the key {key!r} must be a site edge k in "
                                 "cells, a whole number (3 = [[U, P], ...])")
            out[key] = table
        return out

    @field_validator("site_calibration", "clear_calibration")
    @classmethod
    def _check_site_calibration(cls, maps: dict[int, list[list[float]]] | None, info
                                ) -> dict[int, list[list[float]]] | None:
        if maps is None:
            if info.field_name == "site_calibration":
                raise ValueError(f"mission.{info.field_name} must be given: site edge k -> [U, P] pairs")
            return maps
        if not maps:
            raise ValueError(f"mission.{info.field_name} is empty: give a map for at least one site edge k")
        for k, table in maps.items():
            name = f"mission.{info.field_name}[{k}]"
            if k < 1:
                raise ValueError(f"{name}: the site edge k must be at least 1 cell, got {k}")
            if len(table) < 2 or any(len(row) != 2 for row in table):
                raise ValueError(f"{name} = {table!r}: give at least two [U, P] pairs")
            u = [row[0] for row in table]
            pr = [row[1] for row in table]
            if not all(math.isfinite(v) for v in u + pr):
                raise ValueError(f"{name} = {table!r}: every value must be finite")
            if any(b <= a for a, b in itertools.pairwise(u)) or u[-1] > 1.0:
                raise ValueError(f"{name}: U = {u!r} must increase and be at most 1")
            if any(b < a for a, b in itertools.pairwise(pr)) or min(pr) < 0.0 or max(pr) > 1.0:
                raise ValueError(f"{name}: P = {pr!r} must lie in [0, 1] and not decrease")
        return maps

    def site_maps(self, k: int) -> tuple[list[list[float]], list[list[float]] | None]:
        """The [U, P] knots of P(touchdown footprint safe) and of P(site clear) (None: not measured)
        for sites of ``k`` x ``k`` cells.

        Raises
        ------
        ConfigError
            ``site_calibration`` has no map for ``k``, or ``declare_on`` is site and
            ``clear_calibration`` has none.
        """
        def sizes(maps) -> str:
            return ", ".join(f"{n} x {n}" for n in sorted(maps or ())) or "none"

        if k not in self.site_calibration:
            raise ConfigError(f"mission.site_calibration has no map for the configuration's {k} x {k}-cell "
                              f"sites (it has {sizes(self.site_calibration)}): calibrate that size "
                              "(landsite calibrate) or give its map")
        clear = None if self.clear_calibration is None else self.clear_calibration.get(k)
        if self.declare_on == "site" and clear is None:
            raise ConfigError(f"mission.declare_on = 'site' needs mission.clear_calibration for the "
                              f"configuration's {k} x {k}-cell sites (it has "
                              f"{sizes(self.clear_calibration)}): the measured map to P(site clear)")
        return self.site_calibration[k], clear

    def flown_levels(self) -> list[float]:
        """The levels flown: those at or below ``ceiling_m``."""
        return [h for h in self.levels if h <= self.ceiling_m]

    @model_validator(mode="after")
    def _check_declared(self) -> MissionConfig:
        if self.declare_on == "site" and self.clear_calibration is None:
            raise ValueError("mission.declare_on = 'site' needs mission.clear_calibration, the measured map "
                             "to P(site clear) (landsite calibrate): none is configured")
        return self

    @model_validator(mode="after")
    def _check_budgets(self) -> MissionConfig:
        if len(self.level_budget_s) == 1 and len(self.levels) > 1:  # one value for every level
            object.__setattr__(self, "level_budget_s", self.level_budget_s * len(self.levels))
        if len(self.level_budget_s) != len(self.levels):
            raise ValueError(f"mission.level_budget_s = {self.level_budget_s!r} has "
                             f"{len(self.level_budget_s)} values; it needs one per level "
                             f"({len(self.levels)}: {self.levels!r})")
        if not all(math.isfinite(b) and b > 0 for b in self.level_budget_s):
            raise ValueError(f"mission.level_budget_s = {self.level_budget_s!r}: every budget must be "
                             "finite and > 0 s")
        return self


def _check_per_level(name: str, value: float | list[float], which: str) -> float | list[float]:
    """A scalar or a non-empty list of sensor-model values (``which``: theta, hit or false_alarm),
    each in range by :func:`landsite.validate.check_sensor`."""
    values = value if isinstance(value, list) else [value]
    if not values:
        raise ValueError(f"{name} must be a number or a non-empty list, one per level")
    for v in values:
        args = {"theta": (v, 1.0, 0.0), "hit": (0.0, v, 0.0), "false_alarm": (0.0, 1.0, v)}[which]
        try:
            check_sensor(*args)
        except InputError as exc:
            raise ValueError(f"{name} value {v!r} is out of range: {exc}") from None
    return value


class SensorGroup(Section):
    """A group of prior labels whose sensor model is fitted apart (``[sensing.groups.<name>]``).

    A rate left out is the ``[sensing]`` one; each is one number or one per level.
    """

    labels: list[str] = param([], "", "names of the prior labels in the group")
    theta: float | list[float] | None = param(None, "", "GBD dependence of the group's trials, per level")
    hit: float | list[float] | None = param(None, "", "hit rate of the group's trials, per level")
    false_alarm: float | list[float] | None = param(None, "", "false-alarm rate of the group's trials, "
                                                    "per level")

    @field_validator("theta", "hit", "false_alarm")
    @classmethod
    def _check_rates(cls, v, info):
        return v if v is None else _check_per_level(f"sensing.groups.*.{info.field_name}", v, info.field_name)


class SensingConfig(Section):
    """Sensor -> trial (paper eqs. 8-9): pixel fitness, level membership, best view, sensor model.

    ``theta``, ``hit`` and ``false_alarm`` are one number for every level, or a list with one entry
    per level of the mission; ``groups`` give prior labels whose rates were fitted apart. The levels
    are built and checked once, by :func:`landsite.levels.levels_of`.
    """

    pixel_threshold: float = param(0.5, "", "a pixel is fit when its fitness p = sum_c w_c P[c] exceeds "
                                   "this (paper eq. 8)", gt=0, lt=1)
    rho: float = param(0.99, "", "a cell's trial succeeds when N_p / N_pc exceeds this (paper eq. 9)",
                       ge=0, lt=1)
    n_min_fraction: float = param(0.5, "", "a view counts only if its pixel count N_pc reaches this "
                                  "fraction of the expected (s / GSD)^2", gt=0, le=1)
    level_tolerance: float = param(3.0, "m", "a frame belongs to level h_n when its altitude is within "
                                   "this of h_n; frames between levels give no trials", gt=0, le=100)
    probability_tolerance: float = param(1e-3, "", "class probabilities of a pixel must sum to 1 "
                                         "within this", gt=0, le=0.1)
    obstacle_min_points: int = param(3, "px", "k: a cell's sensed surface height in a frame, which raises "
                                     "the planner's obstacle map, is its k-th highest back-projected "
                                     "pixel (none with fewer), so that fewer stray points (rays grazing "
                                     "a corner) cannot raise it", ge=1, le=64)
    obstacle_tolerance: float = param(3.0, "m", "a sensed surface height (above the ground the frame "
                                      "itself sees) raises the planner's obstacle map only where it tops "
                                      "the map by more than this (cars, people and kiosks that the prior "
                                      "DSM leaves out stay below it)", ge=0, le=100)
    theta: float | list[float] = param(_SHIPPED["sensing"]["theta"], "", "GBD dependence t of each "
                                       "level's trial on the earlier ones, in [0, 1) (0: independent)")
    hit: float | list[float] = param(_SHIPPED["sensing"]["hit"], "", "hit rate d of each level: "
                                     "Pr(success | safe cell), in (0, 1]")
    false_alarm: float | list[float] = param(_SHIPPED["sensing"]["false_alarm"], "", "false-alarm rate f "
                                             "of each level: Pr(success | unsafe cell), in [0, 1), below "
                                             "the hit rate")
    groups: dict[str, SensorGroup] = param(
        {k: SensorGroup(**v) for k, v in _SHIPPED["sensing"].get("groups", {}).items()}, "",
        "groups of prior labels with their own theta, hit and false-alarm rates (by a calibration), "
        "[sensing.groups.NAME]")

    @field_validator("theta")
    @classmethod
    def _check_theta(cls, v: float | list[float]) -> float | list[float]:
        return _check_per_level("sensing.theta", v, "theta")

    @field_validator("hit")
    @classmethod
    def _check_hit(cls, v: float | list[float]) -> float | list[float]:
        return _check_per_level("sensing.hit", v, "hit")

    @field_validator("false_alarm")
    @classmethod
    def _check_false_alarm(cls, v: float | list[float]) -> float | list[float]:
        return _check_per_level("sensing.false_alarm", v, "false_alarm")
