"""The ``landsite`` command line: one subcommand per job.

Each subcommand is an ``_add_<name>(subparsers)`` function below that declares its arguments and
sets ``func``; heavy modules are imported inside the handlers so that ``--help`` stays instant.
Errors of the :class:`~landsite.errors.LandsiteError` family are printed as one line and exit 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from landsite.errors import LandsiteError


def _add_config(sub) -> None:
    p = sub.add_parser(
        "config",
        help="print or check the effective configuration",
        description="Validate a TOML configuration overlaid on the defaults and print the result "
                    "with the unit, allowed range and description of every parameter.",
    )
    p.add_argument("--config", type=Path, help="TOML file overlaid on the defaults")
    p.add_argument("--show", action="store_true",
                   help="print the effective configuration as commented TOML")

    def run(args) -> int:
        from landsite.config import format_config, load_config

        cfg = load_config(args.config)
        if args.show:
            sys.stdout.write(format_config(cfg))
        else:
            print(f"configuration OK{f' ({args.config})' if args.config else ' (defaults)'}")
        return 0

    p.set_defaults(func=run)


#: Every subcommand, in the order ``--help`` lists them.
COMMANDS = [_add_config]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="landsite",
        description="Find a safe landing site for a drone in a dense city "
                    "(multi-resolution probabilistic descent).",
    )
    from landsite import __version__

    parser.add_argument("--version", action="version", version=f"landsite {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``landsite`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except LandsiteError as exc:
        print(f"landsite {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"landsite {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
