"""Recordings as untrusted input: the strict format, files kept inside the recording, sizes checked
before reading, a cut last line replayed up to the last whole frame, the documented hand-written
example run as written, and a fuzz test of the reader (truncations, bit flips, path strings, shapes
and values never give a traceback, a hang, or a read outside the recording)."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from damage import JSON, cut_or_flip
from landsite.cli import main
from landsite.config import load_config
from landsite.errors import FileFormatError, LandsiteError
from landsite.labels import NUM_CLASSES, label_id
from landsite.mission.events import Captured, LevelDone, Ready
from landsite.sim.embedded import EmbeddedSimulator
from landsite.sim.recording import EVENTS, MANIFEST, Recorder, Recording, RecordingCut, replay
from opened import outside, watching
from worlds import tower

DOCS = Path(__file__).parents[1] / "docs" / "airsim.md"
#: A small camera (64 x 48 px, 90 deg) so that the fuzz test replays in milliseconds.
SMALL_CAMERA = {"camera": {"width": 64, "height": 48}, "mission": {"hazard_pixels": 1.0},
                "flight": {"navigation_noise": False}}


class PlazaSegmenter:
    """Every pixel plaza (probability 0.99): a segmenter from the frame's size alone."""

    def segment(self, frame):
        h, w = frame.depth.shape
        p = np.full((NUM_CLASSES, h, w), 0.01 / (NUM_CLASSES - 1), np.float32)
        p[label_id("plaza")] = 0.99
        return p


def record(path: Path, overrides: dict = SMALL_CAMERA) -> Path:
    """A recording written by the Recorder of live flights: two frames at level 1 (100 m), a close,
    one frame between levels (not sensed), one at level 2 (80 m), a close."""
    cfg = load_config(overrides=overrides)
    sim = EmbeddedSimulator(cfg, 0, city=tower())
    rec = Recorder(path, cfg, seed=0, sensor="plaza")
    rec(Ready(sim))
    shots = [(45.0, 45.0, 100.0, 1), (55.0, 45.0, 100.0, 1), "close 0", (50.0, 50.0, 90.0, None),
             (45.0, 50.0, 80.0, 2), "close 1"]
    for shot in shots:
        if isinstance(shot, str):
            rec(LevelDone(int(shot.split()[1]), 0, 0.0, None, None))
            continue
        x, y, z, level = shot
        sim.place([x, y, z], math.pi / 2)
        rec(Captured(sim.capture(), level is not None, level))
    rec.close()
    return path


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    return record(tmp_path_factory.mktemp("rec") / "rec")


def copy_of(pristine: Path, tmp_path: Path) -> Path:
    out = tmp_path / "rec"
    shutil.copytree(pristine, out)
    return out


def lines_of(rec: Path) -> list[dict]:
    return [json.loads(line) for line in (rec / EVENTS).read_text().splitlines()]


def write_lines(rec: Path, events: list) -> None:
    (rec / EVENTS).write_text("".join((e if isinstance(e, str) else json.dumps(e)) + "\n" for e in events))


def test_the_pristine_recording_replays(pristine):
    result = replay(Recording.load(pristine), PlazaSegmenter())
    assert (result.frames, result.sensed, len(result.closes)) == (4, 3, 2)


# ---- the strict format, case by case ---------------------------------------------------------------


def _set(key, value):
    def edit(events):
        events[0][key] = value
        return events
    return edit


def _del(key):
    def edit(events):
        del events[0][key]
        return events
    return edit


