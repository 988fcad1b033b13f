"""Argument types and argument groups shared by the subcommands: paths, bounded integers, seeds,
configuration-bounded integers, the output folder, durations."""

from __future__ import annotations

import argparse
from pathlib import Path

from landsite.errors import LandsiteError
from landsite.validate import MAX_SEED, clipped, whole_number


def _path(text: str) -> Path:
    """An argument that names a file or folder: not empty, no NUL character."""
    if not text.strip():
        raise argparse.ArgumentTypeError("the path is empty: name a file or folder")
    if "\x00" in text:
        raise argparse.ArgumentTypeError("the path holds a NUL character")
    return Path(text)


def _int_in(lo: int, hi: int):
    """An integer argument in [lo, hi] (seeds, counts, sizes: the fixed-width types and the resources
    they reach are bounded before anything runs)."""
    def integer(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{clipped(repr(text), 40)} is not an integer") from None
        try:
            return whole_number("the value", value, lo, hi)
        except LandsiteError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return integer


def _config_int(section: str, key: str):
    """An integer argument that sets (or stands for) the parameter ``section.key``: the range is the
    configuration's (:func:`landsite.config.param_range`), read when the argument is parsed."""
    def integer(text: str) -> int:
        from landsite.config import param_range

        return _int_in(*param_range(section, key))(text)

    return integer


#: A seed argument: an unsigned 32-bit integer (:data:`landsite.validate.MAX_SEED`).
_seed = _int_in(0, MAX_SEED)


def _out_arguments(p, help: str, *, default: Path | None = None) -> None:
    """``--out DIR`` and ``--overwrite``, the output folder of a command (landsite.files.output_dir)."""
    if default is None:
        p.add_argument("--out", type=_path, required=True, metavar="DIR", help=help)
    else:
        p.add_argument("--out", type=_path, default=default, metavar="DIR", help=help)
    p.add_argument("--overwrite", action="store_true",
                   help="write into an --out that another landsite command wrote, or that holds other "
                        "files (the files this command writes are replaced; the rest stay); without it "
                        "such a folder is refused")


def _hms(seconds: float) -> str:
    """Seconds as h:mm:ss (progress lines)."""
    s = int(max(seconds, 0.0))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"
