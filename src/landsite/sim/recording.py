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
the "ready", "capture" and "level_closed" events); :func:`replay` feeds the sensed frames and the
level closes, in order, through a :class:`~landsite.sensing.pipeline.SensingPipeline` built as the
mission built its own, so that with the same segmenter the belief grid and the exceedance after each
close are those of the live mission, bit for bit. :func:`landsite.report.replay.write_replay` writes
them.
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from landsite.belief import BeliefGrid
from landsite.config import Config, validate_config
from landsite.errors import ConfigError, FileFormatError, InputError, LandsiteError
from landsite.files import atomic_path, output_dir, write_json_atomic
from landsite.grid import Grid
from landsite.prior import prior_layers, prior_table
from landsite.sensing.camera import BodyPose, Frame, Intrinsics, Mount, camera_to_world
from landsite.sensing.pipeline import STAGES, SensingPipeline
from landsite.world.prior_map import PriorMap, read_prior_map

#: Identifies a recording's manifest, and its layout version.
FORMAT, VERSION = "landsite-recording", 1
MANIFEST, EVENTS = "recording.json", "events.jsonl"


def _grid_dict(g: Grid) -> dict:
    return {"x0": g.x0, "y0": g.y0, "cell_size": g.cell_size, "rows": g.rows, "cols": g.cols, "crs": g.crs}


