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
