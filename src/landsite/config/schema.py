"""The root of the schema, :class:`Config`, and the checks that span its sections."""

from __future__ import annotations

import math

from pydantic import (
    PrivateAttr,
    model_validator,
)

from landsite.config.base import Section
from landsite.config.mission import (
    CameraConfig,
    FlightConfig,
    GridConfig,
    MissionConfig,
    PriorConfig,
    PriorMapConfig,
    SensingConfig,
    TruthConfig,
)
from landsite.config.sensors import OracleConfig, SegmentationConfig
from landsite.config.worlds import (
    AirSimConfig,
    BagConfig,
    CityConfig,
    DepthConfig,
    MavlinkConfig,
    RenderConfig,
)
from landsite.errors import InputError
from landsite.levels import levels_of
from landsite.validate import focal_from_hfov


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
    depth: DepthConfig = DepthConfig()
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