class Recorder:
    """Writes a recording into ``path`` while a mission flies: call it with the mission's progress
    events (``recorder(event, info)``; other events are ignored).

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

    def __call__(self, event: str, info: dict) -> None:
        if event == "ready":
            self._start(info["sim"])
        elif event == "capture":
            self._frame(info["frame"], bool(info["sensed"]), info.get("level"))
        elif event == "level_closed":
            self._append({"close": int(info["level"]) + 1})

    def _start(self, sim) -> None:
        d = self._lock.enter_context(output_dir(self.path, "--record"))
        (d / "frames").mkdir(exist_ok=True)
        prior = sim.prior_map()
        for name, arr in (("prior_labels.npy", np.asarray(prior.label)),
                          ("prior_heights.npy", np.asarray(prior.height))):
            with atomic_path(d / name) as tmp, open(tmp, "wb") as fh:
                np.save(fh, arr, allow_pickle=False)
        with atomic_path(d / EVENTS) as tmp:
            tmp.write_bytes(b"")
        write_json_atomic(d / MANIFEST, {
            "format": FORMAT, "version": VERSION, "seed": self.seed, "sensor": self.sensor,
            "config": self.cfg.model_dump(mode="json"), "grid": _grid_dict(prior.grid),
            "prior": {"labels": "prior_labels.npy", "heights": "prior_heights.npy"},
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


@dataclass
class Recording:
    """A recording read from disk (:meth:`load`): its configuration, prior map and events.

    Attributes
    ----------
    path : Path
    cfg : Config, the recorded configuration (or the one given to :meth:`load`)
    prior : PriorMap
    intrinsics : Intrinsics, the header's
    events : list of dict, in flight order (frames and level closes)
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

        Raises :class:`FileFormatError` naming the file and the bad entry for a missing, malformed
        or inconsistent manifest, event line or prior raster.
        """
        path = Path(path)
        man_path = path / MANIFEST
        try:
            man = json.loads(man_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise FileFormatError(f"{str(path)!r} holds no recording ({MANIFEST} is missing)") from None
        except (OSError, ValueError) as exc:
            raise FileFormatError(f"{str(man_path)!r} is not valid JSON: {exc}") from None
        if not isinstance(man, dict) or man.get("format") != FORMAT or man.get("version") != VERSION:
            got = (man.get("format"), man.get("version")) if isinstance(man, dict) else man
            raise FileFormatError(f"{str(man_path)!r} is not a {FORMAT} version {VERSION} manifest (got "
                                  f"{got!r})")
        what = str(man_path)
        if cfg is None:
            try:
                cfg = validate_config(man.get("config") or {})
            except ConfigError as exc:
                raise FileFormatError(f"{what}: its configuration is invalid: {exc}") from None
        try:
            intrinsics = _intrinsics(man["intrinsics"])
            if prior is None:
                g = man["grid"]
                grid = Grid(float(g["x0"]), float(g["y0"]), float(g["cell_size"]), int(g["rows"]),
                            int(g["cols"]), g.get("crs"))
                prior_map = _load_prior(path, man["prior"], grid)
            else:
                labels, heights = prior
                prior_map = read_prior_map(labels, heights, cell_size=cfg.grid.cell_size)
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(f"{what}: missing or malformed entry {exc}") from None
        except LandsiteError as exc:
            raise FileFormatError(f"{what}: {exc}") from None
        ev_path = path / EVENTS
        try:
            lines = ev_path.read_text(encoding="utf-8").splitlines()
        except OSError as exc:
            raise FileFormatError(f"{str(ev_path)!r} cannot be read: {exc}") from None
        events = []
        for n, line in enumerate(lines, start=1):
            if not line.strip():
                continue
            try:
                ev = json.loads(line)
            except ValueError as exc:
                raise FileFormatError(f"{str(ev_path)!r} line {n} is not JSON: {exc}") from None
            if not isinstance(ev, dict) or ("frame" in ev) == ("close" in ev):
                raise FileFormatError(f"{str(ev_path)!r} line {n} is neither a frame nor a close event: "
                                      f"{line[:80]!r}")
            ev["_line"] = n
            events.append(ev)
        return cls(path, cfg, prior_map, intrinsics, events, man.get("seed"), man.get("sensor"))

    def where(self, event: dict) -> str:
        """Where ``event`` lies, for messages: the events file and its line."""
        return f"{str(self.path / EVENTS)!r} line {event.get('_line')}"

    def frame(self, event: dict) -> Frame:
        """The Frame of a frame event (its images read from disk)."""
        where = f"{self.where(event)} (frame {event.get('frame')!r})"
        try:
            k = _intrinsics(event["intrinsics"]) if "intrinsics" in event else self.intrinsics
            pose = BodyPose(**event["pose"])
            mount = Mount(**{**event["mount"], "offset": tuple(event["mount"].get("offset", (0, 0, 0)))}) \
                if "mount" in event else Mount()
            t_wc = (np.asarray(event["t_world_camera"], dtype=np.float64) if "t_world_camera" in event
                    else camera_to_world(pose, mount))
            rgb = _read_rgb(self.path / event["rgb"])
            depth = _read_depth(self.path / event["depth"])
            fid = event["frame"]
            if isinstance(fid, bool) or not isinstance(fid, int) or fid < 0:
                raise InputError(f"frame id must be an integer >= 0, got {fid!r}")
            return Frame(rgb=rgb, depth=depth, t_world_camera=t_wc, intrinsics=k,
                         timestamp=float(event["timestamp"]),
                         altitude=float(event.get("altitude", t_wc[2, 3])), pose=pose, mount=mount,
                         frame_id=fid)
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(f"{where}: missing or malformed entry {exc}") from None
        except LandsiteError as exc:
            raise FileFormatError(f"{where}: {exc}") from None


def _intrinsics(d: dict) -> Intrinsics:
    return Intrinsics(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]), int(d["width"]),
                      int(d["height"]))


def _load_prior(root: Path, files: dict, grid: Grid) -> PriorMap:
    """The recording's prior map (``.npy`` in grid order, or GeoTIFF), which must lie on ``grid``."""
    heights = files.get("heights")
    prior = read_prior_map(root / files["labels"], None if heights is None else root / heights,
                           cell_size=grid.cell_size, x0=grid.x0, y0=grid.y0, crs=grid.crs)
    if prior.grid != grid:
        raise FileFormatError(f"prior labels {files['labels']!r} lie on {prior.grid}, the manifest's grid is "
                              f"{grid}")
    return prior


