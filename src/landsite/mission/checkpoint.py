"""The saved state of a mission on disk: generations written whole, every file checked on reading.

Layout of a state directory (``landsite fly`` keeps it in ``--out/state``)::

    state.json              the pointer: layout version, the mission's metadata (strict JSON types,
                            :data:`MISSION_FIELDS`), and for each array file of the current
                            generation its path and SHA-256; ``digest`` is the SHA-256 of all the rest
    gen-<g>/<name>.npz      the array files generation g wrote (a generation writes only the files
                            that changed; state.json points at older generations' files for the rest)
    thumbs/thumb-<n>.npy    the captured images' thumbnails, each written once (SHA-256 in state.json)

:meth:`StateStore.save` writes a generation into a temporary folder, renames it to ``gen-<g>`` when
every file is complete, then replaces state.json atomically: until then the previous generation is
the current one, whole. Generation folders state.json no longer points at are removed, and so are the
temporaries a killed writer left behind (:func:`landsite.files.remove_stale_temporaries`), on every
resume and when the mission ends.

:meth:`StateStore.load` refuses (:class:`~landsite.errors.FileFormatError`, naming the file) a
state.json that was edited (its digest), is not of the layout (its types and ranges), or points at a
file that is missing or changed (its SHA-256), or at anything but ``gen-<g>/<name>.npz`` and
``thumbs/thumb-<n>.npy`` as regular files inside the state directory (never an absolute path, a
``..`` or a symlink leading out of it, never a device or a FIFO): a resumed mission either continues
exactly the saved one or does not start.

What the digests protect against, and what not: they are plain SHA-256, which anyone can recompute.
They catch what happens to a state by accident (a truncated or half-written file, a disk error, an
edit by hand that forgot them, files of two missions mixed). They do not authenticate it: a state
edited on purpose, with its digests recomputed, passes them. What stops such a state is that
:meth:`landsite.mission.run.Mission.resume` checks its meaning as well (every value in its range,
every array of its shape, the files agreeing with each other and with the mission: the belief's
trials are the ledger's, the planner's Pr(K > kappa) is the belief's, the replayed simulator arrives
where the saved one was). A forged state that is consistent in all of these (a whole other mission's
evidence, say) is indistinguishable from a genuine one: keep the output folder where only you can
write.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from landsite.errors import FileFormatError
from landsite.files import TMP_MARK, atomic_path, file_sha256, remove_stale_temporaries, write_text_atomic
from landsite.inputs import MiB, inside, open_regular, parse_json, read_text
from landsite.validate import MAX_SEED, shown

#: Version of the saved mission-state layout.
STATE_VERSION = 4
#: The pointer file of a state directory.
STATE_FILE = "state.json"
#: Folder of the thumbnails (immutable, one file per capture).
THUMBS = "thumbs"

# JSON types of state.json, by key: a tuple of Python types, or a callable check(value) -> bool
_NUM = (int, float)


def _list_of(check: Callable[[object], bool]) -> Callable[[object], bool]:
    return lambda v: isinstance(v, list) and all(check(x) for x in v)


def _is(*types) -> Callable[[object], bool]:
    return lambda v: isinstance(v, types) and not (isinstance(v, bool) and bool not in types)


def _dict_of(check: Callable[[object], bool]) -> Callable[[object], bool]:
    return lambda v: isinstance(v, dict) and all(isinstance(k, str) and check(x) for k, x in v.items())


def _optional(check: Callable[[object], bool]) -> Callable[[object], bool]:
    return lambda v: v is None or check(v)


_point = _is(*_NUM)
#: The simulator's commands in the saved log and how many numbers each takes.
COMMANDS = {"fly": 4, "capture": 0, "land": 2, "wait": 1}
#: Largest |coordinate| (m) of a saved command: 1000 km.
MAX_COORDINATE_M = 1e6
#: Largest state.json (bytes), and array file or thumbnail of a saved state.
STATE_LIMIT, ARRAY_LIMIT = 256 * MiB, 512 * MiB
_command = _list_of(lambda x: isinstance(x, str | int | float) and not isinstance(x, bool))
#: The mission's fields in state.json, each with the check of its JSON type.
MISSION_FIELDS: dict[str, tuple[str, Callable[[object], bool]]] = {
    "seed": (f"an integer in [0, {MAX_SEED}]", lambda v: _is(int)(v) and 0 <= v <= MAX_SEED),
    "sensor": ("a string", _is(str)),
    "config_digest": ("a string", _is(str)),
    "finished": ("true or false", _is(bool)),
    "planner": ("an object", _is(dict)),
    "commands": ("a list of commands: ['fly', x, y, z, yaw], ['capture'], ['land', x, y] or ['wait', s]",
                 _list_of(lambda c: _command(c) and len(c) >= 1 and COMMANDS.get(c[0]) == len(c) - 1
                          and all(isinstance(v, int | float) and abs(v) <= MAX_COORDINATE_M for v in c[1:]))),
    "trajectory": ("a list of [t, x, y, z] points",
                   _list_of(lambda p: isinstance(p, list) and len(p) == 4 and all(_point(v) for v in p))),
    "frames": ("a list of objects", _list_of(_is(dict))),
    "level_map_info": ("a list of objects", _list_of(_is(dict))),
    "landing": ("an object or null", _optional(_is(dict))),
    "touchdown": ("an object or null", _optional(_is(dict))),
    "error": ("a string or null", _optional(_is(str))),
    "computer": ("an object (the flight computer's clock) or null", _optional(_is(dict))),
    "timings": ("an object of numbers >= 0 (s)", _dict_of(lambda v: _is(*_NUM)(v) and v >= 0)),
    "odometry": ("a list of 3 numbers >= 0 or nulls (time s, distance m, energy J)",
                 lambda v: isinstance(v, list) and len(v) == 3
                 and all(_optional(lambda x: _point(x) and x >= 0)(x) for x in v)),
}
_ENVELOPE: dict[str, tuple[str, Callable[[object], bool]]] = {
    "version": ("an integer", _is(int)),
    "generation": ("an integer >= 1", lambda v: _is(int)(v) and v >= 1),
    "files": ("an object of {path, sha256}",
              _dict_of(lambda f: isinstance(f, dict) and set(f) == {"path", "sha256"}
                       and all(isinstance(x, str) for x in f.values()))),
    "thumbs": ("a list of SHA-256 strings", _list_of(_is(str))),
    "digest": ("a string", _is(str)),
}


#: Deepest nesting of lists and objects in state.json (the layout itself needs a handful).
MAX_DEPTH = 64


def _odd_value(state) -> str | None:
    """What is wrong with the values of state.json as a whole, or None: nesting deeper than
    :data:`MAX_DEPTH` (every later step walks it), or an infinite number (JSON has no NaN, but 1e400
    reads as infinity)."""
    stack = [(state, "", 0)]
    while stack:
        value, where, depth = stack.pop()
        if isinstance(value, float) and not math.isfinite(value):
            return f"{where or 'a value'} is not a finite number"
        if isinstance(value, dict | list):
            if depth >= MAX_DEPTH:
                return f"{where} is nested more than {MAX_DEPTH} deep"
            items = value.items() if isinstance(value, dict) else enumerate(value)
            stack.extend((item, f"{where}[{shown(key, 30)}]" if where else shown(key, 30), depth + 1)
                         for key, item in items)
    return None


def _digest(state: dict) -> str:
    """SHA-256 of state.json's content without its own ``digest``."""
    body = {k: v for k, v in state.items() if k != "digest"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, allow_nan=False).encode("utf-8")).hexdigest()


