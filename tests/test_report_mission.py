"""The descent GIF of landsite.report.mission: frames, timing, colour fidelity, captions, palette."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image, ImageDraw, ImageSequence

from landsite.errors import InputError
from landsite.report.mission import (
    CAPTION_BAR,
    CAPTION_PX,
    CAPTION_RAMP,
    CAPTION_TEXT,
    gif_palette,
    palette_indices,
    write_descent_gif,
)

MATERIALS = np.array([(90, 90, 95), (150, 150, 145), (170, 70, 50), (60, 130, 50), (30, 90, 30),
                      (200, 190, 160), (40, 70, 140), (230, 230, 230)], dtype=float)


def _city(seed: int = 0, h: int = 180, w: int = 250) -> np.ndarray:
    """A city-like image: blocks of a few materials, a shading gradient and texture noise."""
    rng = np.random.default_rng(seed)
    img = np.empty((h, w, 3))
    img[:] = MATERIALS[0]
    for _ in range(90):
        i, j = rng.integers(0, h - 8), rng.integers(0, w - 8)
        img[i:i + rng.integers(4, 30), j:j + rng.integers(4, 30)] = MATERIALS[rng.integers(0, len(MATERIALS))]
    img *= np.linspace(0.8, 1.1, w)[None, :, None]
    img += rng.normal(0.0, 6.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _thumb(n: int, h: int = 48, w: int = 64) -> np.ndarray:
    """Frame n of a descent over :func:`_city`: a different window, one of three zooms."""
    step = 3 - n % 3
    city = _city()
    i, j = 5 * n, 9 * n
    return np.ascontiguousarray(city[i:i + h * step:step, j:j + w * step:step])


def _caption_bar(text: str, w: int) -> np.ndarray:
    bar = Image.new("RGB", (w, CAPTION_PX), CAPTION_BAR)
    ImageDraw.Draw(bar).text((3, 2), text, fill=CAPTION_TEXT)
    return np.asarray(bar)


def test_descent_gif_frames_timing_colours_and_captions(tmp_path):
    thumbs = [_thumb(n) for n in range(7)]
    thumbs[3] = thumbs[3][:40, :50]  # a smaller image sits at the top left of its frame
    captions = [f"#{n} level {n // 3 + 1} {150 - 10 * n} m  t={4 * n} s" for n in range(7)]
    path = write_descent_gif(tmp_path / "descent.gif", thumbs, captions, seconds_per_frame=0.4)
    assert path == tmp_path / "descent.gif" and not list(tmp_path.glob("*.tmp*"))
    with Image.open(path) as gif:
        assert gif.format == "GIF" and gif.size == (64, 48 + CAPTION_PX) and gif.info["loop"] == 0
        frames, durations = [], []
        for frame in ImageSequence.Iterator(gif):
            durations.append(frame.info["duration"])
            frames.append(np.asarray(frame.convert("RGB")).astype(int))
    assert len(frames) == 7 and durations == [400] * 7
    for n, (got, thumb, cap) in enumerate(zip(frames, thumbs, captions, strict=True)):
        h, w = thumb.shape[:2]
        image = got[CAPTION_PX:CAPTION_PX + h, :w]
        assert np.abs(image - thumb).mean() < 6.0, n  # close to its source
        assert np.abs(image - thumb).max() < 48, n
        bar = _caption_bar(cap, 64).astype(int)
        background = np.all(bar == CAPTION_BAR, axis=-1)
        assert np.all(got[:CAPTION_PX][background] == CAPTION_BAR), n  # the bar's colour exactly
        text = got[:CAPTION_PX][~background]
        assert np.abs(text - bar[~background]).max() <= 12, n  # the anti-aliased text: close, and
        assert np.all(np.ptp(text, axis=-1) <= 10), n  # not visibly tinted
        assert np.abs(got[:CAPTION_PX] - bar).mean() < 1.5, n
        if thumb.shape != thumbs[0].shape:  # the rest of a smaller image's frame is the bar colour
            assert np.all(got[CAPTION_PX + h:] == CAPTION_BAR) and np.all(got[CAPTION_PX:, w:] == CAPTION_BAR)


def test_descent_gif_bad_input(tmp_path):
    with pytest.raises(InputError, match="no captured images"):
        write_descent_gif(tmp_path / "a.gif", [], [])
    with pytest.raises(InputError, match="1 captions for 2 images"):
        write_descent_gif(tmp_path / "a.gif", [_thumb(0), _thumb(1)], ["one"])
    with pytest.raises(InputError, match="seconds_per_frame"):
        write_descent_gif(tmp_path / "a.gif", [_thumb(0)], ["one"], seconds_per_frame=0.0)
    with pytest.raises(InputError, match="seconds_per_frame"):
        write_descent_gif(tmp_path / "a.gif", [_thumb(0)], ["one"], seconds_per_frame="fast")
    assert not list(tmp_path.iterdir())


def test_gif_palette_holds_the_caption_ramp_and_a_few_colours_exactly():
    rng = np.random.default_rng(1)
    colours = rng.integers(0, 256, (20, 3), dtype=np.uint8)
    frames = colours[rng.integers(0, 20, (3, 30, 40))]
    palette = gif_palette(frames)
    assert palette.shape == (256, 3) and palette.dtype == np.uint8
    assert tuple(palette[0]) == CAPTION_BAR and tuple(palette[1]) == CAPTION_TEXT
    ramp = palette[:CAPTION_RAMP].astype(int)
    assert np.all(ramp == ramp[:, :1])  # greys from black to white
    assert np.array_equal(np.sort(ramp[:, 0]), np.rint(np.linspace(0, 255, CAPTION_RAMP)))
    assert {tuple(c) for c in colours} <= {tuple(c) for c in palette}  # few colours: all kept
    assert gif_palette(frames, colours=24).shape == (24, 3)
    with pytest.raises(InputError, match="uint8"):
        gif_palette(frames.astype(np.float32))
    with pytest.raises(InputError, match="17 to 256"):
        gif_palette(frames, colours=300)


def test_palette_indices_are_nearest_up_to_the_table_cells():
    rng = np.random.default_rng(2)
    palette = rng.integers(0, 256, (40, 3), dtype=np.uint8)
    palette[0], palette[1] = (0, 0, 0), (255, 255, 255)
    pixels = rng.integers(0, 256, (5000, 3), dtype=np.uint8)
    pixels[:2] = palette[:2]
    index = palette_indices(pixels, palette, exact=(0, 1))
    assert index.shape == (5000,) and index.dtype == np.uint8 and index.max() < 40
    d = np.linalg.norm(pixels[:, None].astype(float) - palette[None].astype(float), axis=-1)
    got = d[np.arange(5000), index]
    assert np.all(got <= d.min(axis=1) + 2 * np.sqrt(3) * 1.5 + 1e-9)  # cell centre at most 2.6 away
    assert np.mean(got == d.min(axis=1)) > 0.9
    assert index[0] == 0 and index[1] == 1  # exact colours keep their entry
    with pytest.raises(InputError, match="palette"):
        palette_indices(pixels, np.zeros((300, 3), np.uint8))
