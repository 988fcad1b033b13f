"""The one exception hierarchy of landsite.

Every validation failure raises one of these (never ``assert``), with a message that names the
offending value. All of them derive from :class:`LandsiteError`, so a caller can catch the lot, and
the value-like ones also derive from :class:`ValueError` so that generic code still understands them.
"""

from __future__ import annotations

#: Exit status of a command that failed on bad input (a value, a file, a configuration): fix the input.
EXIT_BAD_INPUT = 2
#: Exit status of a command that failed on its environment (a service, a dependency, the disk, a busy
#: folder): the same command can succeed once that is mended.
EXIT_ENVIRONMENT = 1


class LandsiteError(Exception):
    """Base class of every error landsite raises on purpose.

    ``exit_code`` is the exit status of a command that ends with it: :data:`EXIT_BAD_INPUT` for the
    user's input, :data:`EXIT_ENVIRONMENT` for the environment.
    """

    exit_code = EXIT_ENVIRONMENT


class ConfigError(LandsiteError, ValueError):
    """A configuration key is unknown, or its value is out of range or of the wrong type."""

    exit_code = EXIT_BAD_INPUT


class InputError(LandsiteError, ValueError):
    """An argument or input array is invalid (shape, dtype, range, NaN, unknown label ...)."""

    exit_code = EXIT_BAD_INPUT


class FileFormatError(LandsiteError, ValueError):
    """A file on disk is corrupt, truncated, of the wrong kind, or does not match what was expected."""

    exit_code = EXIT_BAD_INPUT


class GeometryError(LandsiteError, ValueError):
    """A pose or camera is physically impossible (below ground, inside a building, zero FOV ...)."""

    exit_code = EXIT_BAD_INPUT


class SimulatorError(LandsiteError, RuntimeError):
    """The simulator (embedded or AirSim) could not do what was asked."""


class SchedulerError(LandsiteError, ConnectionError):
    """A service landsite was told to use (a Dask scheduler) did not answer."""


class ConnectionLostError(LandsiteError, ConnectionError):
    """A simulator landsite talks to over the network (AirSim) did not answer or went away: the
    mission stops (its state saved for ``--resume``), and is never judged as a collision."""


class BusyError(LandsiteError, RuntimeError):
    """Another process holds what this one needs (the lock on an output folder); the message names it.

    ``holder`` is what the holder wrote about itself (pid, host, command, start time; {} if nothing).
    """

    def __init__(self, message: str, holder: dict | None = None) -> None:
        super().__init__(message)
        self.holder = {} if holder is None else dict(holder)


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
