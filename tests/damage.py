"""Damage for the tests of untrusted input and of outputs that must survive: random bytes cut or
flipped, random JSON values (hypothesis), and a disk that fills up."""

from __future__ import annotations

import errno
import os
from pathlib import Path

from hypothesis import strategies as st

#: Any JSON value (hypothesis): what a hand-edited or forged file may hold where a number belongs.
JSON = st.recursive(st.none() | st.booleans() | st.integers(-2**70, 2**70)
                    | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8),
                    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=6), inner,
                                                                                max_size=5),
                    max_leaves=12)


def cut_or_flip(data, target: Path, kind: str) -> None:
    """Truncate the file ``target`` at a random byte (``kind`` "truncate") or flip one random bit of
    it ("flip"), drawn from the hypothesis ``data``."""
    raw = bytearray(target.read_bytes())
    at = data.draw(st.integers(0, max(len(raw) - 1, 0)), label="at")
    if kind == "truncate":
        del raw[at:]
    elif raw:
        raw[at] ^= 1 << data.draw(st.integers(0, 7), label="bit")
    target.write_bytes(bytes(raw))


def disk_fills_up(monkeypatch, after: int) -> None:
    """Make the disk full (ENOSPC) for every ``fsync`` of landsite's atomic writes after the first
    ``after``: what a writer sees when the disk fills up part of the way through a set."""
    import landsite.files as files

    real, calls = files.os.fsync, []

    def fsync(fd):
        calls.append(fd)
        if len(calls) > after:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd)

    monkeypatch.setattr(files.os, "fsync", fsync)
