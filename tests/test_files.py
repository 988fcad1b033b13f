"""Atomic output: a failed write never replaces a good file; one writer per output folder, which
belongs to the command that marked it; sets replaced whole; the cache trimmed."""

import os

import pytest

from landsite.errors import InputError
from landsite.files import atomic_path, write_text_atomic


def test_failed_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "out.txt"
    write_text_atomic(target, "good")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("crash mid-write")
    assert target.read_text() == "good"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_suffix_is_kept_and_nothing_written_is_an_error(tmp_path):
    with atomic_path(tmp_path / "a.npz") as tmp:
        assert tmp.suffix == ".npz"
        tmp.write_bytes(b"x")
    assert (tmp_path / "a.npz").read_bytes() == b"x"
    with pytest.raises(FileNotFoundError), atomic_path(tmp_path / "b.txt"):
        pass
    assert not (tmp_path / "b.txt").exists()


def test_cache_trim_drops_the_least_recently_used_files_first(tmp_path, monkeypatch):
    import os

    from landsite.files import cache_limit_bytes, mark_used, trim_cache

    # GIVEN four 100-byte cache files used at t = 1, 2, 3, 4 s, and a file that is not the cache's
    names = ["city-1-a-b.npz", "render-x.npz", "city-2-a-b.npz", "render-y.npz"]
    for t, name in enumerate(names, start=1):
        (tmp_path / name).write_bytes(b"x" * 100)
        os.utime(tmp_path / name, (t, t))
    (tmp_path / "notes.txt").write_bytes(b"x" * 1000)
    mark_used(tmp_path / names[0])  # the oldest is read again: now the most recent
    # WHEN trimmed to 250 bytes, keeping the one just written
    removed = trim_cache(tmp_path, 250, keep=tmp_path / names[1])
    # THEN the kept file and the newest stay; the least recently used go (first); other files are untouched
    assert [p.name for p in removed] == [names[2], names[3]]
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted([names[0], names[1], "notes.txt"])
    # a kept file larger than the limit stays; the limit comes from the environment
    assert trim_cache(tmp_path, 0, keep=tmp_path / names[1]) == [tmp_path / names[0]]
    assert (tmp_path / names[1]).exists()
    monkeypatch.setenv("LANDSITE_CACHE_MAX_GB", "0.5")
    assert cache_limit_bytes() == 2**29
    monkeypatch.setenv("LANDSITE_CACHE_MAX_GB", "lots")
    with pytest.raises(InputError, match="LANDSITE_CACHE_MAX_GB.*'lots'"):
        cache_limit_bytes()


# ---- one writer per output folder ------------------------------------------------------------


def _holding(path, seconds: float = 30.0):
    """A second process that holds ``output_dir(path)`` until killed; returns it once it holds it."""
    import subprocess
    import sys
    import time

    code = ("import sys, time\nfrom landsite.files import output_dir\n"
            f"with output_dir({str(path)!r}, command='fly'):\n"
            f"    print('held', flush=True)\n    time.sleep({seconds})\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    assert proc.stdout.readline().strip() == "held" and time.monotonic() - t0 < 60
    return proc


def test_a_second_writer_is_refused_naming_the_holder(tmp_path):
    import socket

    from landsite.errors import BusyError
    from landsite.files import OUTPUT_LOCK, OUTPUT_MARK, output_dir

    out = tmp_path / "out"
    holder = _holding(out)
    try:
        with pytest.raises(BusyError) as exc, output_dir(out, command="fly"):
            pass
        msg = str(exc.value)
        assert f"--out '{out}' is being written by `-c" in msg and "choose another --out" in msg
        assert f"` (pid {holder.pid} on {socket.gethostname()}, since 20" in msg
        assert exc.value.holder["pid"] == holder.pid
        assert out.is_dir()  # the holder's folder is left alone
    finally:
        holder.kill()
        holder.wait()
    # once the holder is gone (killed: the kernel drops its lock), the folder is free again
    with output_dir(out, command="fly") as d:
        assert (d / OUTPUT_LOCK).exists()
    assert list(out.iterdir()) == [out / OUTPUT_MARK]  # the lock file goes with its holder


@pytest.mark.parametrize("given", ["", "."])
def test_an_empty_or_current_directory_out_is_refused(tmp_path, monkeypatch, given):
    from landsite.files import output_dir

    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match="is (the current directory|empty): name a directory of its own"), \
            output_dir(given, command="fly"):
        pass
    with pytest.raises(InputError, match="is the current directory"), output_dir(tmp_path, command="fly"):
        pass
    assert list(tmp_path.iterdir()) == []


