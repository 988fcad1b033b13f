"""Files on disk: atomic output, sets of files, one writer per output folder, and the cache.

* :func:`atomic_path` and the ``write_*_atomic`` helpers: a half-written file never replaces a good
  one; an ``OSError`` names the file it was writing (a full disk says which path filled up).
* :func:`staged_set`: the files of one set (a capture, a mission's report) are written into a
  temporary folder beside them and moved into place only once every one of them is complete, so a
  failure leaves the previous set intact.
* :func:`output_dir`: an output folder with one writer: an advisory lock (:func:`hold_lock`) that a
  second writer finds held, with the holder's pid, host, command and start time; a mark naming the
  command that owns it, so that no command writes over another's outputs (or into its own inputs)
  unless told to; an empty or current-directory path is refused, the temporaries of killed writers
  are removed, and a folder the command created is removed again when the command fails before
  writing anything into it.
* :func:`cache_lock`, :func:`trim_cache`: one builder per cache entry, and a cache that keeps itself
  under its size limit.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import socket
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from landsite.errors import BusyError, FileFormatError, InputError
from landsite.inputs import parse_json, read_text
from landsite.validate import clipped, shown


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it over ``path``.

    The temporary name keeps the suffix of ``path`` (writers such as ``np.savez`` or rasterio pick
    the format from it). If the body raises, the temporary file is removed and ``path`` is left as
    it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_name(path)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"nothing was written to the temporary file {tmp}")
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        if exc.filename not in (None, str(tmp)):
            raise
        # name the file being written, not its temporary (a writer may give no name at all)
        raise type(exc)(exc.errno, exc.strerror or str(exc), str(path)) from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


#: The part of a temporary file's name between its stem and its suffix (see :func:`temporary_name`).
TMP_MARK = ".tmp-"


def temporary_name(path: str | os.PathLike) -> Path:
    """The temporary file :func:`atomic_path` writes before renaming it to ``path``:
    ``.<stem>.tmp-<pid><suffix>`` beside it (the suffix is kept: writers pick the format from it)."""
    path = Path(path)
    return path.with_name(f".{path.stem}{TMP_MARK}{os.getpid()}{path.suffix}")


def stale_temporaries(directory: str | os.PathLike) -> list[Path]:
    """Temporary files and folders in ``directory`` (:func:`temporary_name`, :func:`staged_set`) whose
    writer is no longer running on this host: what a killed process left behind."""
    out = []
    for entry in Path(directory).glob(f".*{TMP_MARK}*"):
        pid = entry.name.rsplit(TMP_MARK, 1)[1].split(".", 1)[0]
        if pid.isdigit() and not _alive(int(pid)):
            out.append(entry)
    return sorted(out)


def remove_stale_temporaries(directory: str | os.PathLike) -> list[Path]:
    """Delete :func:`stale_temporaries` of ``directory``; return what was deleted."""
    removed = []
    for entry in stale_temporaries(directory):
        with contextlib.suppress(FileNotFoundError):
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
            removed.append(entry)
    return removed


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this host (a process of another user counts as running)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of the content of the file at ``path``."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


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


#: Name of the lock file :func:`output_dir` keeps inside an output folder while a command writes it.
OUTPUT_LOCK = ".landsite.lock"


@contextlib.contextmanager
def hold_lock(lock_path: str | os.PathLike, *, wait: bool, holder: dict | None = None) -> Iterator[None]:
    """Hold an exclusive advisory lock (``fcntl.flock``) on the file ``lock_path``, created for it.

    With ``wait`` a second process blocks until the first releases the lock; without, it gets a
    :class:`~landsite.errors.BusyError` at once, whose ``holder`` attribute is what the holder wrote
    (``holder``: a JSON-able dict stored in the lock file while it is held). The lock file is removed
    when the lock is released, so no lock file outlives its holder; a process that opened the file
    just before it was removed notices (another inode) and locks the new one instead.
    """
    import fcntl

    lock_path = Path(lock_path)
    while True:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            holder_now = _read_holder(fd)
            os.close(fd)
            raise BusyError(f"{str(lock_path)!r} is locked by another process", holder_now) from None
        except BaseException:
            os.close(fd)
            raise
        try:
            st = os.stat(lock_path)
        except FileNotFoundError:
            st = None
        mine = os.fstat(fd)
        if st is not None and (st.st_ino, st.st_dev) == (mine.st_ino, mine.st_dev):
            break
        os.close(fd)  # released and removed by its last holder meanwhile: lock the file there now
    try:
        if holder is not None:
            os.ftruncate(fd, 0)
            os.write(fd, json.dumps(holder).encode("utf-8"))
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(lock_path)
        os.close(fd)


def _read_holder(fd: int) -> dict:
    """What the holder of a lock wrote into its lock file ({} while it has written nothing yet)."""
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        data = json.loads(os.read(fd, 65536).decode("utf-8") or "{}")
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


@contextlib.contextmanager
def cache_lock(path: str | os.PathLike) -> Iterator[None]:
    """Hold an exclusive advisory lock on cache entry ``path`` (a ``.lock`` file beside it, removed
    when released).

    Processes that build the same entry at once (two workers of an evaluation flying the same city)
    take turns: the second waits, then finds the entry the first wrote instead of building it again.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with hold_lock(path.with_name(path.name + ".lock"), wait=True):
        yield


