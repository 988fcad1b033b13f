"""The one exception hierarchy of landsite.

Every validation failure raises one of these (never ``assert``), with a message that names the
offending value. All of them derive from :class:`LandsiteError`, so a caller can catch the lot, and
the value-like ones also derive from :class:`ValueError` so that generic code still understands them.
"""

from __future__ import annotations


class LandsiteError(Exception):
    """Base class of every error landsite raises on purpose."""


class ConfigError(LandsiteError, ValueError):
    """A configuration key is unknown, or its value is out of range or of the wrong type."""


class InputError(LandsiteError, ValueError):
    """An argument or input array is invalid (shape, dtype, range, NaN, unknown label ...)."""


class FileFormatError(LandsiteError, ValueError):
    """A file on disk is corrupt, truncated, of the wrong kind, or does not match what was expected."""


class GeometryError(LandsiteError, ValueError):
    """A pose or camera is physically impossible (below ground, inside a building, zero FOV ...)."""


class SimulatorError(LandsiteError, RuntimeError):
    """The simulator (embedded or AirSim) could not do what was asked."""


class SchedulerError(LandsiteError, ConnectionError):
    """A service landsite was told to use (a Dask scheduler) did not answer."""


class ConnectionLostError(LandsiteError, ConnectionError):
    """A simulator landsite talks to over the network (AirSim) did not answer or went away: the
    mission stops (its state saved for ``--resume``), and is never judged as a collision."""


class MissingDependencyError(LandsiteError, ImportError):
    """An optional dependency is not installed; the message says which extra provides it."""


def require(module: str, extra: str):
    """Import an optional dependency or raise :class:`MissingDependencyError` naming its extra.

    >>> require("math", "core").sqrt(4.0)
    2.0
    """
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise MissingDependencyError(
            f"{module!r} is not installed; install it with: pip install 'landsite[{extra}]'"
        ) from exc
