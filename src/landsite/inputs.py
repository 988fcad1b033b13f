"""Input files: the one way landsite reads a file that a user, another program or an earlier run
wrote (recordings, saved mission state, the cache, configurations, weights, prior rasters).

Every such file is untrusted. Reading one through this module guarantees:

* :func:`inside`: a name taken from an input (a frame's image in a recording, an array file in a saved
  state) is a relative path that stays inside its folder: no absolute path, no ``..``, no symlink that
  leads out of the folder once resolved;
* :func:`open_regular`: only a regular file is opened (never a FIFO, a device such as ``/dev/zero``,
  a socket or a directory; a FIFO is opened without blocking and refused), and its size is checked
  against a limit before a byte is read;
* :func:`load_npy`, :func:`load_npz`: an array's declared dtype and shape are read from its header and
  checked (against the shape expected, the bytes on disk and the limit) before its data is read; no
  pickled object is ever loaded; a compressed member is bounded by its declared size, so an archive
  that expands past its limit is refused before it is expanded;
* :func:`open_image`: an image's declared size is checked before it is decoded (Pillow's
  decompression-bomb limit is an error here, not a warning);
* :func:`parse_json`, :func:`parse_toml`: text of bounded size, nesting refused past a depth Python
  can parse, ``NaN`` and ``Infinity`` refused, a key given twice refused.

Every refusal is a :class:`~landsite.errors.FileFormatError` (exit 2) whose one-line message names the
file and what is wrong: ``what`` says what the file is, ``name`` (optional) how to show it (its name
inside its folder, shorter than its whole path). The limits are arguments: each reader states how
large its inputs may be.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import stat
import tokenize
import warnings
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path, PurePosixPath

import numpy as np

from landsite.errors import FileFormatError
from landsite.validate import clipped, shown

#: Bytes in a mebibyte (the limits below are written in MiB).
MiB = 2**20
#: Largest text input (a configuration, a recording's manifest) unless a reader says otherwise.
TEXT_LIMIT = 16 * MiB
#: Largest header of a ``.npy`` array read (numpy's own default).
NPY_HEADER_LIMIT = 10_000


def _name(path) -> str:
    return shown(str(path), 120)


def _label(what: str, path, name: str | None) -> str:
    """'depth '/a/b.npy'' for messages: ``what`` and the file, shown as ``name`` when given (its name
    inside its folder, shorter than the whole path)."""
    return f"{what} {_name(path) if name is None else shown(name, 80)}"


def inside(root: str | os.PathLike, name, what: str) -> Path:
    """The file called ``name`` in the folder ``root``, resolved; :class:`FileFormatError` unless
    ``name`` is a non-empty relative path string that stays inside ``root`` (no absolute path, no
    ``..``, no symlink leading out of it). ``what`` names the entry in messages ("frame 3's rgb").
    """
    if not isinstance(name, str) or not name or "\x00" in name:
        raise FileFormatError(f"{what} must be a file name relative to its folder, got {shown(name, 60)}")
    rel = PurePosixPath(name)
    if rel.is_absolute():
        raise FileFormatError(f"{what} {shown(name)} is an absolute path: the files of an input folder "
                              "are named relative to it")
    if ".." in rel.parts:
        raise FileFormatError(f"{what} {shown(name)} climbs out of its folder ('..')")
    base = Path(root).resolve()
    try:
        target = (base / Path(*rel.parts)).resolve()
    except (OSError, RuntimeError) as exc:  # a symlink loop
        raise FileFormatError(f"{what} {shown(name)} cannot be resolved: {clipped(str(exc), 60)}") from None
    if not target.is_relative_to(base):
        raise FileFormatError(f"{what} {shown(name)} leads out of its folder (a symlink to "
                              f"{_name(target)}): the files of an input folder stay inside it")
    return target


@contextlib.contextmanager
def open_regular(path: str | os.PathLike, what: str, limit: int,
                 name: str | None = None) -> Iterator[io.BufferedReader]:
    """Open ``path`` for binary reading if it is a regular file of at most ``limit`` bytes.

    Raises :class:`FileFormatError` naming ``what`` and the path for a missing file, a directory, a
    FIFO, a device, a socket, or a file over the limit: nothing is read from any of them (a FIFO is
    opened without blocking, then refused).
    """
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except FileNotFoundError:
        raise FileFormatError(f"{_label(what, path, name)} does not exist") from None
    except IsADirectoryError:
        raise FileFormatError(f"{_label(what, path, name)} is a directory, not a file") from None
    except OSError as exc:
        raise FileFormatError(f"{_label(what, path, name)} cannot be opened: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise FileFormatError(f"{_label(what, path, name)} is a directory, not a file")
        if not stat.S_ISREG(st.st_mode):
            kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode)
                    else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
                    else "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
            raise FileFormatError(f"{_label(what, path, name)} is {kind}, not a regular file")
        if st.st_size > limit:
            raise FileFormatError(f"{_label(what, path, name)} is {st.st_size} bytes, more than the {limit} "
                                  f"a {what} may have")
        if hasattr(os, "O_NONBLOCK"):
            os.set_blocking(fd, True)
        fh = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    with fh:
        yield fh


def read_bytes(path: str | os.PathLike, what: str, limit: int, name: str | None = None) -> bytes:
    """The content of the regular file ``path`` (at most ``limit`` bytes; :func:`open_regular`)."""
    with open_regular(path, what, limit, name) as fh:
        data = fh.read(limit + 1)
    if len(data) > limit:  # it grew while it was read
        raise FileFormatError(f"{_label(what, path, name)} is more than the {limit} bytes a {what} may have")
    return data


def read_text(path: str | os.PathLike, what: str, limit: int = TEXT_LIMIT, name: str | None = None) -> str:
    """The UTF-8 text of the regular file ``path`` (at most ``limit`` bytes)."""
    data = read_bytes(path, what, limit, name)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FileFormatError(f"{_label(what, path, name)} is not UTF-8 text (byte {exc.start}: "
                              f"{exc.reason})") from None


def _no_constant(name: str):
    raise ValueError(f"{name} is not a JSON number (write null, or a finite number)")


def _unique_keys(pairs: list[tuple[str, object]]) -> dict:
    out = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"key {shown(key, 40)} is given twice")
        out[key] = value
    return out


def parse_json(text: str, where: str):
    """``text`` as strict JSON: :class:`FileFormatError` naming ``where`` for invalid JSON, ``NaN`` or
    ``Infinity``, a key given twice in one object, or nesting too deep to parse."""
    try:
        return json.loads(text, parse_constant=_no_constant, object_pairs_hook=_unique_keys)
    except RecursionError:
        raise FileFormatError(f"{where} is nested too deeply to be read") from None
    except ValueError as exc:  # json.JSONDecodeError is a ValueError
        raise FileFormatError(f"{where} is not valid JSON: {clipped(str(exc))}") from None


def parse_toml(text: str, where: str) -> dict:
    """``text`` as TOML: :class:`FileFormatError` naming ``where`` for invalid TOML or nesting too deep."""
    import tomllib

    try:
        return tomllib.loads(text)
    except RecursionError:
        raise FileFormatError(f"{where} is nested too deeply to be read") from None
    except tomllib.TOMLDecodeError as exc:
        raise FileFormatError(f"{where} is not valid TOML: {clipped(str(exc))}") from None


# ---- arrays ------------------------------------------------------------------------------------------


def _npy_header(fh, what: str) -> tuple[np.dtype, tuple[int, ...], int]:
    """(dtype, shape, data bytes) declared by the ``.npy`` header at the position of ``fh``."""
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = fmt.read_array_header_1_0(fh, max_header_size=NPY_HEADER_LIMIT)
        elif version == (2, 0):
            shape, _, dtype = fmt.read_array_header_2_0(fh, max_header_size=NPY_HEADER_LIMIT)
        else:
            raise ValueError(f"unsupported .npy format version {version}")
    except (ValueError, OSError, EOFError, SyntaxError, TypeError, tokenize.TokenError,
            RecursionError) as exc:
        # numpy parses the header as a Python literal: a damaged one raises any of the parser's errors
        raise FileFormatError(f"{what} is not a .npy array: {clipped(str(exc))}") from None
    if dtype.hasobject:
        raise FileFormatError(f"{what} holds Python objects ({dtype}): landsite never loads pickled data")
    if not all(isinstance(n, int) and n >= 0 for n in shape):
        raise FileFormatError(f"{what} declares the shape {shown(shape)}")
    return dtype, shape, math.prod(shape) * dtype.itemsize


def _check_declared(what: str, dtype: np.dtype, shape: tuple, shapes, dtypes) -> None:
    if dtypes is not None and dtype.kind not in dtypes:
        raise FileFormatError(f"{what} holds {dtype}, not an array of the kind expected")
    if shapes is not None:
        allowed = [shapes] if isinstance(shapes, tuple) else list(shapes)
        if not any(len(s) == len(shape) and all(a in (-1, b) for a, b in zip(s, shape, strict=True))
                   for s in allowed):
            want = " or ".join(str(s).replace("-1", "any") for s in allowed)
            raise FileFormatError(f"{what} declares the shape {shape}, expected {want}")


def load_npy(path: str | os.PathLike, what: str, limit: int, *, shape: tuple | Sequence[tuple] | None = None,
             kinds: str | None = None, name: str | None = None) -> np.ndarray:
    """The array of the ``.npy`` file ``path``, its header checked before its data is read.

    ``shape``: the shape expected (-1 for any length along an axis), or a list of allowed shapes;
    ``kinds``: the allowed dtype kinds (``"f"``, ``"iu"``, ``"b"``); ``limit``: the largest file in
    bytes. Raises :class:`FileFormatError` for anything else: not a regular file, not ``.npy`` (an
    ``.npz`` archive, a pickle), another shape or kind, or a header that declares more (or fewer)
    bytes than the file holds.
    """
    label = _label(what, path, name)
    with open_regular(path, what, limit, name) as fh:
        size = os.fstat(fh.fileno()).st_size
        dtype, declared, nbytes = _npy_header(fh, label)
        _check_declared(label, dtype, declared, shape, kinds)
        if fh.tell() + nbytes != size:
            raise FileFormatError(f"{label} declares {dtype} {declared} ({nbytes} bytes of data) but holds "
                                  f"{size - fh.tell()} bytes of data: it is truncated or damaged")
        fh.seek(0)
        try:
            return np.load(fh, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise FileFormatError(f"{label} cannot be read: {clipped(str(exc))}") from None


def load_npz(path: str | os.PathLike, what: str, limit: int,
             shapes: Mapping[str, tuple | Sequence[tuple]] | None = None,
             name: str | None = None) -> dict[str, np.ndarray]:
    """The arrays of the ``.npz`` archive ``path`` by name, every member's header checked first.

    ``limit`` bounds the archive on disk and the sum of its members' expanded sizes (bytes), so a
    compressed member that would expand past it is refused before it is expanded; ``shapes`` maps
    names to the shape (or shapes) each must have, as in :func:`load_npy`. Raises
    :class:`FileFormatError` for a file that is not a regular file or not an ``.npz`` archive, a
    member that is not a ``.npy`` array, a name given twice, a declared size the member does not
    hold, an archive over its limit, or a damaged member (its CRC).
    """
    label = _label(what, path, name)
    with open_regular(path, what, limit, name) as fh:
        try:
            with zipfile.ZipFile(fh) as zf:
                infos = zf.infolist()
                names = [i.filename for i in infos]
                if len(set(names)) != len(names):
                    raise FileFormatError(f"{label} holds a member twice")
                total = sum(i.file_size for i in infos)
                if total > limit:
                    raise FileFormatError(f"{label} expands to {total} bytes, more than the {limit} a "
                                          f"{what} may have")
                for info in infos:
                    if not info.filename.endswith(".npy"):
                        raise FileFormatError(f"{label} holds {shown(info.filename)}, not a .npy array")
                    member = f"{label} member {info.filename[:-4]!r}"
                    with zf.open(info) as m:
                        dtype, declared, nbytes = _npy_header(m, member)
                        header = m.tell()
                    if shapes is not None and info.filename[:-4] in shapes:
                        _check_declared(member, dtype, declared, shapes[info.filename[:-4]], None)
                    if header + nbytes != info.file_size:
                        raise FileFormatError(f"{member} declares {dtype} {declared} ({nbytes} bytes) but "
                                              f"holds {info.file_size - header}: it is damaged")
            fh.seek(0)
            with np.load(fh, allow_pickle=False) as z:
                return {name: z[name] for name in z.files}
        except FileFormatError:
            raise
        except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, OSError, EOFError, KeyError,
                RuntimeError) as exc:  # RuntimeError: also zipfile's unsupported compression methods
            raise FileFormatError(f"{label} is not a readable .npz archive: "
                                  f"{clipped(f'{type(exc).__name__}: {exc}')}") from None


def open_image(path: str | os.PathLike, what: str, limit: int, size: tuple[int, int],
               name: str | None = None) -> np.ndarray:
    """The image file ``path`` (any format Pillow reads) as (height, width, 3) uint8 RGB, if it is
    ``size`` = (width, height) px: the size is read from its header and checked before the image is
    decoded. Raises :class:`FileFormatError` for another size, a damaged or truncated image, and
    Pillow's decompression-bomb limit."""
    from PIL import Image

    label = _label(what, path, name)
    with open_regular(path, what, limit, name) as fh:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", Image.DecompressionBombWarning)
                with Image.open(fh) as im:
                    if im.size != tuple(size):
                        raise FileFormatError(f"{label} is {im.size[0]} x {im.size[1]} px, expected "
                                              f"{size[0]} x {size[1]} px")
                    return np.asarray(im.convert("RGB"))
        except FileFormatError:
            raise
        except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
            raise FileFormatError(f"{label} declares too many pixels to decode: "
                                  f"{clipped(str(exc), 60)}") from None
        except (OSError, ValueError, SyntaxError, EOFError, MemoryError, IndexError, TypeError) as exc:
            # Pillow raises SyntaxError for a broken PNG chunk, OSError for a truncated image
            raise FileFormatError(f"{label} cannot be read as an image: "
                                  f"{clipped(f'{type(exc).__name__}: {exc}')}") from None
