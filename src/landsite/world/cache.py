"""The cache of the embedded world: generated cities and their renderers' lighting layers.

The files live in one directory (:func:`cache_dir`: ``$LANDSITE_CACHE``, else
``~/.cache/landsite``) and are named ``<kind>-<version>-<key>.npz``: ``kind`` is ``city`` or
``render``, ``version`` the first 12 hex digits of that kind's :func:`code_version` (a hash of
landsite's version and of the source files that make such a file's content), ``key`` what the
content depends on (seed and configuration). Every file carries :func:`content_digest` of its
arrays, checked when it is read: a file that fails the check (or cannot be read) is built again, with
a :class:`CacheRebuilt` notice.

After each write the cache is trimmed to ``$LANDSITE_CACHE_MAX_GB`` (:func:`trim`): files of old code
versions go first, then the least recently used. ``landsite cache --show`` prints what is there
(:func:`describe`), ``landsite cache --prune`` removes every file of an old code version and what
killed writers left behind, then trims (:func:`prune`).
"""

from __future__ import annotations

import hashlib
import os
import time
import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from landsite.errors import FileFormatError, InputError
from landsite.files import (
    CacheEntry,
    cache_entries,
    cache_limit_bytes,
    cache_others,
    remove_entry,
    remove_stale_temporaries,
    stale_temporaries,
    trim_cache,
)
from landsite.inputs import MiB, inside, load_npz

#: The source files (relative to ``landsite/world``) whose content each kind of cache file depends on.
SOURCES: dict[str, tuple[str, ...]] = {
    "city": ("canvas.py", "materials.py", "streets.py", "blocks.py", "streetscape.py", "sprites.py",
             "staleness.py", "transients.py", "prior_map.py", "city.py", "../labels.py"),
    "render": ("render.py", "raycast.py"),
}
#: Bump a kind's number when what it builds changes in a way its sources would not show (data files).
GENERATION = {"city": 1, "render": 1}
#: Hex digits of the code version in a cache file's name.
VERSION_DIGITS = 12


class CacheRebuilt(UserWarning):
    """A cache file failed its check (corrupt, changed, not a file) and is being built again."""


def cache_dir(path: str | os.PathLike | None = None) -> Path:
    """The cache directory: ``path``, else ``$LANDSITE_CACHE``, else ``~/.cache/landsite``.

    Raises :class:`InputError` when it names an existing file (not a directory).
    """
    if path is not None:
        d, what = Path(path), "the cache directory"
    elif os.environ.get("LANDSITE_CACHE"):
        d, what = Path(os.environ["LANDSITE_CACHE"]), "$LANDSITE_CACHE"
    else:
        d, what = Path.home() / ".cache" / "landsite", "the cache directory"
    if d.exists() and not d.is_dir():
        raise InputError(f"{what} = {str(d)!r} is a file, not a directory: point $LANDSITE_CACHE at a "
                         "directory (or remove the file)")
    return d


def code_version(kind: str) -> str:
    """SHA-256 (hex) of landsite's version and the sources of cache files of ``kind``."""
    import landsite

    if kind not in SOURCES:
        raise InputError(f"unknown cache kind {kind!r}: one of {', '.join(SOURCES)}")
    h = hashlib.sha256(f"{landsite.__version__}/{kind}/{GENERATION[kind]}".encode())
    here = Path(__file__).parent
    for name in SOURCES[kind]:
        h.update((here / name).read_bytes())
    return h.hexdigest()


def current_versions() -> dict[str, str]:
    """The version tag of each kind of cache file this code writes (kind -> 12 hex digits)."""
    return {kind: code_version(kind)[:VERSION_DIGITS] for kind in SOURCES}


def entry_path(kind: str, key: str, directory: str | os.PathLike | None = None) -> Path:
    """Where the cache file of ``kind`` and ``key`` is: ``<dir>/<kind>-<version>-<key>.npz``."""
    return cache_dir(directory) / f"{kind}-{code_version(kind)[:VERSION_DIGITS]}-{key}.npz"


