"""The saved state of a mission (landsite.mission.checkpoint): generations written whole, every file
checked on reading, no temporaries left behind; and a saved mission checked for meaning on resume
(ranges, shapes, agreement between its files), so that a forged state is refused whatever its digest,
with a fuzz test of the readers."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from damage import JSON, cut_or_flip
from landsite.config import load_config
from landsite.errors import FileFormatError, LandsiteError
from landsite.files import atomic_path
from landsite.mission.checkpoint import STATE_FILE, StateStore, saved_mission
from landsite.mission.events import FrameDone, LevelDone
from landsite.mission.run import Mission
from landsite.segmentation.oracle import OracleSegmenter
from landsite.sim.embedded import EmbeddedSimulator
from opened import outside, watching
from worlds import CLEAN_ORACLE, two_plaza_world

MISSION = {"seed": 3, "sensor": "oracle", "config_digest": "abc", "finished": False, "planner": {},
           "commands": [["fly", 1.0, 2.0, 3.0, 0.0], ["capture"]], "trajectory": [[0.0, 1.0, 2.0, 3.0]],
           "frames": [{"frame_id": 0}], "level_map_info": [], "landing": {"planned_s": 12.5},
           "touchdown": None, "error": None, "timings": {"render": 0.5}, "odometry": [1.0, 2.0, None],
           "computer": None}


def writer(value: float):
    def write(path):
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, x=np.full(4, value))
    return write


def saved(tmp_path, generations: int = 2) -> StateStore:
    """GIVEN a state of ``generations`` saves: 'a' rewritten every time, 'b' only the first time."""
    store = StateStore(tmp_path / "state")
    for g in range(generations):
        writers = {"a": writer(g)} | ({"b": writer(-1.0)} if g == 0 else {})
        store.save({**MISSION, "frames": [{"frame_id": n} for n in range(g + 1)]}, writers,
                   [np.full((2, 2, 3), g, np.uint8) for _ in range(g + 1)])
    return store


def test_a_generation_points_at_the_newest_file_of_each_name(tmp_path):
    store = saved(tmp_path, 3)
    mission, paths, thumbs = StateStore(store.directory).load()
    assert mission["frames"] == [{"frame_id": 0}, {"frame_id": 1}, {"frame_id": 2}]
    assert mission == {**MISSION, "frames": mission["frames"]}  # every field back as it was saved
    assert paths["a"].parent.name == "gen-3" and paths["b"].parent.name == "gen-1"
    with np.load(paths["a"]) as z:
        assert z["x"][0] == 2.0
    assert len(thumbs) == 3
    # only the generations state.json points at are kept, and no temporary file is left
    assert sorted(p.name for p in store.directory.iterdir()) == ["gen-1", "gen-3", STATE_FILE, "thumbs"]
    assert saved_mission(store.directory) == {"finished": False, "seed": 3, "sensor": "oracle", "frames": 3}
    assert saved_mission(tmp_path / "none") is None


def test_a_save_that_fails_leaves_the_previous_generation_whole(tmp_path):
    store = saved(tmp_path)
    before = (store.directory / STATE_FILE).read_bytes()

    def full_disk(path):
        path.write_bytes(b"half")
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space left"):
        store.save(MISSION, {"a": writer(9.0), "b": full_disk}, [])
    assert (store.directory / STATE_FILE).read_bytes() == before
    _, paths, _ = StateStore(store.directory).load()
    with np.load(paths["a"]) as z:
        assert z["x"][0] == 1.0
    assert not [p for p in store.directory.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize(("edit", "message"), [
    (lambda s: s.update(trajectory=[[0.0, 1.0, 2.0, 99.0]]), "was changed after it was saved"),
    (lambda s: s.update(trajectory="somewhere"), r"'trajectory' must be a list of \[t, x, y, z\] points"),
    (lambda s: s.update(seed="3"), "'seed' must be an integer"),
    (lambda s: s.update(finished=1), "'finished' must be true or false"),
    (lambda s: s.update(landing=[12.5]), "'landing' must be an object or null"),
    (lambda s: s.update(hover_frame=None), r"unknown keys \['hover_frame'\]"),
    (lambda s: s.pop("commands"), "has no 'commands'"),
    (lambda s: s.update(extra=1), r"unknown keys \['extra'\]"),
    (lambda s: s.update(version=1), "layout version 1"),
])
def test_an_edited_state_json_is_refused_naming_what_is_wrong(tmp_path, edit, message):
    store = saved(tmp_path)
    state = json.loads(store.path.read_text())
    edit(state)
    store.path.write_text(json.dumps(state))
    with pytest.raises(FileFormatError, match=message):
        StateStore(store.directory).load()


@pytest.mark.parametrize("damage", ["truncate", "remove", "directory"])
def test_a_damaged_array_file_is_refused_naming_it(tmp_path, damage):
    store = saved(tmp_path)
    target = store.directory / "gen-2" / "a.npz"
    if damage == "truncate":
        target.write_bytes(target.read_bytes()[:40])
        message = "a.npz' is corrupt"
    elif damage == "remove":
        target.unlink()
        message = "a.npz' is missing"
    else:
        target.unlink()
        target.mkdir()
        message = "a.npz' is a directory, not a file"
    with pytest.raises(FileFormatError, match=message):
        StateStore(store.directory).load()


def test_state_json_that_is_not_json_or_missing_is_refused(tmp_path):
    store = saved(tmp_path)
    store.path.write_bytes(b"\xff\xfe{")
    with pytest.raises(FileFormatError, match="is not UTF-8 text"):
        StateStore(store.directory).load()
    with pytest.raises(FileFormatError, match="no saved mission"):
        StateStore(tmp_path / "elsewhere").load()


def test_temporaries_of_a_killed_writer_are_removed_on_load_and_when_the_mission_ends(tmp_path):
    store = saved(tmp_path)
    # GIVEN what a writer killed mid-save leaves: a temporary file, a half-made generation folder
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True).stdout.strip()
    left = [store.directory / f".ledger-7.tmp-{dead}.npz", store.directory / f".gen-3.tmp-{dead}.x1y2",
            store.directory / "thumbs" / f".thumb-5.tmp-{dead}.npy"]
    left[0].write_bytes(b"half")
    left[1].mkdir()
    left[2].write_bytes(b"half")
    mine = store.directory / f".ledger-8.tmp-{os.getpid()}.npz"  # a live writer's: kept
    mine.write_bytes(b"being written")
    # WHEN the state is loaded (a resume) THEN they are gone
    StateStore(store.directory).load()
    assert not any(p.exists() for p in left) and mine.exists()
    # and when the mission ends (a save of a finished mission)
    left[0].write_bytes(b"half")
    mine.unlink()
    store.save({**MISSION, "finished": True}, {"a": writer(5.0)}, [])
    assert not left[0].exists()
    assert sorted(p.name for p in store.directory.iterdir()) == ["gen-1", "gen-3", STATE_FILE, "thumbs"]


# ---- a saved mission is checked for meaning, not only for integrity ---------------------------------

CFG = {"oracle": CLEAN_ORACLE, "flight": {"navigation_noise": False},  # every level flown: a longer state
       "mission": {"destination_x": 36.0, "destination_y": 48.0, "direct_confirm": False}}


def _mission(state_dir: Path, progress=None) -> Mission:
    cfg = load_config(overrides=CFG)
    sim = EmbeddedSimulator(cfg, 0, city=two_plaza_world())
    return Mission(cfg, sim, OracleSegmenter(sim, cfg, seed=0), seed=0, sensor="oracle", state_dir=state_dir,
                   progress=progress)


@pytest.fixture(scope="module")
def cut(tmp_path_factory) -> Path:
    """The state of a mission interrupted two frames after its first level close (so that it holds
    trials, a level map and a planner that has decided once)."""
    state_dir = tmp_path_factory.mktemp("cut") / "state"
    closes, frames = [], []

    def interrupt(event):
        closes.extend([1] if isinstance(event, LevelDone) else [])
        frames.extend([1] if isinstance(event, FrameDone) and closes else [])
        if len(frames) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _mission(state_dir, interrupt).run()
    return state_dir


def _copy(cut: Path, tmp: Path) -> Path:
    shutil.copytree(cut, tmp / "state")
    return tmp / "state"


def forge(state_dir: Path, edit_state=None, arrays: dict | None = None) -> None:
    """Edit a saved state as a forger would: change state.json (``edit_state(state)``) and the arrays
    of its files (``arrays``: name -> {array: value}), then recompute every SHA-256 and the digest as
    the module docstring of landsite.mission.checkpoint describes them."""
    path = state_dir / STATE_FILE
    state = json.loads(path.read_text())
    for name, changes in (arrays or {}).items():
        target = state_dir / state["files"][name]["path"]
        with np.load(target) as z:
            data = {k: z[k] for k in z.files}
        data.update(changes)
        with open(target, "wb") as fh:
            np.savez(fh, **data)
        state["files"][name]["sha256"] = hashlib.sha256(target.read_bytes()).hexdigest()
    if edit_state is not None:
        edit_state(state)
    body = {k: v for k, v in state.items() if k != "digest"}
    state["digest"] = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
    path.write_text(json.dumps(state))


def _planner(state_dir: Path) -> dict:
    state = json.loads((state_dir / STATE_FILE).read_text())
    with np.load(state_dir / state["files"]["planner"]["path"]) as z:
        return {k: z[k] for k in z.files}


def test_the_cut_mission_resumes(cut, tmp_path):
    d = _copy(cut, tmp_path)
    # the trials are saved once, as the ledger: no belief grid, no copy of what they say
    assert set(json.loads((d / STATE_FILE).read_text())["files"]) == {"ledger", "planner", "obstacles"}
    m = _mission(d)
    m.resume()
    assert m.level_maps and m.ledger.records and m.frames


def _ledger(state_dir: Path) -> dict:
    state = json.loads((state_dir / STATE_FILE).read_text())
    with np.load(state_dir / state["files"]["ledger"]["path"]) as z:
        return {k: z[k] for k in z.files}


def _all_succeeded(state_dir: Path) -> dict:
    """The saved ledger with every trial a success (pixel counts and outcomes agreeing: a file the
    ledger's own checks pass)."""
    led = _ledger(state_dir)
    return {"trial_n_p": led["trial_n_pc"], "trial_outcomes": np.ones_like(led["trial_outcomes"])}


def _set(key, value):
    def edit(state):
        state[key] = value
    return edit


@pytest.mark.parametrize(("forgery", "message"), [
    (lambda d: {"arrays": {"planner": {"skipped": np.full_like(_planner(d)["skipped"], 100)}}},
     "'skipped' holds level 100, the spec has levels 0..4"),
    (lambda d: {"arrays": {"planner": {"level_maps": _planner(d)["level_maps"][:0]}}},
     "one per level close"),
    (lambda d: {"arrays": {"ledger": _all_succeeded(d)}},
     "the last level map is not the Pr\\(K > kappa\\) of the saved ledger's trials"),
    (lambda d: {"edit_state": lambda s: s.update(frames=s["frames"][:-1])}, "has 3 thumbnails of 2 frames"),
    (lambda d: {"edit_state": lambda s: s.update(thumbs=s["thumbs"][:-1])}, "3 frames but 2 thumbnails"),
    (lambda d: {"edit_state": _set("commands", [["teleport", 1.0]])}, "'commands' must be a list of"),
    (lambda d: {"edit_state": _set("seed", 2**70)}, r"'seed' must be an integer in \[0, 4294967295\]"),
    (lambda d: {"edit_state": _set("timings", {"render": -5.0})}, "'timings' must be an object of numbers"),
])
def test_a_forged_state_is_refused_whatever_its_digest(cut, tmp_path, forgery, message):
    d = _copy(cut, tmp_path)
    forge(d, **forgery(d))
    with pytest.raises(FileFormatError, match=message) as err:
        _mission(d).resume()
    assert len(str(err.value)) < 300


def test_a_file_named_outside_the_state_or_not_a_file_is_refused_at_once(cut, tmp_path):
    secret = tmp_path / "secret.npz"
    secret.write_bytes(b"outside")
    for path, message in (("../secret.npz", "the file of 'planner' must be gen-<g>/planner.npz"),
                          (str(secret), "must be gen-<g>/planner.npz"),
                          ("gen-1/../../secret.npz", "must be gen-<g>/planner.npz"),
                          ("gen-99/planner.npz", "must be gen-<g>/planner.npz of a saved generation"),
                          ("gen-1/planner.npz", r"leads out of its folder \(a symlink to"),
                          ("gen-2/planner.npz", r"leads out of its folder \(a symlink to '/dev/zero'\)"),
                          ("gen-3/planner.npz", "is a FIFO, not a regular file")):
        d = tmp_path / "s"
        shutil.rmtree(d, ignore_errors=True)
        shutil.copytree(cut, d)
        generation = json.loads((d / STATE_FILE).read_text())["generation"]
        for g, target in ((1, None), (2, "/dev/zero"), (3, "fifo")):
            folder = d / f"gen-{g}"
            shutil.rmtree(folder, ignore_errors=True)
            if g == 1:
                folder.symlink_to(tmp_path)
                (tmp_path / "planner.npz").write_bytes(b"x")
            else:
                folder.mkdir()
                if target == "fifo":
                    os.mkfifo(folder / "planner.npz")
                else:
                    (folder / "planner.npz").symlink_to(target)
        forge(d, lambda s, p=path, g=generation: (s["files"]["planner"].update(path=p),
                                                 s.update(generation=max(g, 3))))
        t0 = time.monotonic()
        with watching() as opened, pytest.raises(FileFormatError, match=message):
            _mission(d).resume()
        assert time.monotonic() - t0 < 5.0, path
        assert str(secret) not in opened and "/dev/zero" not in opened and outside(opened, d) == [], path


EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "40"))


