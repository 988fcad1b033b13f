"""The sections of the worlds a mission flies in: the procedural city, its renderer, AirSim, the
autopilot link (MAVLink) and ROS 2 bags."""

from __future__ import annotations

from typing import Literal

from pydantic import (
    model_validator,
)

from landsite.config.base import Section, param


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
    plaza_furniture_per_1000m2: float = param(0.0, "1/(1000 m^2)", "benches, bins and phone booths "
                                              "standing free on the plazas per 1000 m^2 of plaza (0: "
                                              "none)", ge=0, le=100)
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


class DepthConfig(Section):
    """The embedded camera's depth sensor (landsite.world.depth_sensor): exact, or as a stereo or
    RGB-D camera gives it (range error growing with the square of the range, no return from water
    and from low texture, flying pixels at depth steps, a maximum range)."""

    model: Literal["exact", "stereo"] = param("exact", "", "exact: the ray cast's depth; stereo: the "
                                              "sensor model of landsite.world.depth_sensor")
    sigma_at_100m_m: float = param(1.0, "m", "sd of the range error at 100 m; it grows with the square "
                                   "of the range (0.06 m at 25 m, 1.44 m at 120 m)", ge=0, le=100)
    max_range_m: float = param(200.0, "m", "no return from farther", gt=0, le=10_000)
    water_dropout: float = param(1.0, "", "share of the water pixels with no return", ge=0, le=1)
    texture_threshold: float = param(4.0, "DN", "a pixel whose grey level varies by less than this (sd "
                                     "over 5 x 5 px; the read noise alone gives about 2.5) has too "
                                     "little texture to match", ge=0, le=255)
    low_texture_dropout: float = param(0.5, "", "share of the low-texture pixels with no return",
                                       ge=0, le=1)
    edge_jump_m: float = param(1.0, "m", "a depth step to a neighbouring pixel larger than this makes a "
                               "flying pixel possible", gt=0, le=1000)
    flying_pixels: float = param(0.5, "", "share of the pixels beside a step whose depth falls between "
                                 "the two sides", ge=0, le=1)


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