@pytest.mark.parametrize(("edit", "message"), [
    (_set("sensed", "false"), r"line 1: 'sensed' must be true or false \(without quotes\), got 'false'"),
    (_set("frame", True), r"'frame' must be an integer in \[0, 2147483647\], got True"),
    (_set("frame", -1), r"'frame' must be an integer in \[0, 2147483647\], got -1"),
    (_set("timestamp", "12.5"), "'timestamp' must be a finite number, got '12.5'"),
    (lambda ev: [json.dumps({**ev[0], "timestamp": 123.456789}).replace("123.456789", "1e400"), *ev[1:]],
     "'timestamp' must be a finite number, got inf"),
    (_set("level", 0), r"'level' must be an integer in \[1, "),
    (_set("t_world_camera", np.eye(3).tolist()), "'t_world_camera' must be a 4 x 4 list of numbers"),
    (_set("t_world_camera", [[1e9, 0, 0, 0]] * 4), "'t_world_camera' must be a finite number of magnitude"),
    (_set("pose", {"x": 1.0, "y": 2.0}), "'pose' needs 'z'"),
    (_set("pose", {"x": 1.0, "y": 2.0, "z": 3.0, "heading": 0.0}), "unknown key 'heading' in 'pose'"),
    (_set("mount", {"offset": [0, 0]}), "'mount.offset' must be a list of 3 numbers"),
    (_set("intrinsics", {"fx": 1.0}), "'intrinsics' needs 'cx' \\(and 4 more\\)"),
    (_set("intrinsics", {"fx": 320.0, "fy": 320.0, "cx": 1.0, "cy": 1.0, "width": 60000, "height": 480}),
     r"'intrinsics.width' must be an integer in \[1, 8192\], got 60000"),
    (_set("gps", [1, 2]), "unknown key 'gps' in a frame event"),
    (_del("rgb"), "a frame event needs 'rgb'"),
    (lambda ev: [ev[0], ev[0], *ev[1:]], "line 2: frame 0 is given twice \\(first on line 1\\)"),
    (lambda ev: [ev[0], {**ev[1], "frame": 0}, *ev[2:]], "line 2: frame 0 is given twice"),
    (lambda ev: [{"close": 1, "frame": 3}, *ev], "is neither a frame nor a close event"),
    (lambda ev: [{"close": True}, *ev], r"'close' must be an integer in \[1, "),
    (lambda ev: ['{"frame": 0, "frame": 1}', *ev], "line 1 is not valid JSON: key 'frame' is given twice"),
    (lambda ev: ["[" * 100_000 + "]" * 100_000, *ev], "line 1 is nested too deeply to be read"),
    (lambda ev: ['{"frame": NaN}', *ev], "line 1 is not valid JSON: NaN is not a JSON number"),
    (lambda ev: [], "holds no events: nothing to replay"),
])
def test_a_malformed_event_is_refused_naming_its_line_and_key(pristine, tmp_path, edit, message):
    rec = copy_of(pristine, tmp_path)
    write_lines(rec, edit(lines_of(rec)))
    with pytest.raises(FileFormatError, match=message) as err:
        Recording.load(rec)
    assert len(str(err.value)) < 300 and "\n" not in str(err.value)


@pytest.mark.parametrize(("edit", "message"), [
    (lambda m: {**m, "version": True}, "is not a landsite-recording version 1 manifest"),
    (lambda m: {**m, "version": "1"}, "is not a landsite-recording version 1 manifest"),
    (lambda m: {**m, "notes": "mine"}, "unknown key 'notes' in the manifest"),
    (lambda m: {**m, "seed": -3}, r"'seed' must be an integer in \[0, 4294967295\]"),
    (lambda m: {**m, "grid": {**m["grid"], "rows": 10**9}}, r"'grid' has 50000000000 cells, more than"),
    (lambda m: {**m, "grid": {**m["grid"], "rows": 49}}, r"raster .*prior_labels.npy' declares the shape "
                                                         r"\(50, 50\), expected \(49, 50\)"),
    (lambda m: {**m, "prior": {"labels": "../secret"}}, "climbs out of"),
    (lambda m: {**m, "prior": {"labels": "/etc/passwd"}}, "is an absolute path"),
    (lambda m: {**m, "config": [1]}, "'config' must be a table of the configuration"),
    (lambda m: {**m, "config": {"camera": {"width": "64"}}}, "its configuration is invalid"),
])
def test_a_malformed_manifest_is_refused(pristine, tmp_path, edit, message):
    rec = copy_of(pristine, tmp_path)
    (tmp_path / "secret").write_text("outside")
    man = json.loads((rec / MANIFEST).read_text())
    (rec / MANIFEST).write_text(json.dumps(edit(man)))
    with pytest.raises(FileFormatError, match=message) as err:
        Recording.load(rec)
    assert len(str(err.value)) < 300


