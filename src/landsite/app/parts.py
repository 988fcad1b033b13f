"""What a mission is made of: the sensor and the simulator by name, checked before anything flies.

:func:`make_simulator` and :func:`make_segmenter` build them (:data:`SIMULATORS`, :data:`SENSORS`);
:func:`default_sensor` picks BiSeNet when its weights and torch are there, and
:func:`check_sensor_available` and :func:`check_simulator_choice` refuse a choice that cannot fly,
naming why. :func:`landsite.app.fly.fly_mission` and the strategies
(:mod:`landsite.app.strategies`) take their parts from here.
"""

from __future__ import annotations

from pathlib import Path

from landsite.errors import InputError, require

#: Sensors a mission can fly with.
SENSORS = ("bisenet", "oracle")
#: Simulators a mission can fly in: the embedded city, or a running AirSim (``landsite.sim.airsim``).
SIMULATORS = ("embedded", "airsim")


def default_sensor(cfg=None) -> str:
    """'bisenet' when torch and BiSeNet weights are there (``segmentation.weights`` of ``cfg`` when
    set, else the shipped ones), else 'oracle'."""
    try:
        from landsite.segmentation.segmenter import SHIPPED_WEIGHTS, sidecar_path
    except ImportError:
        return "oracle"
    configured = None if cfg is None else cfg.segmentation.weights
    if configured is not None:
        return "bisenet"  # asked for by name: a missing file is an error when it is loaded, not a fallback
    return "bisenet" if SHIPPED_WEIGHTS.exists() and sidecar_path(SHIPPED_WEIGHTS).exists() else "oracle"


def check_sensor_available(sensor: str, cfg) -> None:
    """Raise before flying when ``sensor`` cannot be built from ``cfg``: :class:`InputError` for an
    unknown sensor or a missing weights file, :class:`~landsite.errors.FileFormatError` for a bad
    sidecar, :class:`~landsite.errors.MissingDependencyError` naming the extra to install when
    BiSeNet's torch is not there."""
    if sensor not in SENSORS:
        raise InputError(f"unknown sensor {sensor!r}: use one of {', '.join(SENSORS)}")
    if sensor != "bisenet":
        return
    require("torch", "segmentation")
    weights = cfg.segmentation.weights
    if weights is not None:
        if not Path(weights).is_file():
            raise InputError(f"segmentation.weights = {weights!r} is not a file (a BiSeNet .pt beside "
                             "its .json sidecar)")
        from landsite.segmentation.segmenter import read_sidecar

        read_sidecar(weights)


def make_segmenter(sensor: str, sim, cfg, seed: int):
    """The segmenter called ``sensor`` ("oracle" or "bisenet") for ``sim``."""
    if sensor == "oracle":
        from landsite.segmentation.oracle import OracleSegmenter

        return OracleSegmenter(sim, cfg, seed=seed)
    if sensor == "bisenet":
        from landsite.segmentation.segmenter import BiSeNetSegmenter

        return BiSeNetSegmenter(cfg.segmentation)
    raise InputError(f"unknown sensor {sensor!r}: use one of {', '.join(SENSORS)}")


def make_simulator(simulator: str, cfg, seed: int, *, truth_at_capture: bool = False):
    """The simulator called ``simulator`` (:data:`SIMULATORS`), reset with ``seed``: the embedded city
    of ``seed`` (``truth_at_capture`` for the oracle), or the AirSim of ``cfg.airsim``; with
    ``mavlink.connection`` set, flown through that autopilot
    (:class:`landsite.sim.autopilot.AutopilotSimulator`, the named simulator its world)."""
    if simulator == "embedded":
        from landsite.sim.embedded import EmbeddedSimulator

        world = EmbeddedSimulator(cfg, seed, truth_at_capture=truth_at_capture)
    elif simulator == "airsim":
        from landsite.sim.airsim import AirSimSimulator

        world = AirSimSimulator(cfg, seed)
    else:
        raise InputError(f"unknown simulator {simulator!r}: use one of {', '.join(SIMULATORS)}")
    if cfg.mavlink.connection is None:
        return world
    from landsite.sim.autopilot import AutopilotSimulator

    sim = AutopilotSimulator(cfg, world)
    try:
        sim.reset(seed)
    except BaseException:
        sim.close()
        raise
    return sim


def check_simulator_choice(simulator: str, cfg, sensor: str) -> None:
    """Raise :class:`InputError` before flying when ``simulator`` cannot fly this mission."""
    if simulator not in SIMULATORS:
        raise InputError(f"unknown simulator {simulator!r}: use one of {', '.join(SIMULATORS)}")
    if simulator == "embedded":
        return
    if sensor == "oracle" and cfg.airsim.segmentation is None:
        raise InputError("the oracle sensor degrades the truth, and an AirSim flight has truth only with "
                         "airsim.segmentation (a mesh-name -> label mapping): set it, or fly --sensor "
                         "bisenet")