class StateStore:
    """The saved state of one mission in ``directory`` (see the module docstring).

    Parameters
    ----------
    directory : path
        The state directory (created by the first :meth:`save`).
    """

    def __init__(self, directory: str | os.PathLike) -> None:
        self.directory = Path(directory)
        self.generation = 0
        self._files: dict[str, dict[str, str]] = {}
        self._thumbs: list[str] = []

    @property
    def path(self) -> Path:
        """The pointer file, ``state.json``."""
        return self.directory / STATE_FILE

    def exists(self) -> bool:
        """Whether a state was saved here."""
        return self.path.is_file()

    @property
    def thumbs(self) -> int:
        """Number of thumbnails saved."""
        return len(self._thumbs)

    def save(self, mission: dict, writers: dict[str, Callable[[Path], object]],
             thumbs: list[np.ndarray]) -> None:
        """Save a new generation: ``writers`` (name -> ``write(path)``) write the array files that
        changed, the other names keep their file of an earlier generation; the thumbnails not saved
        yet are added; then state.json points at all of it, with ``mission`` (:data:`MISSION_FIELDS`)."""
        d = self.directory
        d.mkdir(parents=True, exist_ok=True)
        g = self.generation + 1
        files = dict(self._files)
        if writers:
            final = d / f"gen-{g}"
            stage = Path(tempfile.mkdtemp(prefix=f".gen-{g}{TMP_MARK}{os.getpid()}.", dir=d))
            try:
                for name, write in writers.items():
                    write(stage / f"{name}.npz")
                    files[name] = {"path": f"{final.name}/{name}.npz",
                                   "sha256": file_sha256(stage / f"{name}.npz")}
                if final.exists():  # left by a save that died before state.json pointed at it
                    shutil.rmtree(final)
                os.replace(stage, final)
            finally:
                shutil.rmtree(stage, ignore_errors=True)
        for n in range(len(self._thumbs), len(thumbs)):  # immutable: each written once
            path = d / THUMBS / f"thumb-{n}.npy"
            with atomic_path(path) as tmp, open(tmp, "wb") as fh:
                np.save(fh, thumbs[n], allow_pickle=False)
            self._thumbs.append(file_sha256(path))
        state = {"version": STATE_VERSION, "generation": g, **mission, "files": files,
                 "thumbs": list(self._thumbs)}
        state["digest"] = _digest(state)
        write_text_atomic(self.path, json.dumps(state))
        self.generation, self._files = g, files
        self._remove_unused()
        if mission.get("finished"):
            self.tidy()

    def load(self) -> tuple[dict, dict[str, Path], list[Path]]:
        """The saved mission fields, the array files by name and the thumbnails, all checked.

        Raises :class:`FileFormatError` naming the file: no state, an unreadable or edited
        state.json, one of another layout, or a missing or changed array file or thumbnail.
        """
        d, path = self.directory, self.path
        where = f"mission state {shown(str(path))}"
        if not path.exists():
            raise FileFormatError(f"no saved mission to resume in {shown(str(d))} ({STATE_FILE} is missing)")
        state = parse_json(read_text(path, "mission state", STATE_LIMIT), where)
        if not isinstance(state, dict):
            raise FileFormatError(f"{where} holds {type(state).__name__}, not an object")
        odd = _odd_value(state)
        if odd is not None:
            raise FileFormatError(f"{where}: {odd}")
        if state.get("version") != STATE_VERSION or type(state.get("version")) is not int:
            raise FileFormatError(f"{where} has layout version {shown(state.get('version'), 40)}, not "
                                  f"{STATE_VERSION}: it was saved by another landsite version; fly "
                                  "again with --overwrite")
        for key, (what, check) in {**_ENVELOPE, **MISSION_FIELDS}.items():
            if key not in state:
                raise FileFormatError(f"{where} has no {key!r}")
            if not check(state[key]):
                raise FileFormatError(f"{where}: {key!r} must be {what}, got "
                                      f"{shown(json.dumps(state[key]), 80)}")
        extra = sorted(set(state) - set(_ENVELOPE) - set(MISSION_FIELDS) - {"version"})
        if extra:
            raise FileFormatError(f"{where} has unknown keys {shown(extra, 80)}")
        if state["digest"] != _digest(state):
            raise FileFormatError(f"{where} was changed after it was saved (its digest does not match "
                                  "its content): it cannot be resumed; fly again with --overwrite")
        if len(state["thumbs"]) > len(state["frames"]):
            raise FileFormatError(f"{where} has {len(state['thumbs'])} thumbnails of {len(state['frames'])} "
                                  "frames")
        paths = {name: self._checked(self._array_path(name, f["path"], state["generation"]), f["sha256"])
                 for name, f in state["files"].items()}
        thumbs = [self._checked(inside(d, f"{THUMBS}/thumb-{n}.npy", "thumbnail"), sha)
                  for n, sha in enumerate(state["thumbs"])]
        self.generation, self._files, self._thumbs = state["generation"], state["files"], state["thumbs"]
        self.tidy()
        return {k: state[k] for k in MISSION_FIELDS}, paths, thumbs

    def _array_path(self, name: str, path: str, generation: int) -> Path:
        """The array file ``name`` of state.json, which must be ``gen-<g>/<name>.npz`` for a generation
        g <= ``generation``, inside the state directory."""
        folder, _, file = path.partition("/")
        g = folder.removeprefix("gen-")
        if not (name.isidentifier() and file == f"{name}.npz" and g.isdigit() and g == str(int(g))
                and 1 <= int(g) <= generation):
            raise FileFormatError(f"mission state {shown(str(self.path))}: the file of {shown(name, 40)} "
                                  f"must be gen-<g>/{shown(name, 40)[1:-1]}.npz of a saved generation, "
                                  f"got {shown(path, 60)}")
        return inside(self.directory, path, f"mission state file of {name!r}")

    def _checked(self, path: Path, sha256: str) -> Path:
        """``path`` if it is a regular file holding the content of ``sha256``, else
        :class:`FileFormatError`."""
        if not path.exists():
            raise FileFormatError(f"mission state file {shown(str(path))} is missing: the saved mission is "
                                  "incomplete; fly again with --overwrite")
        try:
            with open_regular(path, "mission state file", ARRAY_LIMIT) as fh:
                h = hashlib.sha256()
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
        except FileFormatError as exc:
            raise FileFormatError(f"{exc}; fly again with --overwrite") from None
        except OSError as exc:
            raise FileFormatError(f"mission state file {shown(str(path))} is unreadable: "
                                  f"{exc.strerror or exc}") from None
        if h.hexdigest() != sha256:
            raise FileFormatError(f"mission state file {shown(str(path))} is corrupt (its SHA-256 is not the "
                                  "one saved: truncated or changed); fly again with --overwrite")
        return path

    def tidy(self) -> list[Path]:
        """Remove generation folders state.json does not point at and the temporaries of writers that
        died; return what was removed."""
        removed = self._remove_unused()
        for d in (self.directory, self.directory / THUMBS):
            if d.is_dir():
                removed += remove_stale_temporaries(d)
        return removed

    def _remove_unused(self) -> list[Path]:
        used = {f["path"].split("/", 1)[0] for f in self._files.values()}
        removed = []
        for gen in self.directory.glob("gen-*"):
            if gen.name not in used and gen.is_dir() and TMP_MARK not in gen.name:
                with contextlib.suppress(FileNotFoundError):
                    shutil.rmtree(gen)
                    removed.append(gen)
        return removed


def saved_mission(directory: str | os.PathLike) -> dict | None:
    """What a state directory holds, for the messages of ``landsite fly``: ``{"finished", "seed",
    "sensor", "frames"}`` read from its state.json as it is, or None when there is no state.json
    (an unreadable one counts as an unfinished mission)."""
    path = Path(directory) / STATE_FILE
    if not path.exists():
        return None
    try:
        state = parse_json(read_text(path, "mission state", STATE_LIMIT), str(path))
        return {"finished": state["finished"] is True, "seed": int(state["seed"]),
                "sensor": str(state["sensor"]), "frames": len(state["frames"])}
    except (FileFormatError, KeyError, TypeError, ValueError):  # ValueError: int() of a non-number
        return {"finished": False, "seed": None, "sensor": None, "frames": None}
