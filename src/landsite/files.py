"""Atomic file output: a half-written file never replaces a good one."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it over ``path``.

    The temporary name keeps the suffix of ``path`` (writers such as ``np.savez`` or rasterio pick
    the format from it). If the body raises, the temporary file is removed and ``path`` is left as
    it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"nothing was written to the temporary file {tmp}")
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike, data) -> Path:
    """Write ``data`` as indented JSON (UTF-8, one trailing newline) to ``path`` atomically; return it."""
    import json

    write_text_atomic(path, json.dumps(data, indent=1) + "\n")
    return Path(path)


#: Default size limit of the cache directory (GiB); ``$LANDSITE_CACHE_MAX_GB`` overrides it.
CACHE_MAX_GB = 4.0
#: The cache's files (cities and their lighting layers): only these are ever trimmed.
CACHE_PATTERNS = ("city-*.npz", "render-*.npz")


def cache_limit_bytes() -> int:
    """The cache size limit: ``$LANDSITE_CACHE_MAX_GB`` GiB if set, else :data:`CACHE_MAX_GB`."""
    from landsite.errors import InputError

    raw = os.environ.get("LANDSITE_CACHE_MAX_GB")
    if raw is None:
        return int(CACHE_MAX_GB * 2**30)
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not value >= 0 or value == float("inf"):
        raise InputError(f"LANDSITE_CACHE_MAX_GB must be a finite number of GiB >= 0, got {raw!r}")
    return int(value * 2**30)


def mark_used(path: str | os.PathLike) -> None:
    """Note that cache file ``path`` was just used (its mtime orders :func:`trim_cache`)."""
    with contextlib.suppress(OSError):
        os.utime(path)


@contextlib.contextmanager
def cache_lock(path: str | os.PathLike) -> Iterator[None]:
    """Hold an exclusive advisory lock on cache entry ``path`` (a ``.lock`` file beside it).

    Processes that build the same entry at once (two workers of an evaluation flying the same city)
    take turns: the second waits, then finds the entry the first wrote instead of building it again.
    """
    import fcntl

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "a") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def trim_cache(keep: str | os.PathLike, max_bytes: int | None = None) -> list[Path]:
    """Delete the least recently used cache files beside ``keep`` until they total <= ``max_bytes``.

    Only files matching :data:`CACHE_PATTERNS` count and are deleted; ``keep`` (just written or read)
    never is. ``max_bytes`` defaults to :func:`cache_limit_bytes`. Files that vanish meanwhile (another
    process trimming) are skipped. Returns the deleted paths.
    """
    keep = Path(keep)
    limit = cache_limit_bytes() if max_bytes is None else int(max_bytes)
    entries = []
    for pattern in CACHE_PATTERNS:
        for f in keep.parent.glob(pattern):
            try:
                st = f.stat()
            except OSError:
                continue
            entries.append((f == keep, st.st_mtime, st.st_size, f))
    entries.sort(key=lambda e: (e[0], e[1]), reverse=True)  # keep first, then the newest
    total, removed = 0, []
    for is_keep, _, size, f in entries:
        total += size
        if total > limit and not is_keep:
            with contextlib.suppress(FileNotFoundError):
                f.unlink()
                removed.append(f)
            with contextlib.suppress(FileNotFoundError):
                f.with_name(f.name + ".lock").unlink()  # its lock (cache_lock), if it had one
    return removed


def check_writable_dir(path: str | os.PathLike) -> Path:
    """Create directory ``path`` if needed and check that a file can be written in it.

    Raises :class:`~landsite.errors.InputError` naming the directory when it cannot be created
    (e.g. a file is in the way) or written to. Returns the path.
    """
    import tempfile

    from landsite.errors import InputError

    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise InputError(
            f"output directory {str(path)!r} cannot be created or written to: {exc.strerror or exc}"
        ) from None
    return path
