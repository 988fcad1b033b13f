"""The one configuration schema of landsite (pydantic).

Every parameter is declared once, here, with its unit, default, allowed range and a one-line
description. A TOML file is overlaid on the defaults; an unknown key or an out-of-range value raises
:class:`~landsite.errors.ConfigError` naming the key, the value and the allowed range.

Sections are added by the modules that need them, but always in this package (the sections of the
mission, of the sensors and of the worlds in a module each, the root and its cross-section checks in
``schema``, loading and printing in ``loading``): no other module invents its own configuration
format. ``landsite config --show`` prints the effective configuration.

Types are strict: a number must be written as a number and a switch as ``true`` / ``false`` (the
string ``"300"`` is not 300 m, ``"yes"`` is not true); a whole number is accepted where a real one
is expected (``size_m = 300``). This package imports only the foundations below it (errors, inputs,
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

from landsite.config.base import CALIBRATION_FILE, ORACLE_FILE, Section, param
from landsite.config.loading import (
    CONFIG_LIMIT,
    FILE_PARAMETERS,
    MAX_DEPTH,
    MAX_ENTRIES,
    check_named_files,
    format_config,
    load_config,
    param_range,
    replace,
    validate_config,
)
from landsite.config.mission import (
    CameraConfig,
    FlightConfig,
    GridConfig,
    MissionConfig,
    PriorConfig,
    PriorMapConfig,
    SensingConfig,
    SensorGroup,
    TruthConfig,
)
from landsite.config.schema import Config, required_clearance_margin
from landsite.config.sensors import OracleConfig, SegmentationConfig
from landsite.config.worlds import (
    AirSimConfig,
    BagConfig,
    CityConfig,
    DepthConfig,
    MavlinkConfig,
    RenderConfig,
)
from landsite.errors import ConfigError

__all__ = [
    "CALIBRATION_FILE",
    "CONFIG_LIMIT",
    "FILE_PARAMETERS",
    "MAX_DEPTH",
    "MAX_ENTRIES",
    "ORACLE_FILE",
    "AirSimConfig",
    "BagConfig",
    "CameraConfig",
    "CityConfig",
    "Config",
    "ConfigError",
    "DepthConfig",
    "FlightConfig",
    "GridConfig",
    "MavlinkConfig",
    "MissionConfig",
    "OracleConfig",
    "PriorConfig",
    "PriorMapConfig",
    "RenderConfig",
    "Section",
    "SegmentationConfig",
    "SensingConfig",
    "SensorGroup",
    "TruthConfig",
    "check_named_files",
    "format_config",
    "load_config",
    "param",
    "param_range",
    "replace",
    "required_clearance_margin",
    "validate_config",
]