def _read_rgb(path: Path) -> np.ndarray:
    try:
        if path.suffix.lower() == ".npy":
            return np.load(path, allow_pickle=False)
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))
    except (OSError, ValueError) as exc:
        raise FileFormatError(f"image {str(path)!r} cannot be read: {exc}") from None


def _read_depth(path: Path) -> np.ndarray:
    try:
        d = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise FileFormatError(f"depth {str(path)!r} is not a readable .npy array: {exc}") from None
    if d.dtype.kind != "f":
        raise FileFormatError(f"depth {str(path)!r} must hold float metres (NaN: no hit), got {d.dtype}")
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
    total)`` is called after each event; ``events(event, info)``, a mission progress listener
    (:class:`landsite.report.mcap_log.McapLog`), gets the mission's ``"capture"``, ``"level_closed"``
    and ``"end"`` events. A frame of another level than the open one closes it (as in a flight); a
    recording without recorded closes (``closes_recorded`` false: a ROS 2 bag) also closes its last
    level at the end. Raises :class:`FileFormatError` when a frame's recorded level is not the one
    its altitude gives under the configuration, or a close names a level that is not open.
    """
    if not isinstance(recording, Recording):
        raise InputError(f"replay needs a Recording, got {type(recording).__name__}")
    cfg, prior = recording.cfg, recording.prior
    alpha, beta, _ = prior_layers(prior.label, prior.height, prior_table(cfg.prior.table))
    pipeline = SensingPipeline.from_config(segmenter, BeliefGrid(alpha, beta, n_max=len(cfg.mission.levels)),
                                           prior.grid, cfg, prior_label=prior.label)
    maps, closes = [], []
    frames = sensed = since_close = 0
    last_t = 0.0
    tell = events or (lambda event, info: None)

    def closed_at(closed) -> None:
        nonlocal since_close
        trials = closed.trials
        maps.append(closed.exceedance.astype(np.float32))
        closes.append({"level": closed.level + 1, "altitude_m": trials.altitude, "trials": len(trials),
                       "successes": int(trials.outcomes.sum()), "frames": since_close})
        tell("level_closed", {"level": closed.level, "trials": len(trials), "t": last_t,
                              "exceedance": closed.exceedance, "belief": pipeline.belief})
        since_close = 0

    for n, ev in enumerate(recording.events, start=1):
        where = recording.where(ev)
        if "frame" in ev:
            frames += 1
            if ev.get("sensed", True):
                frame = recording.frame(ev)
                upd = pipeline.process(frame)
                if upd.closed is not None:  # the frame belongs to another level: the open one closed
                    closed_at(upd.closed)
                last_t = max(last_t, frame.timestamp)
                tell("capture", {"frame": frame, "sensed": upd.level is not None,
                                 "level": None if upd.level is None else upd.level + 1})
                level = None if upd.level is None else upd.level + 1
                if "level" in ev and ev["level"] != level:
                    raise FileFormatError(f"{where}: frame {ev['frame']} was recorded at level {ev['level']} "
                                          f"but its altitude {ev.get('altitude')} m is level {level} of the "
                                          f"configuration ({cfg.mission.levels} m)")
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
    tell("end", {})
    level_maps = np.stack(maps) if maps else np.zeros((0, *prior.grid.shape), np.float32)
    return Replay(pipeline.belief, level_maps, closes, frames, sensed, dict(pipeline.timings))


def summary(result: Replay, recording: Recording) -> dict:
    """The numbers of a replay (JSON-able): recording, frames, closes, stage timings."""
    return {"recording": str(recording.path), "seed": recording.seed, "recorded_sensor": recording.sensor,
            "frames": result.frames, "sensed": result.sensed, "closes": result.closes,
            "kappa": recording.cfg.mission.kappa,
            "timings_s": {k: round(result.timings.get(k, 0.0), 4) for k in STAGES}}
