"""The saved state of a mission (landsite.mission.state): generations written whole, every file
checked on reading, no temporaries left behind."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from landsite.errors import FileFormatError
from landsite.files import atomic_path
from landsite.mission.state import STATE_FILE, StateStore, saved_mission

MISSION = {"seed": 3, "sensor": "oracle", "config_digest": "abc", "finished": False, "planner": {},
           "commands": [["fly", 1.0, 2.0, 3.0, 0.0], ["capture"]], "trajectory": [[0.0, 1.0, 2.0, 3.0]],
           "frames": [{"frame_id": 0}], "level_map_info": [], "landing": {"planned_s": 12.5},
           "touchdown": None, "error": None, "timings": {"render": 0.5}, "odometry": [1.0, 2.0, None]}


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
        message = "a.npz' is unreadable"
    with pytest.raises(FileFormatError, match=message):
        StateStore(store.directory).load()


def test_state_json_that_is_not_json_or_missing_is_refused(tmp_path):
    store = saved(tmp_path)
    store.path.write_bytes(b"\xff\xfe{")
    with pytest.raises(FileFormatError, match="is unreadable"):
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
