"""Truth on hand-built worlds whose answers are computed by hand: flat plaza, checkerboard, tower."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from landsite.config import load_config
from landsite.errors import ConfigError, InputError
from landsite.grid import Grid
from landsite.labels import LANDABLE, NUM_CLASSES, TRANSIENT, label_id
from landsite.sensing.camera import rot_z
from landsite.world.city import City
from landsite.world.truth import (
    CLEARANCE_LABELS,
    HAZARDS,
    block_safe,
    cell_safe,
    cell_truth,
    cells_region_truth,
    cells_safe,
    drone_frame_positions,
    footprint_safe,
    footprint_truth,
    hazards_in,
    region_truth,
)
from worlds import TEX, checkerboard, paint, plaza, tower

CELL = Grid.covering(100.0, 100.0, 2.0)  # 50 x 50 cells of 8 x 8 texels


@pytest.fixture(scope="module")
def cfg():
    return load_config().truth


def test_flat_plaza_is_safe_everywhere(cfg):
    safe = cell_safe(plaza(), CELL, cfg)
    assert safe.shape == (50, 50) and safe.all()
    assert block_safe(safe, 3).shape == (48, 48) and block_safe(safe, 3).all()
    assert footprint_safe(plaza(), 50.3, 12.7, 0.5, cfg)


@pytest.mark.parametrize("label", ["road", "water", "building", "tree"])
def test_non_landable_surfaces_are_unsafe(cfg, label):
    assert not cell_safe(plaza(label=label), CELL, cfg).any()


def test_checkerboard_safe_cells_are_the_paved_ones(cfg):
    c = checkerboard(100.0, 2.0, odd="road", even="plaza")
    board = (np.add.outer(np.arange(50), np.arange(50)) % 2).astype(bool)  # True: road cell
    safe = cell_safe(c, CELL, cfg)
    np.testing.assert_array_equal(safe, ~board)
    assert not block_safe(safe, 2).any()
    np.testing.assert_array_equal(block_safe(safe, 1), safe)
    # the same board seen by cells shifted by 1 m: every cell straddles a road square
    shifted = Grid(1.0, 1.0, 2.0, 49, 49)
    assert not cell_safe(c, shifted, cfg).any()


def test_tower_clearance_ring_hand_counted(cfg):
    c = tower()
    t1 = cell_truth(c, CELL, cfg)  # clearance 1 m: only the tower and the cells touching it fail
    assert (~t1.safe).sum() == 49  # 7 x 7: j, i in 19..25
    assert not t1.safe[19:26, 19:26].any() and t1.safe[18, 18:27].all()
    assert t1.landable[19, 19] and not t1.clear[19, 19]
    # clearance 2.5 m: gaps per axis are 0 (7 cells) or 2 m (2 cells); hypot(0, 2) < 2.5 <= hypot(2, 2)
    safe = cell_safe(c, CELL, load_config(overrides={"truth": {"clearance": 2.5}}).truth)
    assert (~safe).sum() == 49 + 2 * 7 * 2
    assert safe[18, 18] and not safe[18, 19]


def test_footprint_gap_to_a_wall(cfg):
    c = tower()  # west wall at x = 40 m; clearance 1 m; half size 0.5 m
    far, near = footprint_truth(c, 38.4, 45.0, 0.5, cfg), footprint_truth(c, 38.6, 45.0, 0.5, cfg)
    assert far.safe and far.failed == ()
    assert not near.safe and near.failed == ("clear",) and near.majority_label == label_id("plaza")
    on_roof = footprint_truth(c, 45.0, 45.0, 0.5, cfg)
    assert not on_roof.safe and on_roof.majority_label == label_id("building")
    assert not footprint_truth(c, 0.3, 50.0, 0.5, cfg).inside  # hangs over the west edge


def test_footprint_agrees_with_cells_on_cell_squares():
    c = tower()
    paint(c, (10, 11, 10, 10.5), "person", 1.7)
    paint(c, (70, 70.25, 20, 20.25), "street_furniture", 6.0)  # a lamp post
    paint(c, (20, 22, 70, 71), "sidewalk", 0.15)  # a kerb inside one cell: range 0.15 m <= 0.2 m
    paint(c, (30, 31, 70, 71), "sidewalk", 0.3)  # range 0.3 m > 0.2 m
    for clearance in (0.0, 1.0, 2.5):
        t = load_config(overrides={"truth": {"clearance": clearance}}).truth
        cells = cell_safe(c, CELL, t)
        x, y = CELL.centres()
        np.testing.assert_array_equal(footprint_safe(c, x, y, 1.0, t), cells)


def test_transients_flatness_and_tall_objects(cfg):
    c = plaza()
    paint(c, (10, 11, 10, 10.5), "person", 1.7)  # cell (5, 5); not tall: neighbours unaffected
    paint(c, (70, 70.25, 20, 20.25), "street_furniture", 6.0)  # lamp post in cell (10, 35), corner
    paint(c, (20, 22, 70, 71), "sidewalk", 0.15)  # cell (35, 10): kerb of 0.15 m
    paint(c, (30, 31, 70, 71), "sidewalk", 0.3)  # cell (35, 15): step of 0.3 m
    paint(c, (80, 80.5, 80, 80.5), "tree", 0.5)  # a low bush labelled tree: needs clearance
    t = cell_truth(c, CELL, cfg)
    assert not t.no_transient[5, 5] and t.safe[5, 4] and t.safe[4, 5]
    # lamp post at texel [70, 70.25] x [20, 20.25]: cells within 1 m are (10, 34), (9, 34), (9, 35)
    assert not t.clear[10, 35]
    assert not t.safe[10, 34] and not t.safe[9, 34] and not t.safe[9, 35]
    assert t.safe[10, 33] and t.safe[8, 35] and t.safe[11, 35]
    assert t.flat[35, 10] and t.safe[35, 10]
    assert not t.flat[35, 15] and t.landable[35, 15]
    assert not t.clear[39, 39] and not t.safe[40, 40] and t.safe[38, 40]
    assert cell_truth(c, CELL, load_config(overrides={"truth": {"clearance": 0.0}}).truth).clear.all()


@settings(max_examples=60, deadline=None)
@given(arrays(bool, st.tuples(st.integers(1, 9), st.integers(1, 9))), st.integers(1, 5))
def test_block_safe_matches_brute_force(safe, k):
    got = block_safe(safe, k)
    rows, cols = safe.shape
    want = np.array([[safe[i:i + k, j:j + k].all() for j in range(cols - k + 1)]
                     for i in range(rows - k + 1)], dtype=bool).reshape(max(rows - k + 1, 0),
                                                                       max(cols - k + 1, 0))
    np.testing.assert_array_equal(got, want)


def test_bad_inputs(cfg):
    c = plaza(20.0)
    with pytest.raises(InputError, match="whole number"):
        cell_safe(c, Grid(0.0, 0.0, 0.3, 10, 10), cfg)
    with pytest.raises(InputError, match="cell corner"):
        cell_safe(c, Grid(0.1, 0.0, 2.0, 5, 5), cfg)
    with pytest.raises(InputError, match="extend outside"):
        cell_safe(c, Grid.covering(40.0, 40.0, 2.0), cfg)
    with pytest.raises(InputError, match="k must be"):
        block_safe(np.ones((3, 3), bool), 0)
    with pytest.raises(InputError, match="bool"):
        block_safe(np.ones((3, 3)), 2)
    with pytest.raises(InputError, match="half_size"):
        footprint_truth(c, 5.0, 5.0, 0.0, cfg)
    with pytest.raises(InputError, match="footprint x must be a finite number, got nan"):
        footprint_truth(c, float("nan"), 5.0, 0.5, cfg)
    with pytest.raises(ConfigError, match="flatnes"):
        load_config(overrides={"truth": {"flatnes": 0.1}})
    with pytest.raises(ConfigError, match="truth.clearance"):
        load_config(overrides={"truth": {"clearance": -1.0}})


def test_texel_gap_is_square_to_square(cfg):
    c = plaza(10.0)
    paint(c, (5.0, 5.25, 5.0, 5.25), "tree", 8.0)  # one obstacle texel at index (20, 20)
    centre = lambda k: (k + 0.5) * 0.25  # noqa: E731 - the centre (m) of texel k
    # each region one texel: the gap to the obstacle is texel square to texel square (clearance 1 m)
    row = region_truth(c, centre(np.arange(20, 27)), centre(20), 0.125, cfg).clear
    np.testing.assert_array_equal(row, [False] * 5 + [True] * 2)  # offsets 0..4 blocked, 5 free
    clear = region_truth(c, centre(np.array([24, 24])), centre(np.array([24, 23])), 0.125, cfg).clear
    assert clear[0] and not clear[1]  # gaps hypot(0.75, 0.75) >= 1 > hypot(0.5, 0.75)


def brute_region(label, height, x, y, half, cfg):
    """The four tests of one region straight from the definitions (texels of TEX m from (0, 0))."""
    cx, cy = (np.arange(label.shape[1]) + 0.5) * TEX, (np.arange(label.shape[0]) + 0.5) * TEX
    dx, dy = np.abs(cx - x)[None, :], np.abs(cy - y)[:, None]
    inner = (dx < 0.5 * TEX + half - 1e-6 * TEX) & (dy < 0.5 * TEX + half - 1e-6 * TEX)
    if not inner.any():
        return (False, False, False, False)
    gap = np.hypot(np.maximum(dy - 0.5 * TEX - half, 0.0), np.maximum(dx - 0.5 * TEX - half, 0.0))
    obstacle = np.isin(label, [label_id(n) for n in CLEARANCE_LABELS]) | (height >= cfg.tall_object_height)
    h = height[inner].astype(np.float64)
    return (bool(LANDABLE[label[inner]].all()), not bool(TRANSIENT[label[inner]].any()),
            bool(h.max() - h.min() <= cfg.flatness + 1e-6),
            not bool((obstacle & (gap < cfg.clearance * (1 - 1e-6))).any()))


@settings(max_examples=60, deadline=None)
@given(arrays(np.uint8, st.tuples(st.integers(4, 16), st.integers(4, 16)),
              elements=st.integers(0, NUM_CLASSES - 1)),
       st.floats(-1.0, 5.0), st.floats(-1.0, 5.0), st.sampled_from([0.125, 0.5, 0.6, 1.0, 1.3]),
       st.sampled_from([0.0, 0.25, 1.0, 1.1]))
def test_region_truth_matches_the_definitions(labels, x, y, half, clearance):
    # GIVEN random labels and heights on a small texel grid, and a square anywhere, even half outside
    rng = np.random.default_rng(labels.size)
    heights = rng.choice([0.0, 0.1, 0.3, 2.0, 5.0], labels.shape).astype(np.float32)
    g = Grid(0.0, 0.0, TEX, *labels.shape)
    c = City(g, heights, labels, np.zeros((*labels.shape, 3), np.uint8))
    t = load_config(overrides={"truth": {"clearance": clearance}}).truth
    # WHEN it is judged THEN the compiled pass gives what the definitions say
    r = region_truth(c, x, y, half, t)
    got = (bool(r.landable[0]), bool(r.no_transient[0]), bool(r.flat[0]), bool(r.clear[0]))
    assert got == brute_region(labels, heights, x, y, half, t)
    x_max, y_max = labels.shape[1] * TEX, labels.shape[0] * TEX
    assert bool(r.inside[0]) == (x - half >= -1e-9 and y - half >= -1e-9 and x + half <= x_max + 1e-9
                                 and y + half <= y_max + 1e-9)


def test_drone_frame_positions_by_hand():
    # a position bias: the drone's frame is the world shifted by b, so its (x, y) is at (x, y) - b
    shift = np.eye(4)
    shift[:3, 3] = [-1.5, 0.5, -0.4]
    x, y = drone_frame_positions(shift, [10.0, 20.0], [5.0, 5.0])
    np.testing.assert_allclose(x, [8.5, 18.5])
    np.testing.assert_allclose(y, [5.5, 5.5])
    # a yaw error of 90 degrees about a camera at (50, 50, 30): the point 10 m east of it is truly
    # 10 m north of it
    m = np.eye(4)
    m[:3, :3] = rot_z(np.pi / 2)
    m[:3, 3] = np.array([50.0, 50.0, 30.0]) - m[:3, :3] @ np.array([50.0, 50.0, 30.0])
    x, y = drone_frame_positions(m, 60.0, 50.0)
    assert x == pytest.approx(50.0) and y == pytest.approx(60.0)
    # a tilt: the vertical through the point meets the true ground where the tilted frame puts it
    tilt = np.eye(4)
    a = 0.01
    tilt[:3, :3] = [[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]]
    x, y = drone_frame_positions(tilt, 30.0, 0.0)
    p = tilt @ np.array([30.0, 0.0, np.tan(a) * 30.0 / 1.0, 1.0])  # the drone-frame point whose true z is 0
    assert p[2] == pytest.approx(0.0, abs=1e-9) and x == pytest.approx(p[0]) and y == pytest.approx(0.0)
    with pytest.raises(InputError, match="drone-to-world transform"):
        drone_frame_positions(np.eye(3), 0.0, 0.0)


def test_cells_in_the_drone_frame_are_judged_where_their_ground_lies(cfg):
    # GIVEN a board of 2 m road and plaza squares, and a drone whose frame is 2 m east of the world
    c = checkerboard(100.0, 2.0, odd="road", even="plaza")
    board = (np.add.outer(np.arange(50), np.arange(50)) % 2).astype(bool)  # True: road cell
    shift = np.eye(4)
    shift[0, 3] = -2.0  # its cell (i, j) truly lies over the world's cell (i, j - 1)
    cells = np.arange(1, 50) + 20 * 50  # row 20, columns 1..49
    got = cells_safe(c, CELL, cells, cfg, shift)
    np.testing.assert_array_equal(got, ~board[20, :49])
    np.testing.assert_array_equal(cells_safe(c, CELL, cells, cfg), ~board[20, 1:])
    # half a cell off: every cell straddles a road square; shifted out of the city: not inside
    shift[0, 3] = -1.0
    assert not cells_safe(c, CELL, cells, cfg, shift).any()
    shift[0, 3] = -3.0
    r = cells_region_truth(c, CELL, [20 * 50], cfg, shift)
    assert not r.inside[0] and not r.safe[0]


def test_a_window_of_cells_is_judged_as_the_whole_grid_judges_it(cfg):
    # GIVEN a tower, a lamp post and a person on a plaza: obstacles whose clearance crosses cell edges
    c = tower()
    paint(c, (70, 70.25, 20, 20.25), "street_furniture", 6.0)
    paint(c, (10, 11, 10, 10.5), "person", 1.7)
    whole = cell_truth(c, CELL, cfg)
    for window in ((8, 13, 32, 38), (0, 50, 0, 50), (38, 42, 38, 52 - 2), (4, 6, 4, 7)):
        i0, i1, j0, j1 = window
        part = cell_truth(c, CELL, cfg, window)
        for name in ("landable", "no_transient", "flat", "clear"):
            np.testing.assert_array_equal(getattr(part, name), getattr(whole, name)[i0:i1, j0:j1], name)
    # cells_safe judges scattered flat ids over their bounding box, in the order asked
    ids = np.array([10 * 50 + 35, 5 * 50 + 5, 9 * 50 + 34, 20 * 50 + 20])
    np.testing.assert_array_equal(cells_safe(c, CELL, ids, cfg), whole.safe.ravel()[ids])
    assert cells_safe(c, CELL, [], cfg).shape == (0,)
    with pytest.raises(InputError, match="cell id 2500 is not a flat index"):
        cells_safe(c, CELL, [2500], cfg)
    with pytest.raises(InputError, match="cell window"):
        cell_truth(c, CELL, cfg, (5, 5, 0, 3))


def test_the_hazards_on_a_region_are_named_from_its_labels(cfg):
    # GIVEN a plaza with a person (0.5 m) and a bench (1 m) on it, 10 m apart
    c = plaza()
    paint(c, (20.0, 20.5, 20.0, 20.5), "person", 1.7)
    paint(c, (30.0, 31.0, 20.0, 20.5), "street_furniture", 0.5)
    r = region_truth(c, [21.0, 31.0, 50.0, 25.0], [21.0, 21.0, 50.0, 20.0], 1.0, cfg)
    # THEN each region names the hazards lying on it (a square over both names both), none elsewhere
    assert [hazards_in(b) for b in r.labels] == [("person",), ("street_furniture",), (), ()]
    wide = region_truth(c, 25.0, 20.5, 6.0, cfg)
    assert hazards_in(wide.labels[0]) == ("street_furniture", "person")  # the label table's order
    assert HAZARDS == ("vehicle", "street_furniture", "person")
    assert footprint_truth(c, 20.25, 20.25, 0.5, cfg).hazards == ("person",)
    assert footprint_truth(c, 50.0, 50.0, 0.5, cfg).hazards == ()