def _png_header(width: int, height: int) -> bytes:
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"IEND", b""))


@pytest.mark.parametrize(("damage", "message"), [
    ("rgb ../secret", "rgb '../secret' climbs out of its folder"),
    ("rgb absolute", "is an absolute path"),
    ("rgb symlink out", r"leads out of .* \(a symlink to"),
    ("rgb fifo", "rgb image .* is a FIFO, not a regular file"),
    ("depth /dev/zero", "depth '/dev/zero' is an absolute path: the files of an input folder"),
    ("depth device link", r"leads out of .* \(a symlink to '/dev/zero'\)"),
    ("depth npz", "depth .* is not a .npy array"),
    ("depth huge", r"depth .* declares the shape \(23170, 23170\), expected \(48, 64\)"),
    ("depth inf", "depth .* holds inf m at row 0, column 0"),
    ("depth int", "depth .* holds int32, not an array of the kind expected"),
    ("rgb bomb", "rgb image .* declares too many pixels to decode"),
    ("rgb size", r"rgb image .* is 32 x 24 px, expected 64 x 48 px"),
])
def test_a_frame_file_is_checked_before_it_is_read(pristine, tmp_path, damage, message):
    rec = copy_of(pristine, tmp_path)
    secret = tmp_path / "secret"
    secret.write_text("outside")
    events = lines_of(rec)
    first = events[0]
    kind, how = damage.split(" ", 1)
    if how == "../secret":
        first[kind] = "../secret"
    elif how == "absolute":
        first[kind] = str(secret)
    elif how == "symlink out":
        (rec / "frames" / "link").symlink_to(secret)
        first[kind] = "frames/link"
    elif how == "fifo":
        os.mkfifo(rec / "frames" / "fifo")
        first[kind] = "frames/fifo"
    elif how == "/dev/zero":
        first[kind] = "/dev/zero"
    elif how == "device link":
        (rec / "frames" / "zero.npy").symlink_to("/dev/zero")
        first[kind] = "frames/zero.npy"
    elif how == "npz":
        np.savez(rec / "frames" / "d.npz", depth=np.ones((48, 64), np.float32))
        first[kind] = "frames/d.npz"
    elif how == "huge":
        import io

        buf = io.BytesIO()
        np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False,
                                                   "shape": (23170, 23170)})
        (rec / first["depth"]).write_bytes(buf.getvalue() + bytes(64))
    elif how == "inf":
        np.save(rec / first["depth"], np.full((48, 64), np.inf, np.float32))
    elif how == "int":
        np.save(rec / first["depth"], np.ones((48, 64), np.int32))
    elif how == "bomb":
        (rec / first["rgb"]).write_bytes(_png_header(60000, 60000))
    else:
        from PIL import Image

        Image.fromarray(np.zeros((24, 32, 3), np.uint8)).save(rec / first["rgb"])
    write_lines(rec, events)
    rec_ = Recording.load(rec)
    t0 = time.monotonic()
    with watching() as opened, pytest.raises(FileFormatError, match=message) as err:
        replay(rec_, PlazaSegmenter())
    assert time.monotonic() - t0 < 5.0
    assert str(secret) not in opened and "/dev/zero" not in opened
    assert len(str(err.value)) < 300


