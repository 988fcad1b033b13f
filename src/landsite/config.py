"""The one configuration schema of landsite (pydantic).

Every parameter is declared once, here, with its unit, default, allowed range and a one-line
description. A TOML file is overlaid on the defaults; an unknown key or an out-of-range value raises
:class:`~landsite.errors.ConfigError` naming the key, the value and the allowed range.

Sections are added by the modules that need them, but always in this file: no other module invents
its own configuration format. ``landsite config --show`` prints the effective configuration.

Types are strict: a number must be written as a number and a switch as ``true`` / ``false`` (the
string ``"300"`` is not 300 m, ``"yes"`` is not true); a whole number is accepted where a real one
is expected (``size_m = 300``). This module imports only the foundations below it (errors, inputs,
labels, levels, validate): its value checks are the shared ones of :mod:`landsite.validate`, and
the levels' rules are :mod:`landsite.levels`'.

>>> cfg = load_config(overrides={"camera": {"hfov_deg": 60.0}})
>>> cfg.camera.hfov_deg
60.0
>>> try:
...     load_config(overrides={"camera": {"hfov_deg": 200.0}})
... except ConfigError as exc:
...     print(str(exc)[:61])
camera.hfov_deg = 200.0 is out of range: allowed (0, 180) deg
"""

from __future__ import annotations

import itertools
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Literal

import annotated_types as at
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)

from landsite.errors import ConfigError, FileFormatError, InputError
from landsite.inputs import parse_toml, read_text
from landsite.labels import BY_NAME
from landsite.levels import levels_of
from landsite.validate import MAX_IMAGE_PX, check_sensor, clipped, first_of, focal_from_hfov, shown

#: The shipped calibration of the shipped BiSeNet (``landsite calibrate``, provenance in the JSON file
#: beside it): the defaults of the levels, the sensor model, the site model and the priors below are
#: its values, read from this one file (docs/calibration.md).
CALIBRATION_FILE = Path(__file__).resolve().parent / "data" / "calibration" / "bisenet.toml"
_SHIPPED = tomllib.loads(CALIBRATION_FILE.read_text(encoding="utf-8"))
#: The oracle's fitted degradation (its rates and persistence): the [oracle] defaults.
ORACLE_FILE = CALIBRATION_FILE.with_name("oracle.toml")
_ORACLE_FIT: dict[str, Any] = tomllib.loads(ORACLE_FILE.read_text(encoding="utf-8"))["oracle"]


def param(default: Any, unit: str, description: str, *, ge: float | None = None,
          gt: float | None = None, le: float | None = None, lt: float | None = None) -> Any:
    """Declare one parameter: default, unit ('' if none), one-line description and range."""
    return Field(default, ge=ge, gt=gt, le=le, lt=lt, description=description,
                 json_schema_extra={"unit": unit})