@settings(max_examples=EXAMPLES, deadline=5000, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzz_a_damaged_or_forged_state_never_gives_a_traceback_a_hang_or_a_read_outside(cut, data):
    with tempfile.TemporaryDirectory(prefix="s", dir="/tmp") as tmp:
        d = _copy(cut, Path(tmp))
        files = sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.is_file())
        kind = data.draw(st.sampled_from(["truncate", "flip", "value", "array", "path"]), label="kind")
        redigest = data.draw(st.booleans(), label="digest recomputed")
        if kind in ("truncate", "flip"):
            target = d / data.draw(st.sampled_from(files), label="file")
            cut_or_flip(data, target, kind)
            if redigest and target.suffix == ".npz" and kind == "flip":
                name = target.stem
                forge(d, lambda s, n=name, t=target: s["files"][n].update(
                    sha256=hashlib.sha256(t.read_bytes()).hexdigest()) if n in s["files"] else None)
        elif kind == "array":
            name = data.draw(st.sampled_from(["ledger", "planner", "obstacles"]), label="file")
            state = json.loads((d / STATE_FILE).read_text())
            with np.load(d / state["files"][name]["path"]) as z:
                key = data.draw(st.sampled_from(sorted(z.files)), label="array")
                old = z[key]
            shape = tuple(data.draw(st.lists(st.integers(0, 6), max_size=3), label="shape"))
            value = data.draw(st.sampled_from(["same shape", "new shape"]), label="how")
            fills = [-1, 0, 1, 7, 100] + ([np.nan, np.inf, 1e300] if old.dtype.kind == "f" else [])
            new = (np.full_like(old, data.draw(st.sampled_from(fills), label="fill"))
                   if value == "same shape" and old.dtype.kind in "fiub" else np.zeros(shape, old.dtype))
            forge(d, arrays={name: {key: new}})
        else:
            state = json.loads((d / STATE_FILE).read_text())
            if kind == "path":
                name = data.draw(st.sampled_from(sorted(state["files"])), label="file")
                value = data.draw(st.sampled_from(["../x.npz", "/dev/zero", "gen-0/x.npz", "", ".",
                                                   f"gen-1/{name}.npz", "thumbs/thumb-0.npy"])
                                  | st.text(max_size=20), label="path")
                edit = lambda s, n=name, v=value: s["files"][n].update(path=v)  # noqa: E731
            else:
                key = data.draw(st.sampled_from(sorted(state)), label="key")
                value = data.draw(JSON, label="value")
                edit = lambda s, k=key, v=value: s.update({k: v})  # noqa: E731
            if redigest:
                forge(d, edit)
            else:
                edit(state)
                (d / STATE_FILE).write_text(json.dumps(state))
        t0 = time.monotonic()
        with watching() as opened, mock.patch.object(Mission, "_replay"):  # the readers, not the replay
            try:
                _mission(d).resume()
            except LandsiteError as exc:
                message = str(exc)
                assert "\n" not in message and len(message) < 300, message
        assert time.monotonic() - t0 < 5.0
        assert outside(opened, d) == []
