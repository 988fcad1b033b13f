"""The input layer (landsite.inputs): names stay inside their folder, only regular files are opened,
and every declared size is checked before anything is read or expanded."""

from __future__ import annotations

import io
import json
import os
import struct
import time
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest

from landsite.errors import FileFormatError
from landsite.inputs import (
    MiB,
    inside,
    load_npy,
    load_npz,
    open_image,
    open_regular,
    parse_json,
    parse_toml,
    read_text,
)


@pytest.fixture
def folder(tmp_path) -> Path:
    d = tmp_path / "rec"
    (d / "frames").mkdir(parents=True)
    (d / "frames" / "0.npy").write_bytes(b"x")
    (tmp_path / "secret").write_text("outside")
    return d


@pytest.mark.parametrize(("name", "message"), [
    ("/etc/passwd", "is an absolute path"),
    ("../secret", "climbs out of"),
    ("frames/../../secret", "climbs out of"),
    ("", "must be a file name relative to"),
    (3, "must be a file name relative to"),
    ("a\x00b", "must be a file name relative to"),
    (["frames/0.npy"], "must be a file name relative to"),
])
def test_a_name_that_leaves_its_folder_is_refused(folder, name, message):
    with pytest.raises(FileFormatError, match=message):
        inside(folder, name, "frame 0's depth")


def test_a_symlink_may_point_inside_its_folder_but_not_out_of_it(folder):
    (folder / "in").symlink_to(folder / "frames" / "0.npy")
    (folder / "out").symlink_to(folder.parent / "secret")
    (folder / "frames" / "up").symlink_to(folder.parent)
    assert inside(folder, "in", "x") == (folder / "frames" / "0.npy").resolve()
    assert inside(folder, "frames/0.npy", "x") == (folder / "frames" / "0.npy").resolve()
    for name in ("out", "frames/up/secret"):
        with pytest.raises(FileFormatError, match=r"leads out of .* \(a symlink to"):
            inside(folder, name, "x")


