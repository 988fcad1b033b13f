"""The analytic worlds of the tests, built in one place: hand-built cities whose answers are known.

Every world is a :class:`~landsite.world.city.City` of :data:`TEX` m texels with its south-west
corner at (0, 0); boxes are given in metres as (x0, x1, y0, y1), half-open, and must be texel-aligned.

* :func:`flat_city` / :func:`plaza`: one flat surface (a flat plaza by default).
* :func:`tower`: a 100 m plaza with a 10 m x 10 m building on [40, 50] x [40, 50] m.
* :func:`checkerboard`: squares of two labels (and two greys) alternating, like a chess board.
* :func:`two_plaza_world`, :func:`jib_world`, :func:`one_site_world`: 100 m worlds for the closed
  loop (two plazas either side of a tower; a crane jib the operator's map does not know; exactly one
  safe 3 x 3 site).
* :data:`SMALL`: the overrides of the small generated city the tests share.
* :func:`fresh`: a private copy of a city (a simulator moves a city's transients in place).
"""

from __future__ import annotations

import copy

import numpy as np

from landsite.grid import Grid
from landsite.labels import label_id
from landsite.segmentation.oracle import SURFACES
from landsite.world.canvas import CHANGE_KIND
from landsite.world.city import City

#: The oracle without its fitted misses, overlooked and grown hazards (landsite.segmentation.oracle):
#: a near-perfect sensor, for tests whose hand-built worlds have exactly one right answer.
CLEAN_ORACLE = {"spread_m": [0.0] * 6,
                **{f"{kind}_{surface}": [0.0] * 6 for kind in ("miss", "false") for surface in SURFACES}}

#: Texel edge (m) of every analytic world.
TEX = 0.25
#: Overrides of the small generated city the tests share (200 m, 100 x 100 cells; conftest's
#: ``small_city`` is seed 5 of it).
SMALL = {"city": {"size_m": 200.0}}


def texels(box) -> tuple[slice, slice]:
    """(rows, cols) slices of the texels of the box (x0, x1, y0, y1) m."""
    x0, x1, y0, y1 = box
    return slice(round(y0 / TEX), round(y1 / TEX)), slice(round(x0 / TEX), round(x1 / TEX))


def flat_city(width_m: float = 100.0, height_m: float | None = None, label: str = "plaza",
              grey=128) -> City:
    """A flat ``width_m`` x ``height_m`` m area (square if no height) of one ``label`` and colour."""
    g = Grid.covering(width_m, width_m if height_m is None else height_m, TEX)
    return City(g, np.zeros(g.shape, np.float32), np.full(g.shape, label_id(label), np.uint8),
                np.full((*g.shape, 3), grey, np.uint8))


def plaza(size: float = 100.0, label: str = "plaza") -> City:
    """GIVEN a flat paved square of ``size`` m (or of another ``label``)."""
    return flat_city(size, size, label)


def paint(city: City, box, label: str, height: float = 0.0, grey=None) -> tuple[int, int, int, int]:
    """Set the label, height (m) and, when given, the colour of the texels of ``box`` (x0, x1, y0, y1)
    m; returns their texel box (r0, r1, c0, c1)."""
    rows, cols = s = texels(box)
    city.label[s] = label_id(label)
    city.height[s] = height
    if grey is not None:
        city.albedo[s] = grey
    return rows.start, rows.stop, cols.start, cols.stop


def tower(height: float = 30.0) -> City:
    """A 10 m x 10 m building, ``height`` m tall, on [40, 50] x [40, 50] m of a 100 m plaza (grey 150,
    the building 90)."""
    c = flat_city(100.0, grey=150)
    paint(c, (40.0, 50.0, 40.0, 50.0), "building", height, grey=90)
    return c


def checkerboard(size: float, square: float, odd: str = "road", even: str = "plaza",
                 greys: tuple[int, int] = (128, 128)) -> City:
    """A flat ``size`` m square of ``square`` m squares: square (i, j) is ``odd`` (colour greys[1])
    where i + j is odd, else ``even`` (greys[0])."""
    c = flat_city(size, label=even, grey=greys[0])
    n = round(square / TEX)
    r, k = np.indices(c.grid.shape) // n
    odd_squares = (r + k) % 2 == 1
    c.label[odd_squares] = label_id(odd)
    c.albedo[odd_squares] = greys[1]
    return c


def fresh(city: City) -> City:
    """A private copy of a city (simulators move its transients in place)."""
    return copy.deepcopy(city)


# ---- worlds of the closed loop (100 m, road, 0.25 m texels) ----------------------------------

ROAD_GREY, PLAZA_GREY, BUILDING_GREY = 85, (205, 195, 185), (120, 118, 115)
#: Plazas of the two-plaza world, and the tower between them (x0, x1, y0, y1 m; height m).
PLAZA_A = (14.0, 30.0, 40.0, 56.0)
PLAZA_B = (70.0, 86.0, 40.0, 56.0)
TOWER = (44.0, 56.0, 20.0, 80.0)
TOWER_H = 70.0
#: The crane jib of :func:`jib_world` (x0, x1, y0, y1 m) and its height (m).
JIB = (49.0, 51.0, 20.0, 80.0)
JIB_H = 45.0


def two_plaza_world() -> City:
    """100 m x 100 m: road, some 30 m buildings, plazas A (west) and B (east), a 70 m tower between."""
    c = flat_city(100.0, label="road", grey=ROAD_GREY)
    for b in ((2.0, 40.0, 2.0, 30.0), (60.0, 98.0, 2.0, 30.0), (2.0, 40.0, 66.0, 98.0),
              (60.0, 98.0, 66.0, 98.0)):
        paint(c, b, "building", 30.0, BUILDING_GREY)
    for b in (PLAZA_A, PLAZA_B):
        paint(c, b, "plaza", 0.0, PLAZA_GREY)
    paint(c, TOWER, "building", TOWER_H, (100, 100, 110))
    return c


def jib_world() -> City:
    """100 m of road, plazas at the west and east edges, and between them a tower crane's jib, 45 m up
    (a 2 m strip in a 2.5-D world), that went up after the operator's map was made."""
    c = flat_city(100.0, label="road", grey=ROAD_GREY)
    for b in ((2.0, 18.0, 40.0, 56.0), (82.0, 98.0, 40.0, 56.0)):
        paint(c, b, "plaza", 0.0, PLAZA_GREY)
    prior = c.label.copy()
    changes = np.array([[CHANGE_KIND["construction"], *paint(c, JIB, "construction", JIB_H, (220, 180, 40))]],
                       np.int32)
    return City(c.grid, c.height, c.label, c.albedo, prior_label=prior, changes=changes)


def one_site_world() -> City:
    """Road, two 30 m buildings, a plaza the operator's map shows but that is a building site now, and
    an 8 m x 8 m sidewalk whose cell-aligned core holds exactly one safe 3 x 3 site (cells 23-25 x 7-9)."""
    c = flat_city(100.0, label="road", grey=ROAD_GREY)
    paint(c, (13.0, 21.0, 45.0, 53.0), "sidewalk", 0.0, 190)
    for b in ((2.0, 40.0, 2.0, 30.0), (60.0, 98.0, 2.0, 30.0)):
        paint(c, b, "building", 30.0, BUILDING_GREY)
    prior = c.label.copy()
    decoy = texels((60.0, 90.0, 60.0, 90.0))
    prior[decoy] = label_id("plaza")
    paint(c, (60.0, 90.0, 60.0, 90.0), "construction", 0.0, (150, 120, 90))
    return City(c.grid, c.height, c.label, c.albedo, prior_label=prior)
