"""The command line at its edges: one writer per --out, sets replaced whole, a saved mission never
lost, and every failure one line with its exit code (2: bad input, 1: the environment), leaving the
previous outputs as they were and no temporary file behind."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from damage import disk_fills_up
from landsite.cli import main
from landsite.errors import FileFormatError
from landsite.files import OUTPUT_LOCK, OUTPUT_MARK

FLY = ["fly", "--seed", "2", "--sensor", "oracle"]


def one_line(capsys) -> str:
    """The stderr of the last command: exactly one line, under 300 characters, no traceback."""
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ": error: " in ln or "Traceback" in ln]
    assert len(lines) == 1 and "Traceback" not in err and len(lines[0]) < 300, err
    return lines[0]


def listing(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` with its content (to show that nothing changed)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    conf = tmp_path_factory.mktemp("conf") / "small.toml"
    conf.write_text("[city]\nsize_m = 200.0\n[mission]\ndirect_confirm = false\n")  # every level: more frames
    return conf


@pytest.fixture(scope="module")
def flown(small, tmp_path_factory) -> Path:
    """One finished `landsite fly` (200 m city, oracle): the tests copy its folder and damage it."""
    out = tmp_path_factory.mktemp("flown") / "out"
    assert main([*FLY, "--config", str(small), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def interrupted(small, tmp_path_factory) -> Path:
    """A `landsite fly` interrupted (Ctrl-C) after its third frame: an unfinished mission."""
    from landsite.mission.run import Mission

    out = tmp_path_factory.mktemp("cut") / "out"
    mp = pytest.MonkeyPatch()
    capture, calls = Mission._capture, []

    def cut(self, cap):
        calls.append(1)
        if len(calls) > 3:
            raise KeyboardInterrupt
        capture(self, cap)

    mp.setattr(Mission, "_capture", cut)
    try:
        assert main([*FLY, "--config", str(small), "--out", str(out)]) == 130
    finally:
        mp.undo()
    return out


def copy_of(folder: Path, tmp_path: Path) -> Path:
    out = tmp_path / "out"
    shutil.copytree(folder, out)
    return out


# ---- one writer per --out ------------------------------------------------------------------------


@pytest.mark.slow
def test_two_concurrent_flies_into_one_out_one_runs_the_other_refuses(small, tmp_path, capsys):
    out = tmp_path / "out"
    first = subprocess.Popen([sys.executable, "-m", "landsite.cli", *FLY, "--config", str(small),
                              "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not (out / OUTPUT_LOCK).exists():
        assert first.poll() is None and time.monotonic() - t0 < 120, first.communicate()
        time.sleep(0.05)
    # WHEN a second fly starts into the same --out THEN it refuses at once, naming the first
    assert main(["fly", "--seed", "3", "--sensor", "oracle", "--config", str(small), "--out", str(out)]) == 1
    line = one_line(capsys)
    # the command first (its paths shortened), so that the one line keeps it whatever the folder
    assert "is being written by `__main__.py fly --seed 2 --sensor oracle" in line
    assert f"(pid {first.pid} on " in line and "wait for it to end, or choose another --out" in line
    # THEN the first runs to its end and nothing of it is lost or mixed with the second
    _, err = first.communicate(timeout=600)
    assert first.returncode == 0, err
    rec = json.loads((out / "mission.json").read_text())
    assert rec["seed"] == 2
    state = json.loads((out / "state" / "state.json").read_text())
    assert state["seed"] == 2 and state["finished"] is True
    assert sorted(p.name for p in out.iterdir()) == [OUTPUT_MARK, "descent.gif", "mission.json",
                                                     "report.html", "state"]


@pytest.mark.parametrize(("given", "message"), [
    ("", "argument --out: the path is empty: name a file or folder"),
    (".", "--out '.' is the current directory: name a directory of its own"),
])
def test_an_empty_or_current_directory_out_is_refused(tmp_path, monkeypatch, capsys, given, message):
    monkeypatch.chdir(tmp_path)
    try:
        code = main([*FLY, "--out", given])
    except SystemExit as exc:  # argparse's own refusal: one line too
        code = exc.code
    assert code == 2
    assert message in one_line(capsys)
    assert list(tmp_path.iterdir()) == []


# ---- a saved mission is never lost ------------------------------------------------------------------


@pytest.mark.slow
def test_a_fresh_fly_into_an_unfinished_mission_refuses_unless_told(interrupted, small, tmp_path, capsys):
    out = copy_of(interrupted, tmp_path)
    assert json.loads((out / "state" / "state.json").read_text())["finished"] is False
    before = listing(out)
    assert main([*FLY, "--config", str(small), "--out", str(out)]) == 2
    line = one_line(capsys)
    assert "holds an unfinished mission (seed 2, sensor oracle, 3 frames flown)" in line
    assert "continue it with --resume, or replace it with --overwrite" in line
    assert listing(out) == before
    assert main([*FLY, "--config", str(small), "--out", str(out), "--resume", "--overwrite"]) == 2
    assert "give one" in one_line(capsys)
    # --overwrite flies afresh; --resume continues (the same record either way)
    again = copy_of(interrupted, tmp_path / "2")
    assert main([*FLY, "--config", str(small), "--out", str(out), "--overwrite"]) == 0
    assert main([*FLY, "--config", str(small), "--out", str(again), "--resume"]) == 0
    a, b = (json.loads((d / "mission.json").read_text()) for d in (out, again))
    assert a["outcome"] == b["outcome"] and a["trajectory"] == b["trajectory"]


@pytest.mark.slow
@pytest.mark.parametrize(("damage", "message"), [
    ("truncate planner", "planner.npz' is corrupt (its SHA-256 is not the one saved"),
    ("remove ledger", "ledger.npz' is missing"),
    ("edit trajectory", "was changed after it was saved"),
    ("wrong type", "'frames' must be a list of objects"),
    ("not json", "is not valid JSON"),
])
def test_a_damaged_state_is_refused_on_resume_and_nothing_is_changed(flown, small, tmp_path, capsys,
                                                                     damage, message):
    out = copy_of(flown, tmp_path)
    state_dir = out / "state"
    state = json.loads((state_dir / "state.json").read_text())
    if damage == "truncate planner":
        target = state_dir / state["files"]["planner"]["path"]
        target.write_bytes(target.read_bytes()[:100])
    elif damage == "remove ledger":
        (state_dir / state["files"]["ledger"]["path"]).unlink()
    elif damage == "edit trajectory":
        state["trajectory"][0][1] += 1.0
        (state_dir / "state.json").write_text(json.dumps(state))
    elif damage == "wrong type":
        state["frames"] = "many"
        (state_dir / "state.json").write_text(json.dumps(state))
    else:
        (state_dir / "state.json").write_bytes(b"\x00\x01 not json")
    before = listing(out)
    assert main([*FLY, "--config", str(small), "--out", str(out), "--resume"]) == 2
    assert message in one_line(capsys)
    assert listing(out) == before


@pytest.mark.slow
def test_an_output_name_taken_by_a_directory_is_refused_before_flying(small, tmp_path, capsys):
    out = tmp_path / "out"
    (out / "report.html").mkdir(parents=True)
    assert main([*FLY, "--config", str(small), "--out", str(out)]) == 2
    assert "report.html' is a directory, not a file" in one_line(capsys)
    assert sorted(p.name for p in out.iterdir()) == [OUTPUT_MARK, "report.html"]  # nothing flew


@pytest.mark.slow
def test_a_full_disk_names_the_path_and_keeps_the_previous_outputs(flown, small, tmp_path, capsys,
                                                                   monkeypatch):
    import landsite.files as files

    out = copy_of(flown, tmp_path)
    before = listing(out)

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(files.os, "fsync", full)
    # a resume of the finished mission replays it and writes its outputs again: the first one fails
    assert main([*FLY, "--config", str(small), "--out", str(out), "--resume"]) == 1
    line = one_line(capsys)
    assert f"no space left on the device while writing '{out / 'mission.json'}'" in line
    assert "free some space there or choose another --out" in line
    assert listing(out) == before  # the previous set intact, no temporary left
    # --debug adds the traceback
    assert main(["--debug", *FLY, "--config", str(small), "--out", str(out), "--resume"]) == 1
    assert "Traceback" in capsys.readouterr().err


# ---- capture, city, config, cache -------------------------------------------------------------


@pytest.mark.parametrize(("where", "message"), [
    (["--x", "1e6", "--y", "10", "--altitude", "50"], "x must be in [0, 200] m and y in [0, 200] m"),
    (["--x", "10", "--y", "10", "--altitude", "1e9"], "the altitude must be in (0, 500] m"),
    (["--x", "10", "--y", "10", "--altitude", "-1"], "(at or below the ground)"),
    (["--x", "nan", "--y", "10", "--altitude", "50"], "must be finite, got [nan, 10.0, 50.0]"),
])
def test_capture_outside_the_flight_envelope_is_refused_before_the_city_is_built(
        small, tmp_path, capsys, monkeypatch, where, message):
    import landsite.world.city as city_mod

    monkeypatch.setattr(city_mod, "generate_city", lambda *a, **k: pytest.fail("the city was built"))
    monkeypatch.setattr(city_mod, "read_city", lambda *a, **k: pytest.fail("the city was read"))
    assert main(["capture", "--seed", "5", "--config", str(small), *where, "--out",
                 str(tmp_path / "c")]) == 2
    assert message in one_line(capsys)
    assert not (tmp_path / "c").exists()


def test_a_capture_is_a_set_replaced_whole_or_kept(small, small_city, tmp_path, capsys, monkeypatch):
    out = tmp_path / "c"
    capture = ["capture", "--seed", "5", "--config", str(small), "--y", "90", "--altitude", "40",
               "--out", str(out)]
    assert main([*capture, "--x", "100"]) == 0
    before = listing(out)
    assert sorted(before) == [OUTPUT_MARK, "depth.npy", "frame.json", "labels.npy", "labels.png", "rgb.png"]
    # WHEN the disk fills up while the next capture is written THEN the previous one is whole
    disk_fills_up(monkeypatch, after=2)
    assert main([*capture, "--x", "80"]) == 1
    assert "no space left on the device while writing" in one_line(capsys)
    assert listing(out) == before
    monkeypatch.undo()
    assert main([*capture, "--x", "80"]) == 0
    assert json.loads((out / "frame.json").read_text())["requested"]["x"] == 80.0


@pytest.mark.parametrize(("content", "message"), [
    ("[camera]\nwidth = 640\n".encode("utf-16"), "is not UTF-8 text"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00", "is not UTF-8 text"),
    (b"[city]\nsize_m = \"300\"\n", "city.size_m = '300' is a string; it must be a number (m)"),
    (b"[flight]\nnavigation_noise = \"yes\"\n",
     "flight.navigation_noise = 'yes' is a string; it must be true"),
    (None, "is a directory, not a file"),
])
def test_a_bad_config_file_is_one_line_and_exit_2(tmp_path, capsys, content, message):
    conf = tmp_path / "c.toml"
    if content is None:
        conf.mkdir()
    else:
        conf.write_bytes(content)
    assert main(["config", "--config", str(conf)]) == 2
    assert message in one_line(capsys)
    assert main(["fly", "--config", str(conf), "--out", str(tmp_path / "out")]) == 2
    assert message in one_line(capsys) and not (tmp_path / "out").exists()


def test_a_cache_that_is_a_file_or_a_bad_limit_is_refused_before_any_work(small, tmp_path, capsys,
                                                                           monkeypatch):
    import landsite.world.city as city_mod

    monkeypatch.setattr(city_mod, "generate_city", lambda *a, **k: pytest.fail("a city was generated"))
    (tmp_path / "cachefile").write_text("x")
    monkeypatch.setenv("LANDSITE_CACHE", str(tmp_path / "cachefile"))
    assert main(["city", "--seed", "5", "--config", str(small), "--out", str(tmp_path / "o")]) == 2
    assert "$LANDSITE_CACHE = " in (line := one_line(capsys)) and "is a file, not a directory" in line
    monkeypatch.setenv("LANDSITE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("LANDSITE_CACHE_MAX_GB", "abc")
    assert main(["city", "--seed", "5", "--config", str(small), "--out", str(tmp_path / "o")]) == 2
    assert "LANDSITE_CACHE_MAX_GB must be a finite number of GiB >= 0, got 'abc'" in one_line(capsys)
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_a_cache_entry_that_is_a_directory(small, tmp_path, capsys, monkeypatch):
    from landsite.config import load_config
    from landsite.world.city import cache_path

    monkeypatch.setenv("LANDSITE_CACHE", str(tmp_path / "cache"))
    cfg_path = cache_path(5, load_config(small))
    (cfg_path / "something").mkdir(parents=True)
    assert main(["city", "--seed", "5", "--config", str(small), "--out", str(tmp_path / "o")]) == 2
    line = one_line(capsys)
    assert f"cache entry '{cfg_path}' is a directory, not a cache file: remove it" in line
    # an empty one is removed and the city built in its place, with a notice
    (cfg_path / "something").rmdir()
    assert main(["city", "--seed", "5", "--config", str(small), "--out", str(tmp_path / "o")]) == 0
    assert "notice: cache file" in capsys.readouterr().err and cfg_path.is_file()


def test_cache_show_and_prune(tmp_path, capsys, monkeypatch):
    import subprocess as sp

    import numpy as np

    from landsite.world.cache import current_versions
    from landsite.world.city import read_city

    cache = tmp_path / "cache"
    cache.mkdir()
    monkeypatch.setenv("LANDSITE_CACHE", str(cache))
    version = current_versions()["city"]
    good = cache / f"city-{version}-1-abc.npz"
    np.savez(good, x=np.zeros(256))
    (cache / "city-000000000000-1-abc.npz").write_bytes(good.read_bytes())
    (cache / "render-0123456789ab-k.npz").write_bytes(good.read_bytes())
    (cache / f"city-{version}-2-cut.npz").write_bytes(good.read_bytes()[:-30])  # a truncated city
    secret = tmp_path / "passwd"
    secret.write_text("root:x:0:0")
    (cache / f"city-{version}-3-link.npz").symlink_to(secret)  # never followed
    dead = sp.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True,
                  check=True).stdout.strip()
    (cache / f".city-x.tmp-{dead}.npz").write_bytes(b"half")
    (cache / "notes.txt").write_text("mine")
    assert main(["cache", "--show"]) == 0
    out = capsys.readouterr().out
    assert "5 files" in out and "2 of an old code version" in out and "2 unusable" in out, out
    assert f"city-{version}-2-cut.npz: damaged (not a whole archive)" in out
    assert f"city-{version}-3-link.npz: a symlink (never followed)" in out
    assert "1 temporary files" in out and "1 other files, not landsite's (left alone): notes.txt" in out
    # a reader never follows the symlink out of the cache: the city is built again instead
    with pytest.raises(FileFormatError, match=r"leads out of its folder \(a symlink to"):
        read_city(cache / f"city-{version}-3-link.npz")
    assert main(["cache", "--prune"]) == 0
    assert "removed 5 files" in capsys.readouterr().out
    assert sorted(p.name for p in cache.iterdir()) == [good.name, "notes.txt"]
    assert secret.read_text() == "root:x:0:0"  # the link went, never what it pointed at
    with pytest.raises(SystemExit):
        main(["cache"])  # one of --show, --prune is required


def test_a_weights_sidecar_that_is_a_directory_is_refused_before_flying(tmp_path, capsys):
    pytest.importorskip("torch")
    weights = tmp_path / "net.pt"
    weights.write_bytes(b"weights")
    (tmp_path / "net.json").mkdir()
    conf = tmp_path / "w.toml"
    conf.write_text(f'[segmentation]\nweights = "{weights}"\n')
    assert main(["fly", "--sensor", "bisenet", "--config", str(conf), "--out", str(tmp_path / "out")]) == 2
    assert "net.json' is a directory, not the JSON file" in one_line(capsys)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", [
    ["evaluate", "--strategies", "ours", "--runs", "1", "--seed-start", "0", "--sensor", "oracle",
     "--workers", "0"],
    ["dataset", "--cities", "3", "--frames", "1"],
    ["city", "--seed", "5"],
    ["capture", "--seed", "5", "--x", "10", "--y", "10", "--altitude", "40"],
    ["prior", "--labels", str(Path(__file__).parents[1] / "src/landsite/data/example_labels.npy")],
    ["replay", "no-such-recording"],  # the folder is taken before the recording is read
])
def test_every_output_folder_has_one_writer(tmp_path, capsys, monkeypatch, command):
    import landsite.world.city as city_mod

    monkeypatch.setattr(city_mod, "generate_city", lambda *a, **k: pytest.fail("work began"))
    out = tmp_path / "out"
    code = ("import time\nfrom landsite.files import output_dir\n"
            f"with output_dir({str(out)!r}, command='fly'):\n"
            "    print('held', flush=True)\n    time.sleep(60)\n")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert main([*command, "--out", str(out)]) == 1
        line = one_line(capsys)
        assert f"--out '{out}' is being written by `-c" in line and f"(pid {holder.pid} on " in line
        assert sorted(out.iterdir()) == [out / OUTPUT_MARK, out / OUTPUT_LOCK]  # the holder's, none of ours
    finally:
        holder.kill()
        holder.wait()
