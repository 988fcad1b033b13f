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
from landsite.labels import label_id
from landsite.world.truth import (
    block_safe,
    cell_safe,
    cell_truth,
    cells_safe,
    footprint_safe,
    footprint_truth,
    texel_clear,
    within_gap,
)
from worlds import checkerboard, paint, plaza, tower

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
    assert texel_clear(c, load_config(overrides={"truth": {"clearance": 0.0}}).truth).all()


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
    clear = texel_clear(c, cfg)  # clearance 1 m = 4 texels of gap
    row = clear[20, 20:27]
    np.testing.assert_array_equal(row, [False] * 5 + [True] * 2)  # offsets 0..4 blocked, 5 free
    assert clear[24, 24] and not clear[23, 24]  # gaps hypot(0.75, 0.75) >= 1 > hypot(0.5, 0.75)


@settings(max_examples=60, deadline=None)
@given(arrays(bool, st.tuples(st.integers(1, 12), st.integers(1, 12))),
       st.one_of(st.floats(0.0, 6.0, allow_nan=False), st.sampled_from([1.0, 4.0, 5.0, 5.0 + 1e-12])))
def test_within_gap_matches_brute_force(mask, gap):
    got = within_gap(mask, gap)
    ii, jj = np.nonzero(mask)
    rows, cols = mask.shape
    want = np.zeros_like(mask)
    for i in range(rows):
        for j in range(cols):
            if len(ii):
                n = np.maximum(np.abs(ii - i) - 1, 0)
                m = np.maximum(np.abs(jj - j) - 1, 0)
                want[i, j] = bool(np.min(np.hypot(n, m)) < gap)
    np.testing.assert_array_equal(got, want)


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