def test_a_file_in_the_way_and_a_failure_leave_nothing_behind(tmp_path):
    from landsite.files import output_dir

    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="is a file, not a directory"), \
            output_dir(tmp_path / "file", command="fly"):
        pass
    with pytest.raises(InputError, match="cannot be created or written to"), \
            output_dir(tmp_path / "file" / "sub", command="fly"):
        pass
    # a command that fails before writing anything leaves no folder it created, however deep
    with pytest.raises(RuntimeError), output_dir(tmp_path / "a" / "b", command="fly"):
        raise RuntimeError("failed")
    assert not (tmp_path / "a").exists()
    # but a folder that was there, or got something in it, stays
    (tmp_path / "kept").mkdir()
    with pytest.raises(RuntimeError), output_dir(tmp_path / "kept", command="fly"):
        raise RuntimeError("failed")
    with pytest.raises(RuntimeError), output_dir(tmp_path / "new", command="fly") as d:
        (d / "state").mkdir()
        raise RuntimeError("interrupted")
    assert (tmp_path / "kept").is_dir() and (tmp_path / "new" / "state").is_dir()


def test_an_output_folder_belongs_to_the_command_that_marked_it(tmp_path):
    from landsite.files import OUTPUT_MARK, output_dir, output_owner

    out = tmp_path / "out"
    with output_dir(out, command="fly") as d:
        (d / "mission.json").write_text("{}")
    assert output_owner(out) == "fly" and (out / OUTPUT_MARK).is_file()
    with output_dir(out, command="fly"):  # its own command comes back
        pass
    # WHEN another command is pointed at it THEN it is refused and nothing changes, unless told
    with pytest.raises(InputError, match=r"holds the outputs of `landsite fly`, not of `landsite replay`: "
                                         "choose another --out, or give --overwrite"), \
            output_dir(out, command="replay"):
        pass
    assert output_owner(out) == "fly"
    with output_dir(out, command="replay", overwrite=True):
        pass
    assert output_owner(out) == "replay" and (out / "mission.json").exists()
    # an unmarked folder: its command's own files are fine, anything else is refused unless told
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    (legacy / "report.html").write_text("old")
    with output_dir(legacy, command="replay", owns=("report.html", "*.npz")):
        pass
    assert output_owner(legacy) == "replay"
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    with pytest.raises(InputError, match="holds files `landsite fly` does not write \\('notes.txt'\\)"), \
            output_dir(tmp_path / "mine", command="fly", owns=("mission.json",)):
        pass
    assert os.listdir(tmp_path / "mine") == ["notes.txt"]
    # a folder that fails before anything is written leaves neither itself nor its mark behind
    with pytest.raises(RuntimeError), output_dir(tmp_path / "new", command="fly"):
        raise RuntimeError("failed")
    assert not (tmp_path / "new").exists()


def test_an_output_folder_is_never_an_input_of_its_command(tmp_path):
    from landsite.files import output_dir

    rec = tmp_path / "rec"
    (rec / "frames").mkdir(parents=True)
    for out in (rec, rec / "frames", tmp_path):
        with pytest.raises(InputError, match="would write into an input of this command"), \
                output_dir(out, command="replay", overwrite=True, inputs=[rec, None]):
            pass
    with output_dir(tmp_path / "elsewhere", command="replay", inputs=[rec]):
        pass


