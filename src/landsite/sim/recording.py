"""Recordings of what a flight saw, and their replay: the belief maps again, with no simulator.

A recording is a directory (``docs/airsim.md`` describes it for writing one by hand from a real
flight)::

    recording.json      {"format": "landsite-recording", "version": 1, "seed", "sensor",
                         "config": the effective configuration (optional in a hand-written one),
                         "grid": {x0, y0, cell_size, rows, cols, crs},
                         "prior": {"labels": file, "heights": file or null},
                         "intrinsics": {fx, fy, cx, cy, width, height}}
    events.jsonl        one event per line, in flight order:
                          {"frame": id, "rgb": file, "depth": file, "timestamp": s, "altitude": m,
                           "level": 1-based level or null, "sensed": bool, "pose": {x, y, z, yaw, pitch,
                           roll}, "mount": {...} (optional), "t_world_camera": 4 x 4 (optional: else from
                           pose and mount), "intrinsics": {...} (optional: else the header's)}
                          {"close": 1-based level}          -- the mission closed that level
    prior_labels.npy, prior_heights.npy   the prior map in grid order (GeoTIFF also reads)
    frames/NNNNNN.png, frames/NNNNNN.npy  RGB (8-bit, lossless) and planar depth (float32 m, NaN no hit)

A frame with ``sensed`` true went to the sensing pipeline (a level's view); one with ``sensed``
false (taken off every level's altitude) did not change the beliefs. :class:`Recorder` writes a
recording while a mission flies (a ``progress`` listener of :class:`~landsite.mission.run.Mission`:
its Ready, Captured and LevelDone events, :mod:`landsite.mission.events`); :func:`replay` feeds the
sensed frames and the level closes, in order, through a
:class:`~landsite.sensing.pipeline.SensingPipeline` built as the mission built its own, so that
with the same segmenter the belief grid and the exceedance after each close are those of the live
mission, bit for bit. :func:`landsite.report.replay.write_replay` writes them.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from landsite.belief import BeliefGrid
from landsite.config import Config, validate_config
from landsite.errors import ConfigError, FileFormatError, InputError, LandsiteError
from landsite.files import atomic_path, output_dir, write_json_atomic
from landsite.grid import Grid
from landsite.inputs import MiB, inside, load_npy, open_image, parse_json, read_text
from landsite.mission.events import Captured, Ended, LevelDone, MissionEvent, Ready, ignore
from landsite.prior import MAX_RASTER_CELLS, PriorMap, prior_layers, prior_table, read_prior_map
from landsite.sensing.camera import BodyPose, Frame, Intrinsics, Mount, camera_to_world
from landsite.sensing.evidence import EvidenceStore
from landsite.sensing.pipeline import STAGES, SensingPipeline
from landsite.validate import MAX_IMAGE_PX, MAX_SEED, shown

#: Identifies a recording's manifest, and its layout version.
FORMAT, VERSION = "landsite-recording", 1
MANIFEST, EVENTS = "recording.json", "events.jsonl"
#: The prior map of a recording the Recorder writes: labels, heights (``.npy``, grid order).
PRIOR_FILES = ("prior_labels.npy", "prior_heights.npy")


def _grid_dict(g: Grid) -> dict:
    return {"x0": g.x0, "y0": g.y0, "cell_size": g.cell_size, "rows": g.rows, "cols": g.cols, "crs": g.crs}


class Recorder:
    """Writes a recording into ``path`` while a mission flies: call it with the mission's progress
    events (``recorder(event)``: Ready, Captured and LevelDone; other events are ignored).

    ``path`` must not already hold a recording (a new flight never replaces a finished one). Each
    frame's files are written atomically before its event line is appended (and flushed to disk),
    so an interrupted flight leaves a recording that replays up to its last frame.
    """

    def __init__(self, path: str | os.PathLike, cfg: Config, *, seed: int, sensor: str) -> None:
        self.path = Path(path)
        if (self.path / MANIFEST).exists():
            raise InputError(f"{str(self.path)!r} already holds a recording: record into a new directory")
        self.cfg, self.seed, self.sensor = cfg, int(seed), str(sensor)
        self.frames = 0
        self._events = None
        self._lock = contextlib.ExitStack()  # the recording's folder has one writer: this recorder

    def __call__(self, event: MissionEvent) -> None:
        if isinstance(event, Ready):
            self._start(event.sim)
        elif isinstance(event, Captured):
            self._frame(event.frame, event.sensed, event.level)
        elif isinstance(event, LevelDone):
            self._append({"close": event.level + 1})

    def _start(self, sim) -> None:
        d = self._lock.enter_context(output_dir(self.path, "--record", command="record",
                                                owns=(MANIFEST, EVENTS, "frames", *PRIOR_FILES)))
        (d / "frames").mkdir(exist_ok=True)
        prior = sim.prior_map()
        for name, arr in zip(PRIOR_FILES, (np.asarray(prior.label), np.asarray(prior.height)), strict=True):
            with atomic_path(d / name) as tmp, open(tmp, "wb") as fh:
                np.save(fh, arr, allow_pickle=False)
        with atomic_path(d / EVENTS) as tmp:
            tmp.write_bytes(b"")
        write_json_atomic(d / MANIFEST, {
            "format": FORMAT, "version": VERSION, "seed": self.seed, "sensor": self.sensor,
            "config": self.cfg.model_dump(mode="json"), "grid": _grid_dict(prior.grid),
            "prior": dict(zip(("labels", "heights"), PRIOR_FILES, strict=True)),
            "intrinsics": sim.intrinsics.as_dict()})
        self._events = open(d / EVENTS, "a", encoding="utf-8")  # noqa: SIM115 - open for the flight

    def _frame(self, frame: Frame, sensed: bool, level: int | None) -> None:
        stem = f"frames/{frame.frame_id:06d}"
        with atomic_path(self.path / f"{stem}.png") as tmp:
            Image.fromarray(frame.rgb).save(tmp, format="PNG")
        with atomic_path(self.path / f"{stem}.npy") as tmp, open(tmp, "wb") as fh:
            np.save(fh, frame.depth, allow_pickle=False)
        meta = frame.metadata()
        self._append({"frame": int(frame.frame_id), "rgb": f"{stem}.png", "depth": f"{stem}.npy",
                      "timestamp": meta["timestamp"], "altitude": meta["altitude"], "level": level,
                      "sensed": sensed, "pose": meta["pose"], "mount": meta["mount"],
                      "t_world_camera": meta["t_world_camera"], "intrinsics": meta["intrinsics"]})
        self.frames += 1

    def _append(self, entry: dict) -> None:
        if self._events is None:
            raise InputError("the recorder got an event before the simulator was ready")
        self._events.write(json.dumps(entry) + "\n")
        self._events.flush()
        os.fsync(self._events.fileno())

    def close(self) -> None:
        """Close the event file and let the folder go (the recording stays readable at any moment)."""
        if self._events is not None:
            self._events.close()
            self._events = None
        self._lock.close()


#: Largest recording.json and events.jsonl (bytes).
MANIFEST_LIMIT, EVENTS_LIMIT = 16 * MiB, 512 * MiB
#: Largest |coordinate| (m) of a pose, a mount offset or a camera transform's translation: 1000 km.
MAX_COORDINATE_M = 1e6
#: Largest frame id.
MAX_FRAME_ID = 2**31 - 1
#: The keys of a frame event: required, then optional.
FRAME_KEYS = ({"frame", "rgb", "depth", "timestamp", "pose"},
              {"altitude", "level", "sensed", "mount", "t_world_camera", "intrinsics"})
#: The keys of the manifest: required, then optional.
MANIFEST_KEYS = ({"format", "version", "intrinsics"}, {"seed", "sensor", "config", "grid", "prior"})


class RecordingCut(UserWarning):
    """The last line of a recording's events was cut short (the flight was interrupted while it was
    written): the replay goes up to the last whole event."""


@dataclass
class Recording:
    """A recording read from disk (:meth:`load`): its configuration, prior map and events.

    Attributes
    ----------
    path : Path
    cfg : Config, the recorded configuration (or the one given to :meth:`load`)
    prior : PriorMap
    intrinsics : Intrinsics, the header's
    events : list of dict, in flight order (frames and level closes), each checked (:func:`check_event`)
    seed : int or None
    sensor : str or None
    closes_recorded : bool, its level closes are events (else a replay infers them: ROS 2 bags)
    """

    path: Path
    cfg: Config
    prior: PriorMap
    intrinsics: Intrinsics
    events: list[dict]
    seed: int | None = None
    sensor: str | None = None
    closes_recorded: bool = True

    @classmethod
    def load(cls, path: str | os.PathLike, cfg: Config | None = None, prior=None) -> Recording:
        """Read the recording in ``path``; ``cfg`` overrides (or stands in for) its configuration, and
        ``prior`` = (labels, heights or None) raster files its prior map and grid (GeoTIFF, or ``.npy``
        in grid order from 0, 0; the header's ``grid`` and ``prior`` may then be absent).

        Every entry is checked for its type and range (docs/airsim.md), every file it names must lie
        inside ``path``, and a frame id may appear once. A last line cut short (an interrupted
        flight) is left out with a :class:`RecordingCut` notice. Raises :class:`FileFormatError`
        naming the file and the first bad entry for a missing, malformed or inconsistent manifest,
        event line or prior raster, or a recording without events.
        """
        path = Path(path)
        man_path = path / MANIFEST
        if not man_path.exists():
            raise FileFormatError(f"{shown(str(path))} holds no recording ({MANIFEST} is missing)")
        what = shown(str(man_path))
        man = parse_json(read_text(man_path, "recording manifest", MANIFEST_LIMIT), what)
        if not isinstance(man, dict) or man.get("format") != FORMAT or type(man.get("version")) is not int \
                or man["version"] != VERSION:
            got = (man.get("format"), man.get("version")) if isinstance(man, dict) else man
            raise FileFormatError(f"{what} is not a {FORMAT} version {VERSION} manifest (got {shown(got)})")
        check = _Checker(what)
        check.keys("the manifest", man, *MANIFEST_KEYS)
        seed = check.optional(man, "seed", lambda k, v: check.integer(k, v, 0, MAX_SEED))
        sensor = check.optional(man, "sensor", check.string)
        if cfg is None:
            if man.get("config") is not None and not isinstance(man["config"], dict):
                check.fail("config", man["config"], "a table of the configuration")
            try:
                cfg = validate_config(man.get("config") or {})
            except ConfigError as exc:
                raise FileFormatError(f"{what}: its configuration is invalid: {exc}") from None
        intrinsics = check.intrinsics("intrinsics", man["intrinsics"])
        if prior is None:
            for key in ("grid", "prior"):
                if key not in man:
                    raise FileFormatError(f"{what}: missing entry {key!r} (or give the prior map to the "
                                          "replay: --prior LABELS [--dsm DSM])")
            grid = check.grid("grid", man["grid"])
            prior_map = _load_prior(path, check.prior("prior", man["prior"]), grid, what)
        else:
            labels, heights = prior
            try:
                prior_map = read_prior_map(labels, heights, cell_size=cfg.grid.cell_size)
            except InputError as exc:
                raise FileFormatError(str(exc)) from None
        events = read_events(path)
        return cls(path, cfg, prior_map, intrinsics, events, seed, sensor)

    def where(self, event: dict) -> str:
        """Where ``event`` lies, for messages: the events file and its line."""
        return f"{shown(str(self.path / EVENTS))} line {event.get('_line')}"

    def frame(self, event: dict) -> Frame:
        """The Frame of a frame event (checked by :meth:`load`), its images read from disk: each of the
        size of its intrinsics, checked before it is read."""
        where = f"{self.where(event)} (frame {event['frame']})"
        try:
            k = _intrinsics(event["intrinsics"]) if "intrinsics" in event else self.intrinsics
            pose = BodyPose(**event["pose"])
            mount = Mount(**{**event["mount"], "offset": tuple(event["mount"].get("offset", (0, 0, 0)))}) \
                if "mount" in event else Mount()
            t_wc = (np.asarray(event["t_world_camera"], dtype=np.float64) if "t_world_camera" in event
                    else camera_to_world(pose, mount))
            rgb = _read_rgb(inside(self.path, event["rgb"], "rgb"), k, event["rgb"])
            depth = _read_depth(inside(self.path, event["depth"], "depth"), k, event["depth"])
            return Frame(rgb=rgb, depth=depth, t_world_camera=t_wc, intrinsics=k,
                         timestamp=float(event["timestamp"]),
                         altitude=float(event.get("altitude", t_wc[2, 3])), pose=pose, mount=mount,
                         frame_id=event["frame"])
        except LandsiteError as exc:
            raise FileFormatError(f"{where}: {exc}") from None


def read_events(path: str | os.PathLike) -> list[dict]:
    """The checked events of the recording in ``path`` (:func:`check_event`), each with its line
    number as ``_line``; a last line cut short is left out with a :class:`RecordingCut` notice.

    Raises :class:`FileFormatError` naming the line for a line that is not a JSON object, an event
    of the wrong form, a frame id given twice, or a file without a single event.
    """
    ev_path = Path(path) / EVENTS
    name = shown(str(ev_path))
    text = read_text(ev_path, "event file", EVENTS_LIMIT)
    lines = text.splitlines()
    events, seen = [], {}
    for n, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            ev = parse_json(line, f"{name} line {n}")
        except FileFormatError:
            if n == len(lines) and not text.endswith(("\n", "\r")):
                warnings.warn(RecordingCut(f"{name} line {n}, the last, is cut short (the recording was "
                                           f"interrupted): replayed up to line {n - 1}"), stacklevel=2)
                break
            raise
        ev = check_event(ev, f"{name} line {n}")
        if "frame" in ev:
            if ev["frame"] in seen:
                raise FileFormatError(f"{name} line {n}: frame {ev['frame']} is given twice (first on line "
                                      f"{seen[ev['frame']]}): each frame id is recorded once")
            seen[ev["frame"]] = n
        events.append({**ev, "_line": n})
    if not events:
        raise FileFormatError(f"{name} holds no events: nothing to replay")
    return events


def check_event(ev, where: str) -> dict:
    """One event of a recording, checked for its form (docs/airsim.md): a frame, or the close of a
    level. Raises :class:`FileFormatError` naming ``where`` and the first bad entry."""
    check = _Checker(where)
    if not isinstance(ev, dict) or ("frame" in ev) == ("close" in ev):
        raise FileFormatError(f"{where} is neither a frame nor a close event: {shown(ev, 80)}")
    if "close" in ev:
        check.keys("a close event", ev, {"close"}, set())
        check.integer("close", ev["close"], 1, 2**31 - 1)
        return ev
    check.keys("a frame event", ev, *FRAME_KEYS)
    check.integer("frame", ev["frame"], 0, MAX_FRAME_ID)
    for key in ("rgb", "depth"):
        check.string(key, ev[key])
    check.number("timestamp", ev["timestamp"])
    if "altitude" in ev:
        check.number("altitude", ev["altitude"], MAX_COORDINATE_M)
    check.optional(ev, "level", lambda k, v: check.integer(k, v, 1, 2**31 - 1))
    if "sensed" in ev and type(ev["sensed"]) is not bool:
        check.fail("sensed", ev["sensed"], "true or false (without quotes)")
    check.table("pose", ev["pose"], {"x", "y", "z"}, {"yaw", "pitch", "roll"},
                lambda k, v: check.number(f"pose.{k}", v, MAX_COORDINATE_M if k in ("x", "y", "z") else None))
    if "mount" in ev:
        check.table("mount", ev["mount"], set(), {"yaw", "pitch", "roll", "offset"},
                    lambda k, v: check.numbers("mount.offset", v, (3,), MAX_COORDINATE_M) if k == "offset"
                    else check.number(f"mount.{k}", v))
    if "t_world_camera" in ev:
        check.numbers("t_world_camera", ev["t_world_camera"], (4, 4), MAX_COORDINATE_M)
    if "intrinsics" in ev:
        check.intrinsics("intrinsics", ev["intrinsics"])
    return ev


class _Checker:
    """Strict checks of a recording's JSON values; each failure is a :class:`FileFormatError` naming
    ``where``, the key and the value."""

    def __init__(self, where: str) -> None:
        self.where = where

    def fail(self, key: str, value, must: str):
        raise FileFormatError(f"{self.where}: {key!r} must be {must}, got {shown(value, 60)}")

    def keys(self, what: str, obj: dict, required: set, optional: set) -> None:
        missing = sorted(required - set(obj))
        if missing:
            raise FileFormatError(f"{self.where}: {what} needs {missing[0]!r}"
                                  + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
        unknown = sorted(set(obj) - required - optional)
        if unknown:
            raise FileFormatError(f"{self.where}: unknown key {shown(unknown[0], 40)} in {what}"
                                  + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else "")
                                  + f"; known: {', '.join(sorted(required | optional))}")

    def optional(self, obj: dict, key: str, check):
        return None if obj.get(key) is None else check(key, obj[key])

    def string(self, key: str, value) -> str:
        if not isinstance(value, str):
            self.fail(key, value, "a string")
        return value

    def number(self, key: str, value, bound: float | None = None) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or (
                bound is not None and not abs(value) <= bound):
            self.fail(key, value, "a finite number" + (f" of magnitude <= {bound:g}" if bound else ""))
        return float(value)

    def integer(self, key: str, value, lo: int, hi: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            self.fail(key, value, f"an integer in [{lo}, {hi}]")
        return value

    def numbers(self, key: str, value, shape: tuple[int, ...], bound: float) -> None:
        rows = [value] if len(shape) == 1 else value
        if not isinstance(value, list) or len(value) != shape[0] or not all(
                isinstance(r, list) and len(r) == shape[-1] for r in rows):
            self.fail(key, value, "a list of 3 numbers" if shape == (3,) else "a 4 x 4 list of numbers")
        for r in rows:
            for v in r:
                self.number(key, v, bound)

    def table(self, key: str, value, required: set, optional: set, check) -> None:
        if not isinstance(value, dict):
            self.fail(key, value, "an object")
        self.keys(f"{key!r}", value, required, optional)
        for k, v in value.items():
            check(k, v)

    def intrinsics(self, key: str, value) -> Intrinsics:
        self.table(key, value, {"fx", "fy", "cx", "cy", "width", "height"}, set(),
                   lambda k, v: self.integer(f"{key}.{k}", v, 1, MAX_IMAGE_PX) if k in ("width", "height")
                   else self.number(f"{key}.{k}", v, MAX_IMAGE_PX * 1e3))
        try:
            return _intrinsics(value)
        except LandsiteError as exc:
            raise FileFormatError(f"{self.where}: {exc}") from None

    def grid(self, key: str, value) -> Grid:
        self.table(key, value, {"x0", "y0", "cell_size", "rows", "cols"}, {"crs"},
                   lambda k, v: (self.integer(f"{key}.{k}", v, 1, 2**31 - 1) if k in ("rows", "cols")
                                 else None if k == "crs" and v is None
                                 else self.string(f"{key}.{k}", v) if k == "crs"
                                 else self.number(f"{key}.{k}", v, MAX_COORDINATE_M)))
        if value["rows"] * value["cols"] > MAX_RASTER_CELLS:
            raise FileFormatError(f"{self.where}: {key!r} has {value['rows'] * value['cols']} cells, more "
                                  f"than the {MAX_RASTER_CELLS} of a prior raster")
        try:
            return Grid(float(value["x0"]), float(value["y0"]), float(value["cell_size"]), value["rows"],
                        value["cols"], value.get("crs"))
        except LandsiteError as exc:
            raise FileFormatError(f"{self.where}: {exc}") from None

    def prior(self, key: str, value) -> dict:
        self.table(key, value, {"labels"}, {"heights"},
                   lambda k, v: None if k == "heights" and v is None else self.string(f"{key}.{k}", v))
        return value


def _intrinsics(d: dict) -> Intrinsics:
    return Intrinsics(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]), int(d["width"]),
                      int(d["height"]))


def _load_prior(root: Path, files: dict, grid: Grid, what: str) -> PriorMap:
    """The recording's prior map (``.npy`` in grid order, or GeoTIFF, files inside ``root``), which
    must lie on ``grid``."""
    heights = files.get("heights")
    try:
        labels = inside(root, files["labels"], f"{what}: prior labels")
        prior = read_prior_map(labels, None if heights is None else inside(root, heights,
                                                                           f"{what}: prior heights"),
                               cell_size=grid.cell_size, x0=grid.x0, y0=grid.y0, crs=grid.crs,
                               shape=grid.shape)
    except InputError as exc:
        raise FileFormatError(f"{what}: {exc}") from None
    if prior.grid != grid:
        raise FileFormatError(f"prior labels {files['labels']!r} lie on {prior.grid}, the manifest's grid is "
                              f"{grid}")
    return prior


def _read_rgb(path: Path, k: Intrinsics, name: str) -> np.ndarray:
    """A frame's RGB image (``name`` in the recording): ``.npy`` (height, width, 3) uint8, or an image
    file of width x height px."""
    raw = k.width * k.height * 3
    if path.suffix.lower() == ".npy":
        return load_npy(path, "rgb image", raw + 16 * 1024, shape=(k.height, k.width, 3), kinds="u",
                        name=name)
    return open_image(path, "rgb image", 2 * raw + MiB, (k.width, k.height), name=name)


def _read_depth(path: Path, k: Intrinsics, name: str) -> np.ndarray:
    """A frame's planar depth (``name`` in the recording): ``.npy`` (height, width) float metres, NaN
    where nothing was hit; infinite or non-positive depths are refused."""
    d = load_npy(path, "depth", 8 * k.width * k.height + 16 * 1024, shape=(k.height, k.width), kinds="f",
                 name=name)
    bad = ~np.isnan(d) & ~(np.isfinite(d) & (d > 0))
    if bad.any():
        r, c = (int(v) for v in np.argwhere(bad)[0])
        raise FileFormatError(f"depth {shown(name)} holds {float(d[r, c])!r} m at row {r}, column {c}: "
                              "depth is > 0 and finite where something was hit, NaN where nothing was")
    return d.astype(np.float32, copy=False)


@dataclass
class Replay:
    """What a replay rebuilt.

    Attributes
    ----------
    belief : BeliefGrid, after the last event
    level_maps : (n, rows, cols) float32, Pr(K > mission.kappa) after each level close
    closes : list of dict, per close: level (1-based), trials, successes, frames sensed at it
    frames, sensed : int, frame events, and those that went to the pipeline
    timings : dict of str -> float, seconds per pipeline stage
    """

    belief: BeliefGrid
    level_maps: np.ndarray
    closes: list[dict]
    frames: int
    sensed: int
    timings: dict[str, float] = field(default_factory=dict)


def replay(recording: Recording, segmenter, progress=None, events=None) -> Replay:
    """Feed a recording's sensed frames and level closes through a fresh sensing pipeline.

    The pipeline is built as :class:`~landsite.mission.run.Mission` builds its own: the prior map's
    Beta priors (``prior.table``), the configuration's levels and sensor model. ``progress(done,
    total)`` is called after each event; ``events(event)``, a mission progress listener
    (:class:`landsite.report.mcap_log.McapLog`), gets the mission's Captured, LevelDone and Ended
    events (:mod:`landsite.mission.events`). A frame of another level than the open one closes it (as
    in a flight); a recording without recorded closes (``closes_recorded`` false: a ROS 2 bag) also
    closes its last level at the end. Each frame goes in at its recorded level (one without, at the level its
    altitude gives). Raises :class:`FileFormatError` when a frame's altitude is not its recorded
    level's under the configuration, or a close names a level that is not open.
    """
    if not isinstance(recording, Recording):
        raise InputError(f"replay needs a Recording, got {type(recording).__name__}")
    cfg, prior = recording.cfg, recording.prior
    alpha, beta, _ = prior_layers(prior.label, prior.height, prior_table(cfg.prior.table))
    belief = BeliefGrid(alpha, beta, n_max=len(cfg.mission.levels))
    evidence = EvidenceStore.from_config(prior.grid, cfg, belief, prior_label=prior.label)
    pipeline = SensingPipeline.from_config(segmenter, evidence, cfg)
    maps, closes = [], []
    frames = sensed = since_close = 0
    last_t = 0.0
    tell = events or ignore

    def closed_at(closed) -> None:
        nonlocal since_close
        trials = closed.trials
        maps.append(pipeline.evidence.exceedance.astype(np.float32))
        closes.append({"level": closed.level + 1, "altitude_m": trials.altitude, "trials": len(trials),
                       "successes": int(trials.outcomes.sum()), "frames": since_close})
        tell(LevelDone(closed.level, len(trials), last_t, pipeline.evidence.exceedance, pipeline.belief))
        since_close = 0

    for n, ev in enumerate(recording.events, start=1):
        where = recording.where(ev)
        if "frame" in ev:
            frames += 1
            if ev.get("sensed", True):
                frame = recording.frame(ev)
                # the level the frame was flown at, as recorded; a recording without it (a ROS 2 bag)
                # is read by its altitude
                level = (ev["level"] - 1 if ev.get("level") is not None
                         else pipeline.ledger.level_of(frame.altitude))
                open_level = pipeline.ledger.open_level
                if level is not None and open_level is not None and open_level != level:
                    closed_at(pipeline.close_level())  # a frame of another level closes the open one
                upd = pipeline.process(frame, level)
                if ev.get("level") is not None and upd.level is None:
                    raise FileFormatError(f"{where}: frame {ev['frame']} was recorded at level {ev['level']} "
                                          f"but its altitude {ev.get('altitude')} m is not that level's "
                                          f"under the configuration ({cfg.mission.levels} m, tolerance "
                                          f"{cfg.sensing.level_tolerance:g} m)")
                last_t = max(last_t, frame.timestamp)
                tell(Captured(frame, upd.level is not None, None if upd.level is None else upd.level + 1))
                sensed += 1
                since_close += 1
        else:
            lv = ev["close"]
            open_level = pipeline.ledger.open_level
            if open_level is None or lv != open_level + 1:
                raise FileFormatError(f"{where}: closes level {lv!r}, but "
                                      + ("no level is open" if open_level is None
                                         else f"level {open_level + 1} is open"))
            closed_at(pipeline.close_level())
        if progress is not None:
            progress(n, len(recording.events))
    if not recording.closes_recorded and pipeline.ledger.open_level is not None:
        closed_at(pipeline.close_level())
    tell(Ended(None))
    level_maps = np.stack(maps) if maps else np.zeros((0, *prior.grid.shape), np.float32)
    return Replay(pipeline.belief, level_maps, closes, frames, sensed, dict(pipeline.timings))


def summary(result: Replay, recording: Recording) -> dict:
    """The numbers of a replay (JSON-able): recording, frames, closes, stage timings."""
    return {"recording": str(recording.path), "seed": recording.seed, "recorded_sensor": recording.sensor,
            "frames": result.frames, "sensed": result.sensed, "closes": result.closes,
            "kappa": recording.cfg.mission.kappa,
            "timings_s": {k: round(result.timings.get(k, 0.0), 4) for k in STAGES}}
