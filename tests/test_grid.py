"""Grid geometry: rows grow northward; outside points are masked, never wrapped or clipped."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from landsite.errors import InputError
from landsite.grid import Grid, to_north_up


def test_cell_bounds_are_half_open_and_rows_grow_north():
    g = Grid(100.0, 200.0, 2.0, rows=3, cols=4)
    x = [100.0, 101.999, 102.0, 107.999, 100.0]
    y = [200.0, 200.0, 201.0, 205.9, 205.999]
    i, j, inside = g.world_to_cell(x, y)
    assert inside.all()
    assert i.tolist() == [0, 0, 0, 2, 2]
    assert j.tolist() == [0, 0, 1, 3, 0]
    assert g.bounds == (100.0, 200.0, 108.0, 206.0)


def test_outside_points_are_masked_not_clipped():
    g = Grid(0.0, 0.0, 2.0, rows=5, cols=5)
    x = np.array([-0.001, 10.0, 5.0, np.nan, 9.999])
    y = np.array([5.0, 5.0, -1e-9, 5.0, 9.999])
    i, j, inside = g.world_to_cell(x, y)
    assert inside.tolist() == [False, False, False, False, True]
    assert (i[~inside] == -1).all() and (j[~inside] == -1).all()
    assert g.world_to_flat(x, y).tolist() == [-1, -1, -1, -1, 24]


@given(st.integers(0, 49), st.integers(0, 29), st.floats(0.0, 0.999), st.floats(0.0, 0.999))
def test_round_trip(i, j, fx, fy):
    g = Grid(-50.0, 30.0, 2.0, rows=50, cols=30)
    x = g.x0 + (j + fx) * g.cell_size
    y = g.y0 + (i + fy) * g.cell_size
    ii, jj, inside = g.world_to_cell(x, y)
    assert inside and ii == i and jj == j
    cx, cy = g.cell_centre(i, j)
    assert g.world_to_cell(cx, cy)[0] == i


def test_centres_and_geotransform():
    g = Grid.covering(1000.0, 1000.0)
    assert g.shape == (500, 500)
    x, y = g.centres()
    assert x[0, 0] == 1.0 and y[0, 0] == 1.0 and y[-1, 0] == 999.0 and x[0, -1] == 999.0
    assert g.geotransform() == (0.0, 2.0, 0.0, 1000.0, 0.0, -2.0)
    layer = np.arange(6).reshape(2, 3)
    assert to_north_up(layer)[0].tolist() == [3, 4, 5]
    assert (to_north_up(to_north_up(layer)) == layer).all()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"cell_size": 0.0}, "cell_size"),
        ({"cell_size": float("nan")}, "cell_size"),
        ({"rows": 0}, "rows"),
        ({"cols": 2.5}, "cols"),
    ],
)
def test_bad_grid(kwargs, match):
    args = {"x0": 0.0, "y0": 0.0, "cell_size": 2.0, "rows": 3, "cols": 3} | kwargs
    with pytest.raises(InputError, match=match):
        Grid(**args)


def test_covering_rejects_partial_cells_and_bad_indices():
    with pytest.raises(InputError, match="whole number"):
        Grid.covering(101.0, 100.0, 2.0)
    g = Grid.covering(10.0, 10.0)
    with pytest.raises(InputError, match="outside"):
        g.cell_centre(5, 0)
    with pytest.raises(InputError, match="shape"):
        g.check_layer(np.zeros((4, 5)))