def content_digest(arrays: Mapping[str, np.ndarray]) -> str:
    """SHA-256 (hex) of the arrays of a cache file: every name, dtype, shape and byte, names sorted
    (a ``digest`` entry itself left out)."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        if name == "digest":
            continue
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(memoryview(a).cast("B") if a.size and a.ndim and a.dtype.kind != "U" else a.tobytes())
    return h.hexdigest()


def check_digest(arrays: Mapping[str, np.ndarray], path: str | os.PathLike) -> None:
    """Raise :class:`FileFormatError` unless ``arrays`` (read from ``path``) match their stored digest."""
    if "digest" not in arrays:
        raise FileFormatError(f"cache file {str(path)!r} has no content digest")
    if str(arrays["digest"]) != content_digest(arrays):
        raise FileFormatError(f"cache file {str(path)!r} does not match its content digest (it was "
                              "changed or damaged after it was written)")


#: Largest cache file read when its reader knows no tighter bound (bytes).
ENTRY_LIMIT = 1024 * MiB


def read_entry(path: str | os.PathLike, limit: int = ENTRY_LIMIT,
               shapes: Mapping[str, tuple] | None = None) -> dict[str, np.ndarray]:
    """The arrays of the cache file ``path``: a regular file inside its folder (a symlink that leads
    out of it is refused, never followed), of at most ``limit`` bytes, each array's declared size
    checked before it is read (:func:`landsite.inputs.load_npz`). Raises
    :class:`~landsite.errors.FileFormatError`: the callers build the entry again."""
    path = Path(path)
    return load_npz(inside(path.parent, path.name, "cache file"), "cache file", limit, shapes, name=path.name)


def notice_rebuilt(path: str | os.PathLike, why: str) -> None:
    """Say (a :class:`CacheRebuilt` warning) that the cache file ``path`` is built again, and why."""
    warnings.warn(CacheRebuilt(f"cache file {str(path)!r} is built again: {why}"), stacklevel=3)


def clear_entry(path: Path) -> None:
    """Make room for the cache file ``path`` when something else is in its place: an empty directory
    is removed (with a notice); anything else raises :class:`FileFormatError` saying to remove it."""
    if not path.exists() or path.is_file():
        return
    try:
        path.rmdir()
    except OSError:
        raise FileFormatError(f"cache entry {str(path)!r} is a directory, not a cache file: remove it "
                              "(landsite cache --show lists the cache)") from None
    notice_rebuilt(path, "it was an empty directory")


def trim(keep: str | os.PathLike) -> list[Path]:
    """Trim the cache beside ``keep`` (just written) to its limit: old code versions first, then the
    least recently used (:func:`landsite.files.trim_cache`)."""
    keep = Path(keep)
    return trim_cache(keep.parent, keep=keep, current=current_versions())


def prune(directory: str | os.PathLike | None = None) -> list[Path]:
    """Remove every cache file of an old code version, every unusable entry (damaged, a symlink:
    the link itself) and the temporaries of killed writers, then trim to the limit; return what was
    removed."""
    d = cache_dir(directory)
    if not d.is_dir():
        return []
    limit = cache_limit_bytes()
    removed = remove_stale_temporaries(d)
    for e in cache_entries(d, current_versions()):
        if not e.current or e.problem is not None:
            remove_entry(e, removed)
    return removed + trim_cache(d, limit, current=current_versions())


def describe(directory: str | os.PathLike | None = None) -> str:
    """What the cache holds, for ``landsite cache --show``: its directory, limit and size, then one
    line per file (kind, code version current or old, size, last use)."""
    d = cache_dir(directory)
    limit = cache_limit_bytes()
    entries: list[CacheEntry] = cache_entries(d, current_versions()) if d.is_dir() else []
    total = sum(e.size for e in entries)
    old = [e for e in entries if not e.current]
    bad = [e for e in entries if e.problem is not None]
    lines = [f"cache {d}: {len(entries)} files, {total / 2**20:.1f} MiB of {limit / 2**30:g} GiB "
             f"($LANDSITE_CACHE_MAX_GB); {len(old)} of an old code version "
             f"({sum(e.size for e in old) / 2**20:.1f} MiB), {len(bad)} unusable"]
    for e in sorted(entries, key=lambda e: (e.kind, e.problem is not None, not e.current, -e.used)):
        used = time.strftime("%Y-%m-%d %H:%M", time.localtime(e.used))
        state = "unusable" if e.problem else "current" if e.current else "old"
        lines.append(f"  {e.kind:<7}{state:<9}{e.size / 2**20:9.1f} MiB  used {used}  {e.path.name}"
                     + (f": {e.problem}" if e.problem else ""))
    stale = stale_temporaries(d) if d.is_dir() else []
    if stale:
        lines.append(f"  {len(stale)} temporary files of killed writers (landsite cache --prune removes "
                     "them)")
    if bad:
        lines.append(f"  {len(bad)} unusable entries: landsite cache --prune removes them (a symlink "
                     "itself, never what it points at)")
    others = cache_others(d) if d.is_dir() else []
    if others:
        lines.append(f"  {len(others)} other files, not landsite's (left alone): "
                     + ", ".join(p.name for p in others[:5]) + (" ..." if len(others) > 5 else ""))
    return "\n".join(lines) + "\n"