def _short_paths(command: str) -> str:
    """``command`` with each long path argument as '.../' and its last part, so that a message
    naming the command shows its subcommand and options whatever folder it ran in.

    >>> _short_paths("landsite fly --seed 2 --out /tmp/a-long-folder/of-the-run/out")
    'landsite fly --seed 2 --out .../out'
    """
    return " ".join(f".../{Path(w).name}" if os.sep in w and len(w) > 24 and Path(w).name else w
                    for w in command.split(" "))


def _holder_text(holder: dict) -> str:
    """'`landsite fly ...` (pid 12 on host h, since 2025-01-01 10:00:00)' from a lock file's holder:
    the command first, so that a message clipped to one line keeps it."""
    if not holder:
        return "a process that is just starting"
    where = f"pid {holder.get('pid', '?')} on {holder.get('host', '?')}" + (
        f", since {holder['started']}" if holder.get("started") else "")
    if not holder.get("command"):
        return f"another landsite run ({where})"
    # its start and end say which command it is; a message stays short
    return f"`{clipped(_short_paths(holder['command']), 70)}` ({where})"


#: Name of the file that marks an output folder with the command that writes it (:func:`output_dir`).
OUTPUT_MARK = ".landsite-out.json"


@contextlib.contextmanager
def output_dir(path: str | os.PathLike, what: str = "--out", *, command: str, owns: Sequence[str] = (),
               overwrite: bool = False, inputs: Sequence[str | os.PathLike | None] = ()) -> Iterator[Path]:
    """The output folder ``path`` of the landsite ``command`` ("fly", "replay" ...), created if needed,
    with this process as its one writer.

    The folder is marked (:data:`OUTPUT_MARK`) with the command that writes it: a folder another
    command marked, or an unmarked one holding anything but the command's own outputs (``owns``:
    names or glob patterns), is refused unless ``overwrite`` (the mark then changes hands). A folder
    that is one of ``inputs`` or lies inside one of them (the recording a replay reads), or holds one
    of them, is always refused. Temporaries that killed writers left in it are removed.

    Raises :class:`~landsite.errors.InputError` for an empty path or the current directory, a file
    in the way, a folder that cannot be written to, another command's folder or an input;
    :class:`~landsite.errors.BusyError` naming the holder (pid, host, command, start time) when
    another process writes into it. The lock (:data:`OUTPUT_LOCK` inside the folder) is held until
    the block ends; folders this call created are removed again when the block fails and left them
    empty (but for the mark). ``what`` names the path in messages.
    """
    raw = str(path)
    path = Path(path)
    if not raw.strip():
        raise InputError(f"{what} {raw!r} is empty: name a directory of its own for the outputs (e.g. "
                         "out/fly)")
    if raw.strip() == "." or path.resolve() == Path.cwd().resolve():
        raise InputError(f"{what} {raw!r} is the current directory: name a directory of its own "
                         "for the outputs (e.g. out/fly)")
    if path.exists() and not path.is_dir():
        raise InputError(f"{what} {raw!r} is a file, not a directory: choose another {what}")
    _check_inputs(path, what, [Path(p) for p in inputs if p is not None])
    created = [p for p in (path, *path.parents) if not p.exists()]
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        _remove_empty(created)
        raise InputError(f"{what} {raw!r} cannot be created or written to: "
                         f"{exc.strerror or exc}") from None
    holder = {"pid": os.getpid(), "host": socket.gethostname(),
              "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv else "",
              "started": time.strftime("%Y-%m-%d %H:%M:%S")}
    with contextlib.ExitStack() as lock:
        try:
            lock.enter_context(hold_lock(path / OUTPUT_LOCK, wait=False, holder=holder))
        except BusyError as exc:
            raise BusyError(f"{what} {raw!r} is being written by {_holder_text(exc.holder)}: wait for "
                            f"it to end, or choose another {what}", exc.holder) from None
        try:
            remove_stale_temporaries(path)
            _claim(path, what, command, owns, overwrite)
            yield path
        except BaseException:
            lock.close()  # the lock file goes first, then the folders left empty
            if created:
                with contextlib.suppress(OSError):
                    if os.listdir(path) == [OUTPUT_MARK]:
                        (path / OUTPUT_MARK).unlink()
            _remove_empty(created)
            raise