def test_a_cut_last_line_is_replayed_up_to_the_last_whole_frame_with_a_notice(pristine, tmp_path, capsys):
    rec = copy_of(pristine, tmp_path)
    text = (rec / EVENTS).read_text()
    lines = text.splitlines()
    cut = "\n".join(lines[:-2]) + "\n" + lines[-2][:25]  # the last frame's line cut mid-write, no close
    (rec / EVENTS).write_text(cut)
    with pytest.warns(RecordingCut, match=f"line {len(lines) - 1}, the last, is cut short"):
        loaded = Recording.load(rec)
    assert [e["_line"] for e in loaded.events] == list(range(1, len(lines) - 1))
    # a cut line that is not the last is an error; so is a last line that is whole but not JSON
    (rec / EVENTS).write_text(cut + "\n" + lines[-1] + "\n")
    with pytest.raises(FileFormatError, match=f"line {len(lines) - 1} is not valid JSON"):
        Recording.load(rec)
    (rec / EVENTS).write_text(cut + "\n")
    with pytest.raises(FileFormatError, match=f"line {len(lines) - 1} is not valid JSON"):
        Recording.load(rec)
    # from the command line: the notice, then the replay of what is whole
    (rec / EVENTS).write_text(cut)
    assert _replay_cli([str(rec), "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr()
    assert "landsite replay: notice: " in err.err and "is cut short" in err.err
    assert "replayed 3 frames (2 sensed) and 1 level closes" in err.out


def _replay_cli(argv: list[str]) -> int:
    """``landsite replay ...`` with the plaza segmenter instead of BiSeNet."""
    from landsite.app import parts

    mp = pytest.MonkeyPatch()
    mp.setattr(parts, "make_segmenter", lambda *a, **k: PlazaSegmenter())
    try:
        return main(["replay", *argv])
    finally:
        mp.undo()


def test_replay_writes_only_into_a_folder_of_its_own(pristine, tmp_path, capsys):
    from landsite.files import output_dir, output_owner

    rec = copy_of(pristine, tmp_path)
    before = {p: p.read_bytes() for p in rec.rglob("*") if p.is_file()}
    # a replay into the recording, or inside it, is refused: it would write into its own input
    for out in (rec, rec / "frames"):
        assert _replay_cli([str(rec), "--out", str(out), "--overwrite"]) == 2
        assert "would write into an input of this command" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in rec.rglob("*") if p.is_file()} == before
    # a mission's folder is refused (its report.html would be replaced) unless --overwrite says so
    fly = tmp_path / "fly"
    with output_dir(fly, command="fly") as d:
        (d / "mission.json").write_text("{}")
        (d / "report.html").write_text("the mission's report")
    assert _replay_cli([str(rec), "--out", str(fly)]) == 2
    err = capsys.readouterr().err
    assert "holds the outputs of `landsite fly`, not of `landsite replay`" in err and len(err) < 300
    assert (fly / "report.html").read_text() == "the mission's report"
    # a folder of its own: written, marked, and again the next time
    out = tmp_path / "out"
    assert _replay_cli([str(rec), "--out", str(out)]) == 0 and output_owner(out) == "replay"
    assert _replay_cli([str(rec), "--out", str(out)]) == 0
    # and a fly into the replay's folder is refused before anything flies
    assert main(["fly", "--sensor", "oracle", "--out", str(out)]) == 2
    assert "holds the outputs of `landsite replay`, not of `landsite fly`" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == [".landsite-out.json", "belief.npz", "level_maps.npz",
                                                     "replay.json", "report.html"]


# ---- the documented example, run as written --------------------------------------------------------


def docs_example() -> str:
    """The Python block of docs/airsim.md's 'Writing a recording by hand' section."""
    text = DOCS.read_text(encoding="utf-8")
    section = text[text.index("### Writing a recording by hand"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_documented_hand_written_recording_runs_as_written_and_replays(tmp_path, monkeypatch):
    # GIVEN a prior map and frames of a real flight (here: the embedded camera over a tower world at
    # the defaults' level 1, 100 m)
    cfg = load_config(overrides={"flight": {"navigation_noise": False}})
    sim = EmbeddedSimulator(cfg, 0, city=tower())
    flight = []
    for t, (x, y) in enumerate([(45.0, 45.0), (55.0, 50.0)]):
        sim.place([x, y, 100.0], math.pi / 2)
        f = sim.capture()
        flight.append((f.rgb, f.depth, f.pose.as_dict(), float(t)))
    prior_labels = sim.prior_map().label
    # WHEN the documentation's code runs in an empty folder, as it is written
    monkeypatch.chdir(tmp_path)
    exec(compile(docs_example(), str(DOCS), "exec"), {"prior_labels": prior_labels, "flight": flight})
    # THEN it is a recording that replays with the defaults: two frames at level 1, one close
    result = replay(Recording.load(tmp_path / "rec"), PlazaSegmenter())
    assert (result.frames, result.sensed, len(result.closes)) == (2, 2, 1)
    assert result.closes[0]["trials"] > 0


# ---- the fuzz test -----------------------------------------------------------------------------------

#: Names that try to leave the recording or block its reader (resolved in the copy being read).
HOSTILE = ["../secret", "frames/../../secret", "/dev/zero", "frames/fifo", "frames/out", "frames/zero",
           "frames", ".", "", "frames/000000.png\x00x", "//etc/passwd", "frames/./000001.npy"]
def _damage(data, rec: Path) -> None:
    """One random damage to the recording in ``rec``, drawn from ``data``."""
    files = sorted(str(p.relative_to(rec)) for p in rec.rglob("*") if p.is_file() and not p.is_symlink())
    kind = data.draw(st.sampled_from(["truncate", "flip", "path", "shape", "value"]), label="kind")
    if kind in ("truncate", "flip"):
        cut_or_flip(data, rec / data.draw(st.sampled_from(files), label="file"), kind)
        return
    if kind == "shape":
        shape = tuple(data.draw(st.lists(st.integers(0, 70), max_size=3), label="shape"))
        dtype = data.draw(st.sampled_from(["<f4", "<f8", "<i4", "|u1", "|b1", "<c8"]), label="dtype")
        name = data.draw(st.sampled_from(["frames/000000.npy", "prior_labels.npy", "prior_heights.npy"]))
        np.save(rec / name, np.ones(shape, dtype))
        return
    events = (rec / EVENTS).read_text().splitlines()
    man = json.loads((rec / MANIFEST).read_text())
    where = data.draw(st.integers(-1, len(events) - 1), label="line")  # -1: the manifest
    top = man if where < 0 else json.loads(events[where])
    if kind == "path":
        owner, names = (top["prior"], ["labels", "heights"]) if where < 0 else \
            (top, [k for k in ("rgb", "depth") if k in top])
        if not names:
            return
        owner[data.draw(st.sampled_from(names), label="key")] = data.draw(
            st.sampled_from(HOSTILE) | st.text(max_size=20), label="path")
    else:
        owner = top
        key = data.draw(st.sampled_from([*sorted(top), "new"]), label="key")
        if isinstance(top.get(key), dict) and top[key] and data.draw(st.booleans(), label="deeper"):
            owner = top[key]
            key = data.draw(st.sampled_from(sorted(owner)), label="subkey")
        owner[key] = data.draw(JSON, label="value")
    if where < 0:
        (rec / MANIFEST).write_text(json.dumps(top))
    else:
        events[where] = json.dumps(top)
        (rec / EVENTS).write_text("\n".join(events) + "\n")


#: Examples of each fuzz test ($FUZZ_EXAMPLES runs more: a longer search for what the suite may miss).
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "60"))


@settings(max_examples=EXAMPLES, deadline=5000, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzz_a_damaged_recording_never_gives_a_traceback_a_hang_or_a_read_outside(pristine, data):
    with tempfile.TemporaryDirectory(prefix="r", dir="/tmp") as tmp:
        tmp = Path(tmp)
        rec = tmp / "rec"
        shutil.copytree(pristine, rec)
        (tmp / "secret").write_text("outside")
        os.mkfifo(rec / "frames" / "fifo")
        (rec / "frames" / "out").symlink_to(tmp / "secret")
        (rec / "frames" / "zero").symlink_to("/dev/zero")
        _damage(data, rec)
        t0 = time.monotonic()
        with watching() as opened, warnings.catch_warnings():
            warnings.simplefilter("ignore", RecordingCut)
            try:
                replay(Recording.load(rec), PlazaSegmenter())
            except LandsiteError as exc:
                message = str(exc)
                assert "\n" not in message and len(message) < 300, message
        assert time.monotonic() - t0 < 5.0
        assert outside(opened, rec) == []
