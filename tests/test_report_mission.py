"""The mission report (landsite.report.mission): the descent GIF (frames, timing, colours, captions,
palette) and the page (quantities for people, reasons as columns, the maps zoomed on the flown region)."""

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


# ---- the report page ---------------------------------------------------------------------------------


def _record() -> dict:
    """A mission record over a 1 km area that flew a few hundred metres of it."""
    return {
        "outcome": "landed", "site_safe": True, "sensor": "oracle", "belief": "gbd", "seed": 3,
        "site": {"x": 523.0, "y": 611.0, "i0": 304, "j0": 260, "k": 3, "score": 0.991234,
                 "p_footprint": 0.991234, "p_clear": 0.962, "union_bound": -0.80651},
        "touchdown": {"true": [523.4, 611.2, 0.0], "commanded": [523.0, 611.0], "error_m": 0.447,
                      "distance_to_destination_m": 116.8, "site_safe": True},
        "destination": [500.0, 500.0],
        "flight": {"time_s": 754.0, "path_length_m": 1204.0, "energy_j": 13730.0, "frames": 2},
        "batches": [{"batch": 1, "kind": "survey", "level": 2, "altitude_m": 100.0, "frames": 1,
                     "required": 2254, "trials": 6294, "budget_cut": 0, "estimated_time_s": 1.73,
                     "cells": {"kept": 931, "below_tau": 1321}},
                    {"batch": 2, "kind": "confirm", "level": 6, "altitude_m": 25.0, "frames": 1,
                     "required": None, "trials": 438, "budget_cut": None, "estimated_time_s": 5.48,
                     "cells": {"kept": 9, "budget_cut": 4}}],
        "phases": [{"phase": "survey level 2 (100 m)", "batch": 1, "planned_s": 1.73, "flown_s": 1.73,
                    "to_first_capture_s": 1.73}],
        "compute_s": {"render": 1.2345, "total": 2.5},
        "decisions": {"transitions": [{"time_s": 1.73, "from": "survey", "event": "level done",
                                       "to": "descend", "why": "931 cells feasible"}],
                      "sites": [{"batch": 2, "i0": 304, "j0": 260, "k": 3, "x": 523.0, "y": 611.0,
                                 "score": 0.991234, "p_footprint": 0.991234, "p_clear": 0.962,
                                 "union_bound": -0.80651, "min_exceedance": 0.9,
                                 "declared": True, "why": "declared"}]},
        "reachability": {"kappa": 0.5, "risk": 0.01, "levels": 6, "k": 3, "labels": []},
        "frames": [{"x": 500.0, "y": 500.0, "altitude": 100.0, "level": 2, "purpose": "level"},
                   {"x": 523.0, "y": 611.0, "altitude": 25.0, "level": 6, "purpose": "confirm"}],
        "trajectory": [[0.0, 500.0, 500.0, 100.0], [60.0, 523.0, 611.0, 25.0]],
        "level_closes": [{"batch": 1, "level": 2, "altitude_m": 100.0, "trials": 6294}],
    }


def test_the_report_writes_quantities_for_people_and_reasons_as_columns():
    import re

    from landsite.report.mission import render_html

    page = render_html(_record(), {})
    for shown in ("13.7 kJ", "12 min 34 s", "1.2 km", "0.9912", "0.9620", "-0.8065", "0.447 m", "117 m",
                  "(523, 611) m", "(304, 260, 3)", "1.23 s", "SAFE"):
        assert f">{shown}<" in page, shown
    assert not re.search(r"\de[+-]\d", page) and "{" not in page.split("<body>")[1]  # no exponents, no JSON
    # one column per reason a batch counted cells for, in the order of the reasons, 0 where none
    heads = re.findall(r'<th title="[^"]*">(cells [a-z ]+)</th>', page)
    assert heads == ["cells kept", "cells below tau", "cells budget cut"]
    rows = re.findall(r"<tr><td>(\d)</td><td>(survey|confirm)</td>(.*?)</tr>", page)
    cells = [re.findall(r"<td>([^<]*)</td>", r[2])[-3:] for r in rows]
    assert cells == [["931", "1321", "0"], ["9", "0", "4"]]


def test_the_maps_zoom_on_the_flown_region_with_the_whole_area_as_an_inset():
    from landsite.grid import Grid
    from landsite.report.mission import flown_region, zoom_with_inset
    from landsite.report.plots import new_figure

    grid = Grid(0.0, 0.0, 2.0, 500, 500)
    x0, x1, y0, y1 = flown_region(_record(), grid, footprint=1.0)
    # the path (500, 500) -> (523, 611), widened by what the 100 m capture saw, square, inside the area
    assert x1 - x0 == pytest.approx(y1 - y0) == pytest.approx(111.2 + 200.0)  # y to the touchdown
    assert x0 <= 400.0 and x1 >= 623.0 and y0 <= 400.0 and y1 >= 711.0
    assert (x0, y0) >= (0.0, 0.0) and (x1, y1) <= (1000.0, 1000.0)
    ax = new_figure().add_subplot()
    zoom_with_inset(ax, (x0, x1, y0, y1), grid, np.zeros(grid.shape))
    assert ax.get_xlim() == (x0, x1) and len(ax.child_axes) == 1
    # a mission that flew the whole area is drawn whole, with no inset
    wide = {**_record(), "trajectory": [[0.0, 20.0, 20.0, 100.0], [9.0, 980.0, 980.0, 100.0]]}
    region = flown_region(wide, grid)
    assert region == (0.0, 1000.0, 0.0, 1000.0)
    ax = new_figure().add_subplot()
    zoom_with_inset(ax, region, grid, np.zeros(grid.shape))
    assert not ax.child_axes
    # near the edge the region shifts inside the area
    edge = {**_record(), "trajectory": [[0.0, 5.0, 5.0, 100.0]], "site": None, "touchdown": None,
            "frames": [{"x": 5.0, "y": 5.0, "altitude": 100.0, "level": 2}], "destination": None}
    assert flown_region(edge, grid) == (0.0, 200.0, 0.0, 200.0)