def output_owner(path: str | os.PathLike) -> str | None:
    """The command whose mark (:data:`OUTPUT_MARK`) the folder ``path`` carries, or None (no mark, or
    one that cannot be read)."""
    mark_path = Path(path) / OUTPUT_MARK
    try:
        mark = parse_json(read_text(mark_path, "output mark", 4096), str(mark_path))
    except FileFormatError:  # missing, not a regular file, not JSON: no mark
        return None
    command = mark.get("command") if isinstance(mark, dict) else None
    return command if isinstance(command, str) else None


def _claim(path: Path, what: str, command: str, owns: Sequence[str], overwrite: bool) -> None:
    """Mark ``path`` as ``command``'s output folder, or refuse it (:func:`output_dir`)."""
    import fnmatch

    owner = output_owner(path)
    if owner != command and not overwrite:
        if owner is not None:
            raise InputError(f"{what} {str(path)!r} holds the outputs of `landsite {owner}`, not of "
                             f"`landsite {command}`: choose another {what}, or give --overwrite to "
                             "replace them")
        foreign = sorted(n for n in os.listdir(path) if n not in (OUTPUT_LOCK, OUTPUT_MARK)
                         and not any(fnmatch.fnmatch(n, pattern) for pattern in owns))
        if foreign:
            more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
            raise InputError(f"{what} {str(path)!r} holds files `landsite {command}` does not write "
                             f"({shown(foreign[0], 60)}{more}): choose an empty or new {what}, or give "
                             "--overwrite to write there")
    if owner != command:
        write_json_atomic(path / OUTPUT_MARK, {"command": command})


def _check_inputs(out: Path, what: str, inputs: list[Path]) -> None:
    """Refuse an output folder that is, lies inside or holds one of ``inputs``."""
    real = out.resolve()
    for p in inputs:
        where = p.resolve()
        if real == where or real.is_relative_to(where) or where.is_relative_to(real):
            raise InputError(f"{what} {str(out)!r} would write into an input of this command ({str(p)!r}): "
                             f"choose a {what} apart from what it reads")


def _remove_empty(created: list[Path]) -> None:
    """Remove the folders of ``created`` (deepest first) that are empty."""
    for p in created:
        with contextlib.suppress(OSError):
            p.rmdir()


@contextlib.contextmanager
def staged_set(out: str | os.PathLike, names: Sequence[str]) -> Iterator[Path]:
    """Write the files ``names`` of one set into a temporary folder inside ``out``; move them into
    ``out`` when the block ends.

    The body writes any of ``names`` into the yielded folder. Only when it returns are the files
    moved into ``out``, one rename each, after every one of them is complete; a file of the set the
    body did not write is removed from ``out``, so no file of an earlier set is left beside the new
    ones. If the body raises (a full disk, a crash in a writer), the temporary folder is removed and
    ``out`` keeps its previous set. Raises :class:`~landsite.errors.InputError` first when a name is
    taken by a directory (:func:`check_set_names`).
    """
    out = Path(out)
    check_set_names(out, names)
    stage = Path(tempfile.mkdtemp(prefix=f".set{TMP_MARK}{os.getpid()}.", dir=out))
    try:
        try:
            yield stage
        except OSError as exc:
            if exc.filename is None or Path(exc.filename).parent != stage:
                raise
            # name the output the set was writing, not its place in the temporary folder
            raise type(exc)(exc.errno, exc.strerror, str(out / Path(exc.filename).name)) from None
        unknown = sorted(set(os.listdir(stage)) - set(names))
        if unknown:
            raise RuntimeError(f"the set in {stage} holds files it does not declare: {unknown}")
        for name in names:
            src = stage / name
            if src.exists():
                os.replace(src, out / name)
            else:
                with contextlib.suppress(FileNotFoundError):
                    (out / name).unlink()
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def check_set_names(out: str | os.PathLike, names: Sequence[str]) -> None:
    """Raise :class:`~landsite.errors.InputError` if a file of the set ``names`` in ``out`` is a
    directory (or anything but a file): checked before the work that makes the set."""
    out = Path(out)
    for name in names:
        target = out / name
        if target.exists() and not target.is_file():
            raise InputError(f"{str(target)!r} is a directory, not a file: the output {name} cannot be "
                             "written there; remove it or choose another --out")


