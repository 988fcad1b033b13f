"""Which files a block of code opens: an audit hook (``sys.addaudithook``, the interpreter's own
record of every ``open``) for the tests that check that a reader never reads outside its folder."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path

_watchers: list[set[str]] = []
_installed = False


def _hook(event: str, args: tuple) -> None:
    if event != "open" or not _watchers or not args:
        return
    path = args[0]
    if isinstance(path, int):  # an open file descriptor: opened before, by path
        return
    try:
        name = os.fsdecode(path)
    except TypeError:
        return
    for watcher in _watchers:
        watcher.add(os.path.abspath(name))


@contextlib.contextmanager
def watching() -> Iterator[set[str]]:
    """Yield the set of absolute paths opened (by ``open``, ``os.open``, numpy, Pillow ...) while the
    block runs."""
    global _installed
    if not _installed:
        sys.addaudithook(_hook)  # hooks cannot be removed: one for the session, active while watched
        _installed = True
    seen: set[str] = set()
    _watchers.append(seen)
    try:
        yield seen
    finally:
        _watchers.remove(seen)


#: Where the interpreter itself may read (its libraries, site-packages, landsite's own data).
_ALLOWED = tuple(str(Path(p).resolve()) for p in {sys.prefix, sys.base_prefix, sys.exec_prefix,
                                                   Path(__file__).parents[1] / "src"})


def outside(opened: set[str], folder: str | os.PathLike) -> list[str]:
    """The paths of ``opened`` outside ``folder`` (symlinks resolved) and outside the interpreter's
    own files."""
    root = str(Path(folder).resolve())
    bad = []
    for p in sorted(opened):
        real = os.path.realpath(p)
        if not (real == root or real.startswith(root + os.sep) or real.startswith(_ALLOWED)):
            bad.append(p)
    return bad
