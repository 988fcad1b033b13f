"""The street network: blocks of varied size separated by streets, painted with lanes and sidewalks.

The area is cut by binary space partitioning: a rectangle larger than the largest block is split by
a street across its longer side at a random position, wider streets first (avenues of four lanes,
then streets of two, then one-lane alleys), until every piece is a block between the smallest and
the largest block size. Streets end on the street they branch from (T junctions) or at the edge of
the area. All geometry is in texels (row 0 south); boxes are half-open ``(r0, r1, c0, c1)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landsite.labels import label_id
from landsite.world import materials as mat
from landsite.world.canvas import Canvas

ROAD = label_id("road")
SIDEWALK = label_id("sidewalk")


@dataclass(frozen=True)
class Road:
    """One straight street.

    ``box`` is the carriageway; ``axis`` 0 for a street running north-south (along rows), 1 for
    east-west. Across the street, from its low side (west or south): a parking lane of ``park_lo``
    texels (0: none), ``lanes`` driving lanes of ``lane_w`` texels, a parking lane of ``park_hi``.
    ``junction`` says whether the low and the high end meet another street (else the area edge).
    """

    box: tuple[int, int, int, int]
    axis: int
    lanes: int
    lane_w: int
    park_lo: int
    park_hi: int
    junction: tuple[bool, bool]

    @property
    def length(self) -> int:
        """Length along the street (texels)."""
        r0, r1, c0, c1 = self.box
        return (r1 - r0) if self.axis == 0 else (c1 - c0)

    @property
    def start(self) -> int:
        """First texel along the street (row for axis 0, column for axis 1)."""
        return self.box[0] if self.axis == 0 else self.box[2]

    @property
    def side(self) -> int:
        """First texel across the street (column for axis 0, row for axis 1)."""
        return self.box[2] if self.axis == 0 else self.box[0]

    def lane_centre(self, k: int) -> float:
        """Across-street texel coordinate of the centre of driving lane ``k`` (0 at the low side)."""
        return self.side + self.park_lo + (k + 0.5) * self.lane_w

    def local(self, a0: int, a1: int, b0: int, b1: int) -> tuple[int, int, int, int]:
        """A box given along (a) and across (b) the street, as a grid box (r0, r1, c0, c1)."""
        return (a0, a1, b0, b1) if self.axis == 0 else (b0, b1, a0, a1)


@dataclass(frozen=True)
class Block:
    """A city block: ``box`` with its sidewalks; ``sides`` (south, north, west, east) that face a
    street; sidewalk width ``sidewalk`` (texels); ``interior`` the box inside the sidewalks."""

    box: tuple[int, int, int, int]
    sides: tuple[bool, bool, bool, bool]
    sidewalk: int

    @property
    def interior(self) -> tuple[int, int, int, int]:
        r0, r1, c0, c1 = self.box
        s, n, w, e = self.sides
        k = self.sidewalk
        return (r0 + k * s, r1 - k * n, c0 + k * w, c1 - k * e)

    @property
    def area(self) -> int:
        r0, r1, c0, c1 = self.box
        return (r1 - r0) * (c1 - c0)

    def strips(self) -> list[tuple[str, tuple[int, int, int, int]]]:
        """The sidewalk strips (side name, box) of the street-facing sides."""
        r0, r1, c0, c1 = self.box
        k = self.sidewalk
        out = []
        for name, faces, box in (("s", self.sides[0], (r0, r0 + k, c0, c1)),
                                 ("n", self.sides[1], (r1 - k, r1, c0, c1)),
                                 ("w", self.sides[2], (r0, r1, c0, c0 + k)),
                                 ("e", self.sides[3], (r0, r1, c1 - k, c1))):
            if faces:
                out.append((name, box))
        return out


def _profile(rng: np.random.Generator, depth: int, texel: float) -> tuple[int, int, int, int]:
    """(lanes, lane width, low parking lane, high parking lane) in texels for a street at BSP depth."""
    if depth <= 1:
        lanes = 4 if rng.random() < 0.6 else 2
    elif depth <= 3:
        lanes = 2 if rng.random() < 0.85 else 1
    else:
        lanes = 2 if rng.random() < 0.6 else 1
    lane_w = round(rng.uniform(3.0, 3.5) / texel)
    if lanes == 1:
        return 1, round(rng.uniform(3.5, 4.5) / texel), 0, 0
    park = [round(rng.uniform(2.0, 2.4) / texel) if rng.random() < 0.7 else 0 for _ in range(2)]
    return lanes, lane_w, park[0], park[1]


def street_network(rng: np.random.Generator, rows: int, cols: int, texel: float,
                   block_min_m: float, block_max_m: float) -> tuple[list[Road], list[Block]]:
    """Partition a rows x cols texel area into streets and blocks (see the module docstring).

    Returns the streets and the blocks (sidewalks 3-5 m wide on their street-facing sides).
    """
    bmin, bmax = round(block_min_m / texel), round(block_max_m / texel)
    roads: list[Road] = []
    blocks: list[Block] = []
    stack = [((0, rows, 0, cols), 0)]
    while stack:
        (r0, r1, c0, c1), depth = stack.pop()
        h, w = r1 - r0, c1 - c0
        lanes, lane_w, park_lo, park_hi = _profile(rng, depth, texel)
        width = lanes * lane_w + park_lo + park_hi
        long = max(h, w)
        stop = long <= bmax and (rng.random() < 0.35 or long < 2 * bmin + width)
        if stop or long < 2 * bmin + width:
            sides = (r0 > 0, r1 < rows, c0 > 0, c1 < cols)
            walk = round(rng.uniform(3.0, 5.0) / texel)
            blocks.append(Block((r0, r1, c0, c1), sides, walk))
            continue
        p = int(rng.integers(bmin, long - bmin - width + 1))
        if h >= w:  # an east-west street across the rectangle
            a = r0 + p
            roads.append(Road((a, a + width, c0, c1), 1, lanes, lane_w, park_lo, park_hi,
                              (c0 > 0, c1 < cols)))
            stack.append(((a + width, r1, c0, c1), depth + 1))
            stack.append(((r0, a, c0, c1), depth + 1))
        else:
            a = c0 + p
            roads.append(Road((r0, r1, a, a + width), 0, lanes, lane_w, park_lo, park_hi,
                              (r0 > 0, r1 < rows)))
            stack.append(((r0, r1, a + width, c1), depth + 1))
            stack.append(((r0, r1, c0, a), depth + 1))
    return roads, blocks


# --------------------------------------------------------------------------------------------
# Painting
# --------------------------------------------------------------------------------------------


def crosswalk_zone(road: Road, texel: float) -> int:
    """Length (texels) at a junction end kept for the crosswalk and stop line."""
    return round(6.0 / texel)


def paint_road(cv: Canvas, rng: np.random.Generator, road: Road, marking_yellow: bool) -> None:
    """Asphalt with repair patches, lane markings, edge lines, crosswalks and stop lines."""
    t = cv.texel
    base = mat.asphalt(rng)
    cv.fill(road.box, ROAD, base, mat.ASPHALT)
    a0, n = road.start, road.length
    b0 = road.side
    width = road.lanes * road.lane_w + road.park_lo + road.park_hi
    for _ in range(int(rng.integers(0, 4))):  # repairs: a patch of other asphalt
        pl = int(rng.integers(round(2 / t), max(round(2 / t) + 1, min(n, round(25 / t)))))
        pw = int(rng.integers(round(1 / t), max(round(1 / t) + 1, width)))
        pa = a0 + int(rng.integers(0, max(1, n - pl)))
        pb = b0 + int(rng.integers(0, max(1, width - pw)))
        cv.fill(road.local(pa, pa + pl, pb, pb + pw), ROAD, mat.vary(rng, mat.asphalt(rng), 0.1),
                mat.ASPHALT)
    white = mat.grey(rng, 185, 230, 4)
    yellow = mat.vary(rng, [215, 180, 70], 0.1)
    fade = rng.uniform(0.0, 0.45)
    paint_w = mat._rgb(white * (1 - fade) + base * fade)
    paint_y = mat._rgb(yellow * (1 - fade) + base * fade)
    zone = crosswalk_zone(road, t)
    lo = a0 + (zone if road.junction[0] else 0)
    hi = a0 + n - (zone if road.junction[1] else 0)
    line = max(1, round(0.15 / t))
    dash_on, dash_off = round(3.0 / t), round(6.0 / t)
    phase = int(rng.integers(0, dash_on + dash_off))

    def stripe(b: float, colour, dashed: bool) -> None:
        b = round(b)
        if hi <= lo:
            return
        if not dashed:
            cv.fill(road.local(lo, hi, b, b + line), ROAD, colour, mat.MARKING)
            return
        for s in range(lo - phase, hi, dash_on + dash_off):
            s0, s1 = max(s, lo), min(s + dash_on, hi)
            if s1 > s0:
                cv.fill(road.local(s0, s1, b, b + line), ROAD, colour, mat.MARKING)

    drive0 = b0 + road.park_lo
    drive1 = drive0 + road.lanes * road.lane_w
    if road.park_lo:
        stripe(drive0, paint_w, False)
    if road.park_hi:
        stripe(drive1 - line, paint_w, False)
    centre = (drive0 + drive1) / 2.0
    if road.lanes == 4:
        colour = paint_y if marking_yellow else paint_w
        stripe(centre - 1.5 * line, colour, False)
        stripe(centre + 0.5 * line, colour, False)
        stripe(drive0 + road.lane_w - line / 2, paint_w, True)
        stripe(drive1 - road.lane_w - line / 2, paint_w, True)
    elif road.lanes == 2:
        stripe(centre - line / 2, paint_y if marking_yellow else paint_w, rng.random() < 0.7)
    # crosswalks (zebra stripes along the traffic) and stop lines at junction ends
    bar, gap, length = round(0.5 / t), round(0.5 / t), round(3.0 / t)
    for end, meets in enumerate(road.junction):
        if not meets or n < 4 * zone:
            continue
        s0 = a0 + round(1.0 / t) if end == 0 else a0 + n - round(1.0 / t) - length
        for b in range(drive0 + gap, drive1 - bar, bar + gap):
            cv.fill(road.local(s0, s0 + length, b, b + bar), ROAD, paint_w, mat.MARKING)
        stop = s0 + length + round(1.0 / t) if end == 0 else s0 - round(1.0 / t) - bar
        if road.lanes >= 2:  # a stop line across the incoming half
            half = (drive0, int(centre)) if end == 0 else (int(centre), drive1)
            cv.fill(road.local(stop, stop + bar, half[0], half[1]), ROAD, paint_w, mat.MARKING)


def paint_sidewalks(cv: Canvas, rng: np.random.Generator, block: Block) -> None:
    """Concrete slabs with joints on each street-facing side, a kerb line at the street edge."""
    t = cv.texel
    colour = mat.concrete(rng)
    joint = mat.vary(rng, colour, 0.0).astype(np.float64) * rng.uniform(0.78, 0.92)
    kerb = mat.grey(rng, 100, 200, 4)
    slab = max(2, round(rng.uniform(1.2, 2.5) / t))
    for name, (r0, r1, c0, c1) in block.strips():
        rr = np.arange(r0, r1)[:, None]
        cc = np.arange(c0, c1)[None, :]
        joints = (rr % slab == 0) | (cc % slab == 0)
        albedo = np.where(joints[..., None], mat._rgb(joint), colour).astype(np.uint8)
        if name == "s":
            albedo[0] = kerb
        elif name == "n":
            albedo[-1] = kerb
        elif name == "w":
            albedo[:, 0] = kerb
        else:
            albedo[:, -1] = kerb
        cv.fill((r0, r1, c0, c1), SIDEWALK, albedo, mat.CONCRETE)