def test_only_regular_files_are_opened_and_a_fifo_never_blocks(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    t0 = time.monotonic()
    with pytest.raises(FileFormatError, match="is a FIFO, not a regular"), open_regular(fifo, "frame", 100):
        pass
    assert time.monotonic() - t0 < 1.0
    with pytest.raises(FileFormatError, match="is a device, not a regular file"), \
            open_regular("/dev/zero", "state file", 100):
        pass
    with pytest.raises(FileFormatError, match="is a directory, not a file"):
        read_text(tmp_path, "configuration file")
    with pytest.raises(FileFormatError, match="does not exist"):
        read_text(tmp_path / "none", "configuration file")
    (tmp_path / "big").write_bytes(b"x" * 1000)
    with pytest.raises(FileFormatError, match="is 1000 bytes, more than the 999"):
        read_text(tmp_path / "big", "manifest", limit=999)
    (tmp_path / "utf16").write_bytes("a = 1".encode("utf-16"))
    with pytest.raises(FileFormatError, match="is not UTF-8 text"):
        read_text(tmp_path / "utf16", "configuration file")


def _npy_header_only(path: Path, shape: tuple, dtype: str = "<f8") -> None:
    """A .npy file whose header declares ``shape`` and that holds 16 bytes of data."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    path.write_bytes(buf.getvalue() + b"\x00" * 16)


def test_an_array_is_checked_against_its_declared_shape_before_it_is_read(tmp_path):
    good = tmp_path / "d.npy"
    np.save(good, np.ones((4, 5), np.float32))
    assert load_npy(good, "depth", MiB, shape=(4, 5), kinds="f").shape == (4, 5)
    # a header declaring 23170 x 23170 float64 (4.3 GB) in a tiny file: refused at once, nothing read
    big = tmp_path / "big.npy"
    _npy_header_only(big, (23170, 23170))
    t0 = time.monotonic()
    with pytest.raises(FileFormatError, match=r"declares float64 \(23170, 23170\) .* truncated or damaged"):
        load_npy(big, "depth", 8 * 2**30)
    assert time.monotonic() - t0 < 1.0
    with pytest.raises(FileFormatError, match=r"declares the shape \(23170, 23170\), expected \(4, 5\)"):
        load_npy(big, "depth", 8 * 2**30, shape=(4, 5))
    with pytest.raises(FileFormatError, match="holds int64, not an array of the kind expected"):
        np.save(tmp_path / "i.npy", np.ones((4, 5), np.int64))
        load_npy(tmp_path / "i.npy", "depth", MiB, kinds="f")
    np.savez(tmp_path / "z.npz", depth=np.ones((4, 5)))
    with pytest.raises(FileFormatError, match="is not a .npy array"):
        load_npy(tmp_path / "z.npz", "depth", MiB)
    np.save(tmp_path / "o.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(FileFormatError, match="holds Python objects .* never loads pickled data"):
        load_npy(tmp_path / "o.npy", "depth", MiB)
    good.write_bytes(good.read_bytes()[:-3])
    with pytest.raises(FileFormatError, match="truncated or damaged"):
        load_npy(good, "depth", MiB)


def test_an_archive_is_bounded_before_it_is_expanded(tmp_path):
    ok = tmp_path / "ok.npz"
    np.savez(ok, a=np.arange(10), b=np.zeros((3, 3)))
    z = load_npz(ok, "state file", MiB, shapes={"b": (3, 3)})
    assert sorted(z) == ["a", "b"] and z["a"].tolist() == list(range(10))
    with pytest.raises(FileFormatError, match=r"member 'b' declares the shape \(3, 3\), expected \(4, 4\)"):
        load_npz(ok, "state file", MiB, shapes={"b": (4, 4)})
    # a compressed member of 128 MiB of zeros (a 128 kB file): refused from its declared size, unexpanded
    bomb = tmp_path / "bomb.npz"
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED) as zf, zf.open("a.npy", "w") as m:
        np.lib.format.write_array_header_1_0(m, {"descr": "|u1", "fortran_order": False, "shape": (2**27,)})
        block = bytes(MiB)
        for _ in range(128):
            m.write(block)
    t0 = time.monotonic()
    with pytest.raises(FileFormatError, match="expands to 134217856 bytes, more than the"):
        load_npz(bomb, "cache file", 16 * MiB)
    assert time.monotonic() - t0 < 1.0
    # a member that is no array, one given twice, a damaged byte (CRC) and a truncated archive
    with zipfile.ZipFile(tmp_path / "x.npz", "w") as zf:
        zf.writestr("a.npy", b"\x93NUMPY")
        zf.writestr("notes.txt", b"hi")
    with pytest.raises(FileFormatError, match="is not a .npy array|holds 'notes.txt'"):
        load_npz(tmp_path / "x.npz", "cache file", MiB)
    with zipfile.ZipFile(tmp_path / "d.npz", "w") as zf:
        zf.writestr("a.npy", _npy_bytes(np.arange(3)))
        with pytest.warns(UserWarning, match="Duplicate name"):
            zf.writestr("a.npy", _npy_bytes(np.arange(3)))
    with pytest.raises(FileFormatError, match="holds a member twice"):
        load_npz(tmp_path / "d.npz", "cache file", MiB)
    data = bytearray(ok.read_bytes())
    at = data.index(b"NUMPY") + 200  # inside the first member's data
    data[at] ^= 0xFF
    (tmp_path / "flip.npz").write_bytes(bytes(data))
    with pytest.raises(FileFormatError, match="is not a readable .npz archive: BadZipFile: Bad CRC-32"):
        load_npz(tmp_path / "flip.npz", "cache file", MiB)
    (tmp_path / "cut.npz").write_bytes(ok.read_bytes()[:-40])
    with pytest.raises(FileFormatError, match="is not a readable .npz archive"):
        load_npz(tmp_path / "cut.npz", "cache file", MiB)


def _npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def _png_header(width: int, height: int) -> bytes:
    """A PNG signature and IHDR chunk declaring width x height (8-bit RGB), then IEND: no pixels."""
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b"")


def test_an_image_is_checked_against_its_declared_size_before_it_is_decoded(tmp_path):
    from PIL import Image

    Image.fromarray(np.zeros((4, 6, 3), np.uint8)).save(tmp_path / "ok.png")
    assert open_image(tmp_path / "ok.png", "rgb", MiB, (6, 4)).shape == (4, 6, 3)
    with pytest.raises(FileFormatError, match=r"is 6 x 4 px, expected 640 x 480 px"):
        open_image(tmp_path / "ok.png", "rgb", MiB, (640, 480))
    (tmp_path / "bomb.png").write_bytes(_png_header(60000, 60000))
    with pytest.raises(FileFormatError, match="declares too many pixels to decode"):
        open_image(tmp_path / "bomb.png", "rgb", MiB, (640, 480))
    (tmp_path / "cut.png").write_bytes((tmp_path / "ok.png").read_bytes()[:40])
    with pytest.raises(FileFormatError, match="cannot be read as an image"):
        open_image(tmp_path / "cut.png", "rgb", MiB, (6, 4))


def test_json_and_toml_are_strict_and_bounded():
    assert parse_json('{"a": [1, 2.5, null]}', "x") == {"a": [1, 2.5, None]}
    for text, message in (("[" * 100_000 + "]" * 100_000, "nested too deeply"),
                          ('{"a": NaN}', "NaN is not a JSON number"),
                          ('{"a": Infinity}', "Infinity is not a JSON number"),
                          ('{"a": 1, "a": 2}', "key 'a' is given twice"),
                          ('{"a": ', "is not valid JSON")):
        with pytest.raises(FileFormatError, match=message) as err:
            parse_json(text, "events line 3")
        assert len(str(err.value)) < 300
    with pytest.raises(FileFormatError, match="nested too deeply"):
        parse_toml("a = " + "[" * 100_000 + "]" * 100_000, "configuration file 'c.toml'")
    assert parse_toml("[a]\nb = 1\n", "c") == {"a": {"b": 1}}
    assert json.dumps(parse_json("{}", "x")) == "{}"