@dataclass(frozen=True)
class CacheEntry:
    """One cache file: ``path``, ``kind`` and ``version`` (from its name ``<kind>-<version>-...``),
    ``size`` (bytes), ``used`` (its mtime, s since the epoch: :func:`mark_used`), ``current``
    (its version is the one this code writes) and ``problem`` (why it is no usable cache file: a
    symlink, never followed; not a regular file; not a whole archive, e.g. truncated; else None)."""

    path: Path
    kind: str
    version: str
    size: int
    used: float
    current: bool
    problem: str | None = None


def cache_entries(directory: str | os.PathLike, current: dict[str, str] | None = None) -> list[CacheEntry]:
    """The entries named like cache files (:data:`CACHE_PATTERNS`) in ``directory``, each checked
    without following a symlink (see :class:`CacheEntry`); ``current`` maps each kind to the version
    this code writes (None: every file counts as current). Files that vanish meanwhile (another
    process trimming) are skipped."""
    import stat
    import zipfile

    out = []
    for pattern in CACHE_PATTERNS:
        for f in Path(directory).glob(pattern):
            try:
                st = f.lstat()
                problem = ("a symlink (never followed)" if stat.S_ISLNK(st.st_mode)
                           else "not a regular file" if not stat.S_ISREG(st.st_mode)
                           else None if zipfile.is_zipfile(f) else "damaged (not a whole archive)")
            except OSError:
                continue
            kind, _, rest = f.stem.partition("-")
            version = rest.split("-", 1)[0]
            out.append(CacheEntry(f, kind, version, st.st_size, st.st_mtime,
                                  current is None or current.get(kind) == version, problem))
    return out


def cache_others(directory: str | os.PathLike) -> list[Path]:
    """What else ``directory`` holds besides cache files, their locks and temporaries: files
    landsite did not write there, which it leaves alone."""
    names = {e.path.name for e in cache_entries(directory)}
    stale = {p.name for p in stale_temporaries(directory)}
    return sorted(p for p in Path(directory).iterdir()
                  if p.name not in names and p.name not in stale and TMP_MARK not in p.name
                  and not (p.name.endswith(".lock") and p.name[:-5] in names))


def trim_cache(directory: str | os.PathLike, max_bytes: int | None = None, *,
               keep: str | os.PathLike | None = None, current: dict[str, str] | None = None) -> list[Path]:
    """Delete cache files in ``directory`` until they total <= ``max_bytes``: first those with a
    problem (damaged, a symlink), then those of an old code version (not in ``current``, see
    :func:`cache_entries`), then the least recently used.

    ``keep`` (just written or read) never is deleted. ``max_bytes`` defaults to
    :func:`cache_limit_bytes`. Returns the deleted paths.
    """
    limit = cache_limit_bytes() if max_bytes is None else int(max_bytes)
    keep = None if keep is None else Path(keep)
    entries = cache_entries(directory, current)
    total = sum(e.size for e in entries)
    removed = []
    for e in sorted((e for e in entries if e.path != keep),
                    key=lambda e: (e.problem is None, e.current, e.used)):
        if total <= limit:
            break
        remove_entry(e, removed)
        total -= e.size
    return removed


def remove_entry(e: CacheEntry, removed: list[Path]) -> None:
    """Delete cache entry ``e`` (a symlink itself, never what it points at; a directory only when
    empty) and note it in ``removed``."""
    with contextlib.suppress(FileNotFoundError):
        if e.path.is_dir() and not e.path.is_symlink():
            with contextlib.suppress(OSError):
                e.path.rmdir()
                removed.append(e.path)
            return
        e.path.unlink()
        removed.append(e.path)