class Section(BaseModel):
    """Base of every configuration section: unknown keys are errors; values are immutable and of
    their declared type (strict: no string-to-number or string-to-bool coercion)."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True,
                              validate_assignment=True, strict=True)


# --------------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------------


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
    risk: float = param(0.01, "", "the largest accepted chance that a declared site's touchdown is "
                        "unsafe: a site is declared only when the probability that its touchdown is truly "
                        "safe reaches 1 - risk (0.01: at most 1 unsafe touchdown in 100 declared)",
                        gt=0, lt=1)
    site_calibration: list[list[float]] = param(
        _SHIPPED["mission"]["site_calibration"], "", "[U, P] knots of the measured map g from a site's "
        "union bound U = 1 - sum_i (1 - Pr(K_i > kappa)) over its cells to its probability of a safe "
        "touchdown (landsite calibrate; [[0, 0], [1, 1]]: U itself, a bound under any dependence)")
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
    belief: Literal["gbd", "binomial"] = param(
        "gbd", "", "belief model: gbd (correlated trials across levels with the sensing section's "
        "theta, hit and false-alarm rates) or binomial (the paper's conjugate Beta-Binomial update: "
        "independent, error-free trials, theta 0, hit 1, false alarm 0)")

    @field_validator("levels")
    @classmethod
    def _check_levels(cls, levels: list[float]) -> list[float]:
        if not levels:
            raise ValueError("mission.levels is empty: at least the confirm level is needed")
        if not all(math.isfinite(h) and h > 0 for h in levels):
            raise ValueError(f"mission.levels = {levels!r}: every altitude must be finite and > 0 m")
        if any(levels[n + 1] >= levels[n] for n in range(len(levels) - 1)):
            raise ValueError(f"mission.levels = {levels!r}: altitudes must be strictly decreasing")
        return levels

    @field_validator("site_calibration")
    @classmethod
    def _check_site_calibration(cls, table: list[list[float]]) -> list[list[float]]:
        if len(table) < 2 or any(len(row) != 2 for row in table):
            raise ValueError(f"mission.site_calibration = {table!r}: give at least two [U, P] pairs")
        u = [row[0] for row in table]
        pr = [row[1] for row in table]
        if not all(math.isfinite(v) for v in u + pr):
            raise ValueError(f"mission.site_calibration = {table!r}: every value must be finite")
        if any(b <= a for a, b in itertools.pairwise(u)) or u[-1] > 1.0:
            raise ValueError(f"mission.site_calibration: U = {u!r} must increase and be at most 1")
        if any(b < a for a, b in itertools.pairwise(pr)) or min(pr) < 0.0 or max(pr) > 1.0:
            raise ValueError(f"mission.site_calibration: P = {pr!r} must lie in [0, 1] and not decrease")
        return table

    def flown_levels(self) -> list[float]:
        """The levels flown: those at or below ``ceiling_m``."""
        return [h for h in self.levels if h <= self.ceiling_m]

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


def _check_envelope(cfg: Config) -> None:
    """The start and the highest level lie inside the flight envelope (``flight.max_altitude``)."""
    fl = cfg.flight
    for what, h in (("flight.start_altitude", fl.start_altitude),
                    ("the highest of mission.levels", cfg.mission.levels[0])):
        if h > fl.max_altitude:
            raise ValueError(f"{what} = {h:g} m is above flight.max_altitude = {fl.max_altitude:g} m, "
                             "the ceiling of the flight envelope")


def required_clearance_margin(flight: FlightConfig, mission: MissionConfig) -> float:
    """The least ``mission.clearance_margin`` (m) the configuration accepts: 2 sigma of the
    ground-projection error at the confirm level h_L, sigma = hypot(gnss_sigma, h_L tan(attitude
    sigma)); 0 m without navigation noise.

    >>> d = Config()  # gnss_sigma 1 m, attitude sigma 0.3 deg, confirm level 25 m
    >>> round(required_clearance_margin(d.flight, d.mission), 4)
    2.0171
    """
    if not flight.navigation_noise:
        return 0.0
    tilt = mission.levels[-1] * math.tan(math.radians(flight.attitude_sigma_deg))
    return 2.0 * math.hypot(flight.gnss_sigma, tilt)


def _check_mission_against(cfg: Config) -> None:
    """Cross-section checks of the mission: confirm-level GSD (camera) and site margin (flight)."""
    m, cam, fl = cfg.mission, cfg.camera, cfg.flight
    fx = focal_from_hfov(cam.width, cam.height, math.radians(cam.hfov_deg))
    h_max = m.hazard_size / m.hazard_pixels * fx
    if m.levels[-1] > h_max + 1e-9:
        raise ValueError(
            f"mission.levels: the confirm level {m.levels[-1]:g} m is too high to resolve a "
            f"{m.hazard_size:g} m hazard with {m.hazard_pixels:g} px ({cam.width} px, HFOV "
            f"{cam.hfov_deg:g} deg): it must be at most {h_max:.4g} m")
    if m.levels[-1] > m.ceiling_m:
        raise ValueError(f"mission.ceiling_m = {m.ceiling_m:g} m is below the confirm level "
                         f"{m.levels[-1]:g} m: no level could be flown")
    need = required_clearance_margin(fl, m)
    if m.clearance_margin < need - 1e-9:
        raise ValueError(
            f"mission.clearance_margin = {m.clearance_margin:g} m is below 2 sigma = "
            f"{need:.3g} m of the ground-projection error at the confirm level "
            f"{m.levels[-1]:g} m (flight.gnss_sigma {fl.gnss_sigma:g} m, attitude "
            f"{fl.attitude_sigma_deg:g} deg)")


def _check_sensing_against(cfg: Config) -> None:
    """Cross-section checks of the sensor model against the mission's levels (at load, not at start):
    the levels are built once, by :func:`landsite.levels.levels_of`, which checks every rule, and the
    configuration keeps them (``levels_of(cfg)`` then returns the same tuple)."""
    try:
        cfg._levels = levels_of(cfg)
    except InputError as exc:
        raise ValueError(str(exc)) from None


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


def _check_oracle_list(name: str, v: list[float], info, lo: float, hi: float,
                       altitudes: str = "altitudes") -> list[float]:
    """One value per oracle altitude (of the list called ``altitudes``), each in [lo, hi]."""
    alts = info.data.get(altitudes)
    if alts is not None and len(v) != len(alts):
        raise ValueError(f"{name} has {len(v)} values but oracle.{altitudes} has {len(alts)}")
    for x in v:
        if not (math.isfinite(x) and lo <= x <= hi):
            raise ValueError(f"{name} value {x!r} is out of range: allowed [{lo:g}, {hi:g}]")
    return v


class OracleConfig(Section):
    """The oracle segmenter (landsite.segmentation.oracle): how truth is degraded like a real net.

    The per-altitude lists give, at each altitude of ``altitudes``, the net's blur, its confusion
    within and between class groups and its logit noise, and at each of ``rate_altitudes`` the growth
    of seen hazards and, per landable surface, the share of it missed and the share where the hazards
    touching it are overlooked; between them the values are interpolated linearly in altitude, and
    held beyond the ends. The blur and ``detect_coverage`` reproduce the paper's figure 14 (a phone
    booth is seen at 20 m and lost at 150 m). Since BiSeNet reads heights above the ground it sees,
    its edges are sharp up to 100 m: the blur, the logit noise and the confusion within groups there
    are a fraction of what they were (a quarter of the noise and the confusion, 0.6 of the blur; at
    150 and 200 m they are kept), and seen hazards do not grow (``spread_m`` 0: any growth of a pixel
    cost the grass hits BiSeNet has). ``miss_*`` and ``false_*`` are fitted
    (landsite.experiments.oracle_fit) so that the oracle's trial rates per prior-label group and
    level (calibration.trial_rates: hit on truly safe cells, false alarm on the others) are BiSeNet's,
    as measured on the 24 calibration cities (data/calibration/bisenet_rates.json; the fitted
    values are data/calibration/oracle.toml): on the 12 fitting
    cities the sidewalk's and plaza's hits match within 0.001; the grass falls short at 120-80 m
    (by up to 0.077) with no miss at all, and the false alarms at 120 m are above BiSeNet's (sidewalk
    +0.034, plaza +0.028) with nothing overlooked (docs/segmentation.md); between single cities both
    sensors' rates spread by more than 0.1. ``persistence`` is fitted apart, so that the dependence
    of a cell's trials across levels (the sensor model's theta) is BiSeNet's as well.
    """

    altitudes: list[float] = param([20.0, 50.0, 100.0, 150.0, 200.0], "m",
                                   "altitudes at which the per-altitude lists are given, increasing")
    blur_px: list[float] = param([0.48, 0.54, 0.66, 1.4, 1.8], "px",
                                 "sigma of the net's Gaussian blur of class coverage, per altitude")
    confusion_within: list[float] = param([0.01, 0.0075, 0.01, 0.07, 0.1], "",
                                          "share of a class's mass given to the other classes of "
                                          "its group (paved, vegetation, small objects), per altitude")
    confusion_between: list[float] = param([0.005, 0.01, 0.015, 0.02, 0.04], "",
                                           "share of a class's mass spread over the classes of other "
                                           "groups, per altitude")
    noise: list[float] = param([0.0625, 0.075, 0.0875, 0.45, 0.7], "",
                               "standard deviation of the smooth logit noise, per altitude")
    noise_scale_px: float = param(8.0, "px", "correlation length of the logit noise (about the net's "
                                  "output stride)", ge=1, le=256)
    detect_coverage: float = param(0.5, "", "a small object (vehicle, street furniture, person, "
                                   "construction) is seen where its blurred coverage reaches this; "
                                   "below, it fades into the surrounding surface", gt=0, lt=1)
    temperature: float = param(1.0, "", "softmax temperature of the output (> 1: less confident)",
                               gt=0, le=10)
    rate_altitudes: list[float] = param(_ORACLE_FIT["rate_altitudes"], "m", "altitudes at which spread_m "
                                        "and the miss_* and false_* rates are given, increasing "
                                        "(those they were fitted at)")
    spread_m: list[float] = param(_ORACLE_FIT["spread_m"], "m",
                                  "seen hazards (every class but sidewalk, plaza and grass) grow by this "
                                  "much on the ground into the surface around them, per rate altitude")
    persistence: list[float] = param(_ORACLE_FIT["persistence"], "", "share of the variance of the "
                                     "miss and false-surface fields that stays where it is on the "
                                     "ground from frame to frame (0: every frame's patches drawn anew; "
                                     "1: the same patches in every frame), per rate altitude: how much "
                                     "a cell's trials at several levels depend on each other")
    patch_m: float = param(_ORACLE_FIT["patch_m"], "m", "distance on the ground between the nodes of "
                           "the miss and false-surface fields: the net's misses come in patches of "
                           "about this size", ge=0.5, le=100)
    miss_sidewalk: list[float] = param(_ORACLE_FIT["miss_sidewalk"], "", "share of the sidewalk, in "
                                       "patches, read as road, per rate altitude")
    miss_plaza: list[float] = param(_ORACLE_FIT["miss_plaza"], "", "share of the plaza, in patches, "
                                    "read as road, per rate altitude")
    miss_grass: list[float] = param(_ORACLE_FIT["miss_grass"], "", "share of the grass, in patches, "
                                    "read as tree, per rate altitude")
    false_sidewalk: list[float] = param(_ORACLE_FIT["false_sidewalk"], "", "share of the sidewalk, in "
                                        "patches, where the hazards touching it are overlooked (read as "
                                        "sidewalk, not grown), per rate altitude")
    false_plaza: list[float] = param(_ORACLE_FIT["false_plaza"], "", "the same for the plaza, per rate "
                                     "altitude")
    false_grass: list[float] = param(_ORACLE_FIT["false_grass"], "", "the same for the grass, per rate "
                                     "altitude")

    @field_validator("altitudes")
    @classmethod
    def _check_altitudes(cls, v: list[float]) -> list[float]:
        if not v or any(not (math.isfinite(a) and a > 0) for a in v):
            raise ValueError(f"oracle.altitudes must be a non-empty list of altitudes > 0 m, got {v!r}")
        if any(v[n + 1] <= v[n] for n in range(len(v) - 1)):
            raise ValueError(f"oracle.altitudes must be strictly increasing, got {v!r}")
        return v

    @field_validator("blur_px", "noise")
    @classmethod
    def _check_nonneg(cls, v: list[float], info) -> list[float]:
        return _check_oracle_list(f"oracle.{info.field_name}", v, info, 0.0, 100.0)

    @field_validator("confusion_within", "confusion_between")
    @classmethod
    def _check_share(cls, v: list[float], info) -> list[float]:
        return _check_oracle_list(f"oracle.{info.field_name}", v, info, 0.0, 0.5)

    @field_validator("rate_altitudes")
    @classmethod
    def _check_rate_altitudes(cls, v: list[float]) -> list[float]:
        if not v or any(not (math.isfinite(a) and a > 0) for a in v):
            raise ValueError(f"oracle.rate_altitudes must be a non-empty list of altitudes > 0 m, got {v!r}")
        if any(v[n + 1] <= v[n] for n in range(len(v) - 1)):
            raise ValueError(f"oracle.rate_altitudes must be strictly increasing, got {v!r}")
        return v

    @field_validator("spread_m")
    @classmethod
    def _check_spread(cls, v: list[float], info) -> list[float]:
        return _check_oracle_list(f"oracle.{info.field_name}", v, info, 0.0, 5.0, "rate_altitudes")

    @field_validator("persistence")
    @classmethod
    def _check_persistence(cls, v: list[float], info) -> list[float]:
        return _check_oracle_list(f"oracle.{info.field_name}", v, info, 0.0, 1.0, "rate_altitudes")

    @field_validator("miss_sidewalk", "miss_plaza", "miss_grass", "false_sidewalk", "false_plaza",
                     "false_grass")
    @classmethod
    def _check_rate(cls, v: list[float], info) -> list[float]:
        return _check_oracle_list(f"oracle.{info.field_name}", v, info, 0.0, 0.95, "rate_altitudes")


class CityConfig(Section):
    """The procedural city (landsite.world.city): area, street network, land use, objects, staleness."""

    size_m: float = param(1000.0, "m", "edge of the square city area (a whole number of texels)",
                          gt=0, le=10000)
    texel_m: float = param(0.25, "m", "edge of one texel of the truth layers (height, label, albedo); "
                           "at most 0.5 m, so that lamp posts and people still cover a texel",
                           ge=0.05, le=0.5)
    block_min_m: float = param(45.0, "m", "smallest edge of a city block, sidewalks included",
                               ge=15, le=1000)
    block_max_m: float = param(140.0, "m", "largest edge of a city block; larger ones are split by a "
                               "street", ge=20, le=5000)
    building_height_min_m: float = param(5.0, "m", "lowest building (roof level)", ge=2, le=500)
    building_height_max_m: float = param(80.0, "m", "tallest building (roof level)", ge=3, le=800)
    park_share: float = param(0.12, "", "share of the block area given to parks (grass, trees, paths, "
                              "ponds)", ge=0, le=0.8)
    plaza_share: float = param(0.07, "", "share of the block area given to paved plazas", ge=0, le=0.8)
    parking_share: float = param(0.06, "", "share of the block area given to parking lots", ge=0,
                                 le=0.8)
    construction_share: float = param(0.02, "", "share of the block area under construction and known "
                                      "to the prior map", ge=0, le=0.8)
    water_share: float = param(0.025, "", "share of the city area under water (ponds in parks, pools "
                               "and fountains in plazas), as far as parks and plazas allow", ge=0,
                               le=0.5)
    trees_per_ha: float = param(70.0, "1/ha", "trees per hectare of park grass", ge=0, le=1000)
    phone_booths_per_km2: float = param(70.0, "1/km^2", "phone booths (1 x 1 x 2.5 m) on the "
                                        "sidewalks per square kilometre", ge=0, le=5000)
    furniture_per_100m: float = param(3.0, "1/(100 m)", "benches and bins per 100 m of sidewalk",
                                      ge=0, le=100)
    lamp_spacing_m: float = param(30.0, "m", "spacing of the lamp posts along a sidewalk", ge=5, le=500)
    parked_share: float = param(0.6, "", "occupancy of the parking lanes and parking-lot bays", ge=0,
                                le=1)
    people_per_1000m2: float = param(2.0, "1/(1000 m^2)", "pedestrians per 1000 m^2 of sidewalk and "
                                     "plaza; they all walk", ge=0, le=200)
    driving_per_km: float = param(6.0, "1/km", "moving vehicles per km of street", ge=0, le=200)
    walk_speed_mps: float = param(1.4, "m/s", "mean walking speed of the pedestrians", gt=0, le=5)
    drive_speed_min_mps: float = param(5.0, "m/s", "slowest moving vehicle", gt=0, le=60)
    drive_speed_max_mps: float = param(10.0, "m/s", "fastest moving vehicle", gt=0, le=60)
    stale_share: float = param(0.03, "", "share of the cells the prior map calls pavement (sidewalk, "
                               "plaza) that hold a hazard the map does not know (new kiosks, "
                               "construction, re-used lots), measured on grid.cell_size cells",
                               ge=0, le=0.5)

    @model_validator(mode="after")
    def _check_city(self) -> CityConfig:
        n = self.size_m / self.texel_m
        if abs(n - round(n)) > 1e-6:
            raise ValueError(f"city.size_m = {self.size_m:g} m is not a whole number of "
                             f"city.texel_m = {self.texel_m:g} m texels")
        if round(n) > 40000:
            raise ValueError(f"city.size_m / city.texel_m = {round(n)} texels per side is over the "
                             "40000 allowed")
        pairs = (("block_min_m", "block_max_m"), ("building_height_min_m", "building_height_max_m"),
                 ("drive_speed_min_mps", "drive_speed_max_mps"))
        for lo, hi in pairs:
            if getattr(self, lo) > getattr(self, hi):
                raise ValueError(f"city.{lo} = {getattr(self, lo):g} is above city.{hi} = "
                                 f"{getattr(self, hi):g}")
        if self.block_max_m < 1.5 * self.block_min_m:
            raise ValueError(f"city.block_max_m = {self.block_max_m:g} m must be at least 1.5 x "
                             f"city.block_min_m = {self.block_min_m:g} m, or blocks cannot be split")
        shares = self.park_share + self.plaza_share + self.parking_share + self.construction_share
        if shares > 0.9:
            raise ValueError(f"city.park_share + plaza_share + parking_share + construction_share = "
                             f"{shares:g} leaves no room for buildings (at most 0.9)")
        return self


class SegmentationConfig(Section):
    """The BiSeNet segmenter (landsite.segmentation): architecture, training data, training, scoring.

    Training images are square crops of the configured camera (same focal length, a principal point
    anywhere in the full image), so a pixel covers the same ground at a given altitude in training as
    in flight.
    """

    width: float = param(1.0, "", "channel multiplier of the BiSeNet (1.0: about 1.3 M parameters)",
                         ge=0.05, le=8)
    detail: int = param(32, "", "channels (at width 1) of the BiSeNet's 1/4-resolution detail head, "
                        "which refines the 1/8 logits for small objects (0: none, the paper's network)",
                        ge=0, le=1024)
    height: bool = param(True, "", "the BiSeNet also reads each pixel's height above the ground, "
                         "from the frame's depth and pose, as a fourth input channel (false: RGB only, "
                         "the paper's network; data without depth, such as a user's folder, needs false)")
    height_noise: float = param(0.005, "", "training augmentation: Gaussian noise on each pixel's depth "
                                "with a standard deviation of this fraction of the depth (a depth "
                                "sensor's error), before the heights are made from it", ge=0, le=1)
    navigation_error_scale: float = param(4.0, "", "training augmentation: each image's heights are made "
                                          "with a navigation error drawn with flight.gnss_sigma_vertical "
                                          "and flight.attitude_sigma_deg times a factor uniform in [0, "
                                          "this] (the heights' ground comes from the depth, as in flight)",
                                          ge=0, le=100)
    ground_fallback_share: float = param(0.1, "", "training augmentation: share of the images whose "
                                         "heights take the navigation's ground, as a frame that sees no "
                                         "ground does", ge=0, le=1)
    threads: int = param(0, "", "torch CPU threads for inference and training (0: torch's default, "
                         "one per physical core)", ge=0, le=1024)
    batch_frames: int = param(4, "", "frames per forward pass in segment_batch", ge=1, le=1024)
    weights: str | None = param(None, "", "weights file of the BiSeNet sensor (.pt beside its .json "
                                "sidecar, e.g. from train-segmenter --init; unset: the shipped weights)")
    image_size_px: int = param(256, "px", "edge of the square training images", ge=32, le=4096)
    city_size_m: float = param(400.0, "m", "edge of each generated training city (city.size_m for "
                               "the data set)", gt=0, le=10000)
    first_city_seed: int = param(100000, "", "seed of the first training city (keeps the data set's "
                                 "cities apart from the small seeds missions use)", ge=0)
    altitude_min_m: float = param(10.0, "m", "lowest camera altitude of the data set", gt=0)
    altitude_max_m: float = param(250.0, "m", "highest camera altitude of the data set", gt=0)
    altitude_sampling: Literal["uniform", "sqrt", "log"] = param(
        "sqrt", "", "how training cities' altitudes are drawn between altitude_min_m and "
        "altitude_max_m: uniform in h, in sqrt(h) (more low views, where small objects are "
        "resolved), or in log(h); validation and test cities are always uniform in h")
    attitude_noise_deg: float = param(2.0, "deg", "standard deviation of the pitch and roll of the "
                                      "data set's views (yaw is uniform)", ge=0, le=30)
    clearance_m: float = param(4.0, "m", "least height of a data-set camera above the surface within "
                               "clearance_m of its position", ge=0, le=100)
    val_fraction: float = param(0.1, "", "share of the cities held out for validation (at least one)",
                                gt=0, lt=0.5)
    test_fraction: float = param(0.1, "", "share of the cities held out for testing (at least one)",
                                 gt=0, lt=0.5)
    steps: int = param(3600, "", "training steps (batches) of train-segmenter", ge=1)
    batch_size: int = param(8, "", "training images per step", ge=1, le=4096)
    learning_rate: float = param(2e-3, "", "peak AdamW learning rate", gt=0, le=1)
    weight_decay: float = param(1e-2, "", "AdamW decoupled weight decay (not on norms and biases)",
                                ge=0, le=1)
    schedule: Literal["poly", "cosine"] = param("poly", "", "learning-rate decay after the warm-up: "
                                                "polynomial (power 0.9) or cosine")
    warmup_steps: int = param(100, "", "linear learning-rate warm-up steps", ge=0)
    aux_weight: float = param(0.4, "", "weight of each auxiliary head's loss", ge=0, le=10)
    class_weighting: Literal["median_frequency", "effective_number", "none"] = param(
        "median_frequency", "", "class-balanced loss weights from the training pixels' class counts")
    class_weight_power: float = param(0.5, "", "exponent applied to the class weights (0: none, "
                                      "1: full balancing)", ge=0, le=2)
    class_weight_max: float = param(10.0, "", "largest class weight relative to the smallest",
                                    ge=1, le=1000)
    ohem: bool = param(False, "", "online hard example mining: average the loss over the hard pixels "
                       "only")
    ohem_threshold: float = param(0.7, "", "OHEM keeps pixels whose true-class probability is below "
                                  "this (and at least 1/16 of the pixels)", gt=0, lt=1)
    scale_min: float = param(0.8, "", "smallest random zoom of the augmentation", gt=0, le=1)
    scale_max: float = param(1.25, "", "largest random zoom of the augmentation", ge=1, le=4)
    jitter: float = param(0.2, "", "colour jitter: brightness, contrast and saturation factors in "
                          "[1 - jitter, 1 + jitter]", ge=0, lt=1)
    checkpoint_every: int = param(250, "", "steps between training checkpoints", ge=1)
    eval_every: int = param(250, "", "steps between validation mIoU estimates", ge=1)
    eval_images: int = param(64, "", "validation images of the in-training mIoU estimate", ge=1)
    bands_m: list[float] = param([10.0, 40.0, 80.0, 120.0, 160.0, 200.0, 250.0], "m",
                                 "altitude band edges of the model card's table, increasing")
    headline_max_altitude_m: float = param(200.0, "m", "highest altitude of the pooled model-card "
                                           "figures", gt=0)
    min_band_pixels: int = param(2000, "", "classes with fewer true pixels in a table are marked, "
                                 "not averaged", ge=1)
    ece_bins: int = param(15, "", "equal-width bins of the expected calibration error", ge=2, le=1000)

    @model_validator(mode="after")
    def _check_segmentation(self) -> SegmentationConfig:
        if self.altitude_min_m >= self.altitude_max_m:
            raise ValueError(f"segmentation.altitude_min_m = {self.altitude_min_m:g} m must be below "
                             f"segmentation.altitude_max_m = {self.altitude_max_m:g} m")
        b = self.bands_m
        if len(b) < 2 or sorted(set(b)) != list(b):
            raise ValueError(f"segmentation.bands_m must be at least two increasing edges, got {b!r}")
        if self.val_fraction + self.test_fraction >= 0.8:
            raise ValueError("segmentation.val_fraction + test_fraction must leave at least 20% of "
                             "the cities for training")
        return self


class RenderConfig(Section):
    """The embedded ray-cast RGB-D camera (landsite.world.render): sun, sampling, optics, noise."""

    supersample: int = param(1, "", "sub-rays per pixel along each image axis (n x n), each "
                             "box-filtered over its own footprint; 1: one ray, area-integrated by "
                             "the pixel footprint alone", ge=1, le=4)
    blur_sigma_px: float = param(0.5, "px", "standard deviation of the Gaussian optical blur (0: none)",
                                 ge=0, le=10)
    noise_sigma: float = param(2.0, "DN", "standard deviation of the additive sensor read noise, in "
                               "8-bit digital numbers", ge=0, le=50)
    shot_noise: float = param(0.05, "DN", "shot-noise variance per DN of signal (Poisson-like: "
                              "variance = noise_sigma^2 + shot_noise * signal)", ge=0, le=10)
    sun_azimuth_deg: float = param(135.0, "deg", "direction of the sun, clockwise from north "
                                   "(90: east)", ge=0, lt=360)
    sun_elevation_deg: float = param(50.0, "deg", "elevation of the sun above the horizon", gt=0, le=90)
    ambient: float = param(0.35, "", "share of a lit flat surface's light that comes from the sky: "
                           "what a shadowed surface keeps", ge=0, le=1)
    exposure: float = param(1.0, "", "gain: a lit flat surface of albedo a renders as exposure * a "
                            "(clipped at 255)", gt=0, le=10)
    void_level: int = param(0, "DN", "grey level of rays that hit nothing (outside the area, sky)",
                            ge=0, le=255)
    max_surface_slope: float = param(2.0, "", "steepest rise over run between neighbouring texels "
                                     "shaded as a sloped surface; steeper steps are walls", gt=0, le=1e3)
    threads: int = param(2, "", "numba threads of the ray cast", ge=1, le=256)


class AirSimConfig(Section):
    """The AirSim / Cosys-AirSim adapter (landsite.sim.airsim, ``landsite fly --sim airsim``)."""

    host: str = param("127.0.0.1", "", "address of the AirSim RPC server")
    port: int = param(41451, "", "TCP port of the AirSim RPC server", ge=1, le=65535)
    server: Literal["auto", "cosys", "microsoft"] = param(
        "auto", "", "the AirSim server: cosys (Cosys-AirSim: RGB images, its instance colour map), "
        "microsoft (Microsoft AirSim 1.8: BGR images, its seg_rgbs palette, the `external` argument) "
        "or auto (told apart by getServerVersion: 1 is Microsoft's, 2 and above Cosys-AirSim's)")
    timeout_s: float = param(120.0, "s", "longest a flight command (takeoff, one leg, land) may take: "
                             "AirSim gets it as the command's timeout and answers false after it",
                             gt=0, le=86400)
    rpc_timeout_s: float = param(10.0, "s", "longest wait for AirSim's answer to a call (beyond a "
                                 "flight command's timeout_s): past it AirSim has gone away",
                                 gt=0, le=86400)
    capture_skew_s: float = param(0.003, "s", "largest time between the images of one capture (AirSim "
                                  "stamps each image after its own readback): one step of AirSim's "
                                  "3 ms physics loop; their camera poses must still be identical",
                                  ge=0, le=1)
    vehicle: str = param("", "", "name of the multirotor in settings.json (empty: the only one)")
    camera: str = param("bottom_center", "", "name of the downward camera in settings.json")
    prior_labels: str | None = param(None, "", "the operator's label raster of the area (GeoTIFF, or "
                                     ".npy in grid order with origin 0, 0 and grid.cell_size cells)")
    prior_heights: str | None = param(None, "", "surface heights of the area (m, same grid; unset: "
                                      "no DSM, the obstacle map is 0 m)")
    origin_x: float | None = param(None, "m", "landsite x of AirSim's NED origin (the vehicle's start; "
                                   "unset: the area centre)")
    origin_y: float | None = param(None, "m", "landsite y of AirSim's NED origin (unset: the area centre)")
    origin_z: float = param(0.0, "m", "landsite z of AirSim's NED origin (the ground under the start)",
                            ge=-1000, le=1000)
    max_depth: float = param(1000.0, "m", "planar depths at or beyond this are no hit (NaN): AirSim's "
                             "far plane and sky", gt=0, le=1e6)
    segmentation: str | None = param(None, "", "label mapping (TOML, mesh-name regex = label name) "
                                     "that turns AirSim's segmentation into truth for the oracle and "
                                     "the evaluator (unset: the flight has no truth)")


class MavlinkConfig(Section):
    """Flying through an autopilot (landsite.sim.mavlink and landsite.sim.autopilot, ``landsite fly
    --mavlink``): setpoints, progress, the landing target and the landing over MAVLink."""

    connection: str | None = param(None, "", "pymavlink connection to the autopilot, e.g. "
                                   "udpout:127.0.0.1:14540 (unset: the simulator flies the drone itself)")
    autopilot: Literal["auto", "px4", "ardupilot"] = param(
        "auto", "", "the autopilot: px4, ardupilot (Copter), or auto (from its HEARTBEAT)")
    source_system: int = param(1, "", "MAVLink system id of landsite (the companion computer)",
                               ge=1, le=255)
    source_component: int = param(191, "", "MAVLink component id of landsite (191: onboard "
                                  "computer)", ge=1, le=255)
    target_system: int = param(1, "", "MAVLink system id of the autopilot", ge=1, le=255)
    target_component: int = param(1, "", "MAVLink component id of the autopilot", ge=0, le=255)
    rate_hz: float = param(10.0, "Hz", "rate of the setpoint and landing-target stream (PX4's offboard "
                           "mode and ArduPilot's GUIDED need at least 2 Hz); heartbeats go at 1 Hz",
                           ge=2, le=100)
    connect_timeout_s: float = param(10.0, "s", "longest wait for the autopilot to announce itself "
                                     "(HEARTBEAT, LOCAL_POSITION_NED) and to acknowledge a mode", gt=0,
                                     le=600)
    link_timeout_s: float = param(5.0, "s", "the link is lost when nothing comes from the autopilot this "
                                  "long (shorter silences are waited out)", gt=0, le=600)
    leg_timeout_s: float = param(300.0, "s", "longest the autopilot may take for one leg or the "
                                 "landing", gt=0, le=86400)
    acceptance_m: float = param(0.5, "m", "a leg is flown when the autopilot's local position is "
                                "this close to its end", gt=0, le=10)
    origin_x: float | None = param(None, "m", "landsite x of the autopilot's local NED origin (unset: "
                                   "airsim.origin_x, else the area centre)")
    origin_y: float | None = param(None, "m", "landsite y of the autopilot's local NED origin (unset: "
                                   "airsim.origin_y, else the area centre)")
    origin_z: float = param(0.0, "m", "landsite z of the autopilot's local NED origin", ge=-1000,
                            le=1000)


class BagConfig(Section):
    """ROS 2 bags replayed through the sensing pipeline (landsite.sim.rosbag, ``landsite replay --bag``):
    which topics and frames hold what."""

    image_topic: str = param("/camera/image", "", "sensor_msgs/Image of the nadir camera (rgb8 or bgr8)")
    depth_topic: str = param("/camera/depth", "", "sensor_msgs/Image of its planar depth, registered to the "
                             "image (32FC1 in m, 16UC1 in mm; 0, NaN or inf: no hit)")
    camera_info_topic: str = param("/camera/camera_info", "", "sensor_msgs/CameraInfo of the image (K)")
    world_frame: str = param("map", "", "TF frame of the world: ENU metres in the prior map's grid")
    camera_frame: str = param("camera_optical", "", "TF frame of the camera, optical axes (x right, y down, "
                              "z along the view), found from world_frame through any chain of /tf and "
                              "/tf_static")
    pose_topic: str = param("", "", "geometry_msgs/PoseStamped or nav_msgs/Odometry of the body (FLU) in the "
                            "world frame: the frames' body pose, and their camera (nadir mount) where TF "
                            "has none (empty: the body pose from the camera's TF)")
    close_topic: str = param("/landsite/level_close", "", "std_msgs/UInt8 (1-based level): the mission "
                             "closed that level (without any, a level closes when the frames move to "
                             "another)")
    max_skew_s: float = param(0.02, "s", "largest time between an image and its depth or pose", ge=0, le=10)


# --------------------------------------------------------------------------------------------
# The root
# --------------------------------------------------------------------------------------------


class Config(Section):
    """The whole configuration: one attribute per section."""

    camera: CameraConfig = CameraConfig()
    grid: GridConfig = GridConfig()
    prior: PriorConfig = PriorConfig()
    prior_map: PriorMapConfig = PriorMapConfig()
    truth: TruthConfig = TruthConfig()
    flight: FlightConfig = FlightConfig()
    mission: MissionConfig = MissionConfig()
    sensing: SensingConfig = SensingConfig()
    oracle: OracleConfig = OracleConfig()
    city: CityConfig = CityConfig()
    segmentation: SegmentationConfig = SegmentationConfig()
    render: RenderConfig = RenderConfig()
    airsim: AirSimConfig = AirSimConfig()
    mavlink: MavlinkConfig = MavlinkConfig()
    bag: BagConfig = BagConfig()
    #: The levels its missions fly, built when it was validated (:func:`landsite.levels.levels_of`).
    _levels: tuple = PrivateAttr(default=())

    @model_validator(mode="after")
    def _check_mission(self) -> Config:
        _check_envelope(self)
        _check_mission_against(self)
        _check_sensing_against(self)
        return self


# --------------------------------------------------------------------------------------------
# Loading, errors, printing
# --------------------------------------------------------------------------------------------


def _range_text(info) -> str:
    """Human-readable allowed range of a field, e.g. '(0, 180]' or '>= 1'."""
    lo = hi = None
    lo_open = hi_open = False
    for m in info.metadata:
        if isinstance(m, at.Ge):
            lo = m.ge
        elif isinstance(m, at.Gt):
            lo, lo_open = m.gt, True
        elif isinstance(m, at.Le):
            hi = m.le
        elif isinstance(m, at.Lt):
            hi, hi_open = m.lt, True
    if lo is not None and hi is not None:
        return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {hi:g}"
    return "any"


def param_range(section: str, key: str) -> tuple[int, int]:
    """The allowed range [lo, hi] of the whole-number parameter ``section.key`` (for the command-line
    arguments that set it: the range is declared once, here).

    >>> param_range("airsim", "port")
    (1, 65535)
    """
    info = Config.model_fields[section].annotation.model_fields[key]
    lo = hi = None
    for m in info.metadata:
        if isinstance(m, at.Ge):
            lo = int(m.ge)
        elif isinstance(m, at.Gt):
            lo = int(m.gt) + 1
        elif isinstance(m, at.Le):
            hi = int(m.le)
        elif isinstance(m, at.Lt):
            hi = int(m.lt) - 1
    if lo is None or hi is None:
        raise InputError(f"{section}.{key} has no whole-number range")
    return lo, hi


def _is_tagged_union(ann) -> bool:
    """True for a union of several non-None types, whose errors pydantic locates per member."""
    return (typing.get_origin(ann) in (typing.Union, types.UnionType)
            and sum(a is not type(None) for a in typing.get_args(ann)) > 1)


def _field_at(loc: tuple) -> tuple[str, Any]:
    """Dotted key and FieldInfo (or None) of a pydantic error location (union members left out)."""
    model: Any = Config
    info = None
    keys: list[str] = []
    tag = False
    for part in loc:
        if tag:  # the union member pydantic tried ('float', 'list[float]'): not part of the key
            tag = False
            continue
        keys.append(str(part))
        fields = getattr(model, "model_fields", None)
        if fields is not None and part in fields:
            info = fields[part]
            ann = info.annotation
            model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
            tag = _is_tagged_union(ann)
        else:
            model = None
    return ".".join(keys), info


#: What a value of each pydantic type error had to be, in TOML words.
_EXPECTED = {"float_type": "a number", "int_type": "a whole number", "int_from_float": "a whole number",
             "bool_type": "true or false", "string_type": "a string", "list_type": "a list",
             "tuple_type": "a pair [a, b]", "dict_type": "a table", "model_type": "a table"}


def _toml_kind(value) -> str:
    """What ``value`` is, in TOML words (for a wrong-type message)."""
    for kind, name in ((bool, "a boolean"), (str, "a string"), (int, "a whole number"),
                       (float, "a number"), (list, "a list"), (tuple, "a list"), (dict, "a table")):
        if isinstance(value, kind):
            return name
    return f"a {type(value).__name__}"


def _config_error(exc: ValidationError) -> ConfigError:
    lines: list[str] = []
    wrong_type: dict[str, tuple[Any, Any, list[str]]] = {}  # key -> (value, info, expected kinds)
    for err in exc.errors():
        key, info = _field_at(err["loc"])
        value = err.get("input")
        if err["type"] in _EXPECTED:
            entry = wrong_type.setdefault(key, (value, info, []))
            if _EXPECTED[err["type"]] not in entry[2]:
                entry[2].append(_EXPECTED[err["type"]])
            if len(entry[2]) == 1:
                lines.append(key)  # placeholder, filled below in the order the errors came
        elif err["type"] == "extra_forbidden":
            parent = key.rsplit(".", 1)[0] if "." in key else ""
            lines.append(f"unknown key {shown(key, 60)}" + (f" in section [{clipped(parent, 40)}]"
                                                             if parent else ""))
        elif err["type"] in ("greater_than", "greater_than_equal", "less_than",
                             "less_than_equal") and info is not None:
            unit = (info.json_schema_extra or {}).get("unit", "")
            lines.append(f"{key} = {shown(value, 60)} is out of range: allowed {_range_text(info)}"
                         f"{' ' + unit if unit else ''} ({info.description})")
        elif err["type"] == "value_error" and "error" in err.get("ctx", {}):
            msg = str(err["ctx"]["error"])  # a validator's own message, without pydantic's prefix
            msg = clipped(msg, 400)  # a validator's own message, only an absurd value makes it long
            lines.append(msg if not key or msg.startswith(key) else f"{key} = {shown(value, 60)}: {msg}")
        else:
            where = f"{clipped(key, 60)} = {shown(value, 60)}: " if key else ""
            lines.append(f"{where}{clipped(err['msg'], 120)}")
    for key, (value, info, expected) in wrong_type.items():
        unit = (info.json_schema_extra or {}).get("unit", "") if info is not None else ""
        hint = ""
        if isinstance(value, str) and "true or false" in expected:
            hint = ": write true or false, without quotes"
        elif isinstance(value, str) and ("a number" in expected or "a whole number" in expected):
            hint = ": write the number without quotes"
        lines[lines.index(key)] = (f"{key} = {shown(value, 60)} is {_toml_kind(value)}; it must be "
                                   f"{' or '.join(expected)}{f' ({unit})' if unit else ''}{hint}")
    return ConfigError(first_of(lines, 3))


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


#: Largest configuration file (bytes): the whole schema, commented, is about 30 kB.
CONFIG_LIMIT = 1 << 20
#: Most entries (keys and list items, all sections together) and deepest nesting of a configuration:
#: the schema has a few hundred entries, four deep.
MAX_ENTRIES, MAX_DEPTH = 10_000, 16


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> Config:
    """Defaults, overlaid by the TOML file at ``path`` (if any; a regular UTF-8 file of at most
    :data:`CONFIG_LIMIT` bytes), then by ``overrides`` (if any)."""
    data: dict = {}
    if path is not None:
        path = Path(path)
        try:
            data = parse_toml(read_text(path, "configuration file", CONFIG_LIMIT),
                              f"configuration file {shown(str(path))}")
        except FileFormatError as exc:
            raise ConfigError(str(exc)) from None
    if overrides:
        data = _merge(data, overrides)
    return validate_config(data)


def validate_config(data: dict) -> Config:
    """A plain nested dict -> :class:`Config`, or :class:`ConfigError` saying what is wrong (the
    first problems and how many more: one line of bounded length)."""
    _check_size(data)
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise _config_error(exc) from None
    except ValueError as exc:  # cross-field checks raise plain ValueError
        raise ConfigError(clipped(str(exc), 400)) from None


def _check_size(data) -> None:
    """Refuse a configuration of more than :data:`MAX_ENTRIES` entries or nested deeper than
    :data:`MAX_DEPTH` before the schema walks it."""
    entries, stack = 0, [(data, "", 0)]
    while stack:
        value, where, depth = stack.pop()
        if not isinstance(value, dict | list | tuple):
            continue
        if depth >= MAX_DEPTH:
            raise ConfigError(f"the configuration is nested more than {MAX_DEPTH} deep at {shown(where, 60)}")
        entries += len(value)
        if entries > MAX_ENTRIES:
            raise ConfigError(f"the configuration has more than {MAX_ENTRIES} entries (keys and list items); "
                              f"the schema has a few hundred (landsite config --show lists them)")
        items = value.items() if isinstance(value, dict) else enumerate(value)
        stack.extend((v, f"{where}.{k}" if where else str(k), depth + 1) for k, v in items)


#: The parameters that name a file, by section and key.
FILE_PARAMETERS = (("segmentation", "weights"), ("airsim", "prior_labels"), ("airsim", "prior_heights"),
                   ("airsim", "segmentation"))


def check_named_files(cfg: Config) -> None:
    """Raise :class:`ConfigError` naming the first parameter of :data:`FILE_PARAMETERS` that is set to
    something other than an existing regular file (a missing path, a directory, a device such as
    ``/dev/zero``, a FIFO)."""
    import os
    import stat

    for section, key in FILE_PARAMETERS:
        value = getattr(getattr(cfg, section), key)
        if value is None:
            continue
        try:
            mode = os.stat(value).st_mode
        except (OSError, ValueError) as exc:
            raise ConfigError(f"{section}.{key} = {shown(value, 80)} cannot be read: "
                              f"{getattr(exc, 'strerror', None) or exc}") from None
        if not stat.S_ISREG(mode):
            what = "a directory" if stat.S_ISDIR(mode) else "a device, FIFO or socket"
            raise ConfigError(f"{section}.{key} = {shown(value, 80)} is {what}, not a regular file")


def replace(cfg: Config, **sections: dict) -> Config:
    """A copy of ``cfg`` with some keys changed, validated like a file: ``replace(cfg, camera={...})``."""
    return validate_config(_merge(cfg.model_dump(), sections))


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"cannot write {value!r} as TOML")


def format_config(cfg: Config) -> str:
    """The configuration as commented TOML (unit, range and description after each key)."""
    out = ["# landsite effective configuration", ""]

    def emit(model: BaseModel, prefix: str) -> None:
        scalars, subs = [], []
        for name, info in type(model).model_fields.items():
            value = getattr(model, name)
            if isinstance(value, dict) and value and all(isinstance(v, BaseModel) for v in value.values()):
                subs += [(f"{name}.{key}", info, v) for key, v in value.items()]  # [section.name.key]
            else:
                (subs if isinstance(value, BaseModel) else scalars).append((name, info, value))
        if scalars and prefix:
            doc = (type(model).__doc__ or "").strip().splitlines()
            out.append(f"[{prefix}]" + (f"  # {doc[0]}" if doc else ""))
        for name, info, value in scalars:
            unit = (info.json_schema_extra or {}).get("unit", "")
            rng = _range_text(info)
            note = ", ".join(p for p in (unit, "" if rng == "any" else rng) if p)
            comment = f"  # {note + ': ' if note else ''}{info.description}"
            if value is None:
                out.append(f"# {name} = (unset){comment}")
            else:
                out.append(f"{name} = {_toml_value(value)}{comment}")
        if scalars and prefix:
            out.append("")
        for name, _, value in subs:
            emit(value, f"{prefix}.{name}" if prefix else name)

    emit(cfg, "")
    return "\n".join(out).rstrip() + "\n"
