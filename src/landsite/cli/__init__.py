"""The ``landsite`` command line: one subcommand per job.

Each subcommand is an ``_add_<name>(subparsers)`` function that declares its arguments and sets
``func``, in the module of its kind (``maps``, ``segmentation``, ``flying``, ``evaluation``; the
shared argument types in ``arguments``); heavy modules are imported inside the handlers so that
``--help`` stays instant.

A command that fails prints one line, ``landsite <command>: error: ...``, and exits with 2 when the
input was bad (:class:`~landsite.errors.ConfigError`, ``InputError``, ``FileFormatError``,
``GeometryError``) or 1 when the environment failed it (``SimulatorError``,
``MissingDependencyError``, ``SchedulerError``, ``BusyError``, an ``OSError`` such as a full disk or a
denied permission, named with its path); ``landsite --debug <command>`` adds the traceback.
"""

from __future__ import annotations

import argparse
import errno
import sys
import traceback
import warnings

from landsite.cli.evaluation import _add_calibrate, _add_evaluate, _add_experiment
from landsite.cli.flying import _add_airsim, _add_fly, _add_replay
from landsite.cli.maps import _add_cache, _add_capture, _add_city, _add_config, _add_prior
from landsite.cli.segmentation import _add_dataset, _add_train_segmenter
from landsite.errors import EXIT_BAD_INPUT, EXIT_ENVIRONMENT, LandsiteError
from landsite.validate import clipped

#: A failing command's one line (prefix included) is shorter than this many characters.
MESSAGE_LIMIT = 300


class _Parser(argparse.ArgumentParser):
    """The argument parser of every (sub)command: a bad argument is one line, ``landsite fly: error:
    argument --seed: ... (landsite fly --help lists the arguments)``, and exit status 2."""

    def error(self, message: str):
        tail = f" ({self.prog} --help lists the arguments)"
        room = MESSAGE_LIMIT - 1 - len(self.prog) - len(tail) - len(": error: ")
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {clipped(message, room)}{tail}\n")


#: Every subcommand, in the order ``--help`` lists them.
COMMANDS = [_add_config, _add_prior, _add_dataset, _add_train_segmenter, _add_city, _add_capture,
            _add_fly, _add_replay, _add_airsim, _add_evaluate, _add_calibrate, _add_experiment, _add_cache]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = _Parser(
        prog="landsite",
        description="Find a safe landing site for a drone in a dense city "
                    "(multi-resolution probabilistic descent).",
    )
    from landsite import __version__

    parser.add_argument("--version", action="version", version=f"landsite {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="print the traceback of an error, not only its one-line message")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return parser


def os_error_text(exc: OSError) -> str:
    """One line for an ``OSError`` that names its path and what to do (a full disk, no permission)."""
    where = " -> ".join(repr(str(f)) for f in (exc.filename, exc.filename2) if f is not None) or "a file"
    if exc.errno == errno.ENOSPC:
        return f"no space left on the device while writing {where}: free some space there or choose " \
               "another --out"
    if exc.errno == errno.EDQUOT:
        return f"disk quota exceeded while writing {where}: free some space or choose another --out"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return f"permission denied: {where}"
    if exc.errno == errno.EROFS:
        return f"read-only file system: {where}; choose another --out"
    return f"{exc.strerror or exc}: {where}"


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``landsite`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    def say(kind: str, message) -> None:
        """One line on stderr, shorter than :data:`MESSAGE_LIMIT` characters."""
        prefix = f"landsite {args.command}: {kind}: "
        print(prefix + clipped(str(message), MESSAGE_LIMIT - 1 - len(prefix)), file=sys.stderr)

    def notice(message, category, filename, lineno, file=None, line=None) -> None:
        say("notice" if issubclass(category, UserWarning) else "warning", message)

    try:
        with warnings.catch_warnings():
            warnings.showwarning = notice  # one line each, restored on leaving
            return int(args.func(args) or 0)
    except LandsiteError as exc:
        if args.debug:
            traceback.print_exc()
        say("error", exc)
        return exc.exit_code
    except OSError as exc:
        if args.debug:
            traceback.print_exc()
        say("error", os_error_text(exc))
        return EXIT_ENVIRONMENT
    except KeyboardInterrupt:
        print(f"landsite {args.command}: interrupted", file=sys.stderr)
        return 130

