"""Atomic output: a failed write never replaces a good file."""

import pytest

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

    from landsite.errors import InputError
    from landsite.files import cache_limit_bytes, mark_used, trim_cache

    # GIVEN four 100-byte cache files used at t = 1, 2, 3, 4 s, and a file that is not the cache's
    names = ["city-1-a-b.npz", "render-x.npz", "city-2-a-b.npz", "render-y.npz"]
    for t, name in enumerate(names, start=1):
        (tmp_path / name).write_bytes(b"x" * 100)
        os.utime(tmp_path / name, (t, t))
    (tmp_path / "notes.txt").write_bytes(b"x" * 1000)
    mark_used(tmp_path / names[0])  # the oldest is read again: now the most recent
    # WHEN trimmed to 250 bytes, keeping the one just written
    removed = trim_cache(tmp_path / names[1], 250)
    # THEN the kept file and the newest stay; the least recently used go; other files are untouched
    assert [p.name for p in removed] == [names[3], names[2]]
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted([names[0], names[1], "notes.txt"])
    # a kept file larger than the limit stays; the limit comes from the environment
    assert trim_cache(tmp_path / names[1], 0) == [tmp_path / names[0]]
    assert (tmp_path / names[1]).exists()
    monkeypatch.setenv("LANDSITE_CACHE_MAX_GB", "0.5")
    assert cache_limit_bytes() == 2**29
    monkeypatch.setenv("LANDSITE_CACHE_MAX_GB", "lots")
    with pytest.raises(InputError, match="LANDSITE_CACHE_MAX_GB.*'lots'"):
        cache_limit_bytes()