def test_taking_an_output_folder_removes_what_killed_writers_left(tmp_path):
    import subprocess
    import sys

    from landsite.files import output_dir

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True).stdout.strip()
    out = tmp_path / "out"
    (out / f".set.tmp-{dead}.abc").mkdir(parents=True)
    (out / f".set.tmp-{dead}.abc" / "report.html").write_text("half")
    (out / f".mission.tmp-{dead}.json").write_text("half")
    with output_dir(out, command="fly"):
        assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".landsite")) == []


# ---- sets of files ---------------------------------------------------------------------------


def test_a_set_is_replaced_whole_or_not_at_all(tmp_path):
    from landsite.files import staged_set

    names = ("a.txt", "b.txt", "c.txt")
    with staged_set(tmp_path, names) as stage:
        for n in names:
            write_text_atomic(stage / n, f"old {n}")
    # WHEN the next set fails half-way THEN the previous set is intact and no temporary is left
    with pytest.raises(OSError, match="No space"), staged_set(tmp_path, names) as stage:
        write_text_atomic(stage / "a.txt", "new a.txt")
        raise OSError(28, "No space left on device")
    assert [(p.name, p.read_text()) for p in sorted(tmp_path.iterdir())] == \
           [(n, f"old {n}") for n in names]
    # WHEN a set without c.txt succeeds THEN the old c.txt does not stay beside the new files
    with staged_set(tmp_path, names) as stage:
        write_text_atomic(stage / "a.txt", "new a")
        write_text_atomic(stage / "b.txt", "new b")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt"]
    # a name taken by a directory is refused before any work; an undeclared file is an error
    (tmp_path / "c.txt").mkdir()
    with pytest.raises(InputError, match="c.txt' is a directory, not a file"), staged_set(tmp_path, names):
        pytest.fail("the body must not run")
    (tmp_path / "c.txt").rmdir()
    with pytest.raises(RuntimeError, match="does not declare"), staged_set(tmp_path, names) as stage:
        write_text_atomic(stage / "d.txt", "stray")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt"]


def test_an_os_error_names_the_file_being_written(tmp_path, monkeypatch):
    import errno
    import os

    import landsite.files as files

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(files.os, "fsync", full)
    with pytest.raises(OSError) as exc:
        write_text_atomic(tmp_path / "x.json", "{}")
    assert exc.value.errno == errno.ENOSPC and exc.value.filename == str(tmp_path / "x.json")
    assert os.listdir(tmp_path) == []  # no temporary left


def test_stale_temporaries_are_those_of_dead_writers(tmp_path):
    import os
    import subprocess
    import sys

    from landsite.files import remove_stale_temporaries, stale_temporaries, temporary_name

    dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                              text=True, check=True).stdout)
    mine = temporary_name(tmp_path / "a.npz")
    assert mine.name == f".a.tmp-{os.getpid()}.npz"
    theirs = tmp_path / f".a.tmp-{dead}.npz"
    for p in (mine, theirs, tmp_path / ".hidden", tmp_path / "a.tmp-1.npz"):
        p.write_bytes(b"x")
    assert stale_temporaries(tmp_path) == [theirs]
    assert remove_stale_temporaries(tmp_path) == [theirs] and mine.exists() and not theirs.exists()


def test_the_cache_trims_old_code_versions_first(tmp_path):
    import os

    from landsite.files import cache_entries, trim_cache

    # GIVEN a recent file of an old code version and an old one of the current version
    old = tmp_path / "city-aaaaaaaaaaaa-1-x.npz"
    cur = tmp_path / "city-bbbbbbbbbbbb-1-x.npz"
    for t, p in ((9, old), (1, cur)):
        p.write_bytes(b"x" * 100)
        os.utime(p, (t, t))
    current = {"city": "bbbbbbbbbbbb"}
    assert {e.path.name: e.current for e in cache_entries(tmp_path, current)} == {old.name: False,
                                                                                  cur.name: True}
    # WHEN trimmed to one file THEN the old version goes although it was used more recently
    assert trim_cache(tmp_path, 150, current=current) == [old]
