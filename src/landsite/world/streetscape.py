"""What stands along the streets: parked cars, street trees, lamp posts, benches, bins, phone booths.

Street furniture stands in a band next to the kerb, so that the inner part of each sidewalk stays
free for pedestrians (see ``landsite.world.transients``); a city may also have benches, bins and
phone booths standing free on its plazas (:func:`furnish_plazas`, none by default). Every object is
placed only on free ground of the right surface (``Canvas.is_free``) and recorded in
``Canvas.objects``.
"""

from __future__ import annotations

import numpy as np

from landsite.labels import label_id
from landsite.world import sprites
from landsite.world.blocks import paint_tree
from landsite.world.canvas import Canvas, Sprite
from landsite.world.streets import ROAD, SIDEWALK, Block, Road, crosswalk_zone

PLAZA = label_id("plaza")
#: What stands free on a plaza, by its kind in ``Canvas.objects``.
PLAZA_FURNITURE = {"phone_booth": sprites.phone_booth, "bench": sprites.bench, "bin": sprites.bin_}


def park_along(cv: Canvas, rng: np.random.Generator, road: Road, occupancy: float) -> None:
    """Cars nose to tail in the parking lanes of ``road``, not across junction mouths."""
    t = cv.texel
    zone = crosswalk_zone(road, t) + round(2.0 / t)
    a_lo = road.start + (zone if road.junction[0] else 0)
    a_hi = road.start + road.length - (zone if road.junction[1] else 0)
    width = road.lanes * road.lane_w + road.park_lo + road.park_hi
    for side, lane in ((0, road.park_lo), (1, road.park_hi)):
        if lane == 0:
            continue
        b_lane = road.side if side == 0 else road.side + width - lane
        outside = road.side - 1 if side == 0 else road.side + width  # kerb-side texels
        a = a_lo + int(rng.integers(0, round(3 / t) + 1))
        while a < a_hi:
            s = sprites.random_vehicle(rng, t)
            length, w = s.shape
            gap = round(rng.uniform(0.8, 3.0) / t)
            if rng.random() >= occupancy or a + length > a_hi or w > lane:
                a += length + gap
                continue
            if rng.random() < 0.5:
                s = s.flipped(0)
            b = b_lane + (lane - w) // 2
            m = round(3.0 / t)
            kerb = road.local(max(a - m, 0), a + length + m, outside, outside + 1)
            cb = cv.clip(*kerb)
            mouth = cb is not None and (cv.label[cb[0]:cb[1], cb[2]:cb[3]] == ROAD).any()
            if road.axis == 1:
                s = s.turned()
            box = road.local(a, a + length, b, b + w)
            if not mouth and cv.is_free(box, (ROAD,)):
                cv.stamp(s, box[0], box[2])
                cv.record("parked_vehicle", box)
            a += length + gap


class _Side:
    """One sidewalk strip seen from its kerb: along (a) and across-from-kerb (o) texel coordinates."""

    def __init__(self, name: str, box: tuple[int, int, int, int], corner: int) -> None:
        self.name, self.box = name, box
        r0, r1, c0, c1 = box
        self.along_rows = name in ("w", "e")
        lo, hi = (r0, r1) if self.along_rows else (c0, c1)
        self.a0, self.a1 = lo + corner, hi - corner

    @property
    def length(self) -> int:
        return max(0, self.a1 - self.a0)

    def place(self, a: int, o: int, h: int, w: int) -> tuple[int, int, int, int]:
        """Grid box of an object ``h`` (along) x ``w`` (across) at along ``a``, ``o`` texels from the
        kerb (the kerb texel itself is o = -1)."""
        r0, r1, c0, c1 = self.box
        if self.name == "s":
            return (r0 + 1 + o, r0 + 1 + o + w, a, a + h)
        if self.name == "n":
            return (r1 - 1 - o - w, r1 - 1 - o, a, a + h)
        if self.name == "w":
            return (a, a + h, c0 + 1 + o, c0 + 1 + o + w)
        return (a, a + h, c1 - 1 - o - w, c1 - 1 - o)

    def orient(self, s: Sprite) -> Sprite:
        """Turn a sprite whose rows run along its length so that the length runs along the kerb."""
        return s if self.along_rows else s.turned()


def _try(cv: Canvas, side: _Side, s: Sprite, a: int, o: int, kind: str, margin: int = 1) -> bool:
    s = side.orient(s)
    h, w = s.shape if side.along_rows else s.shape[::-1]
    box = side.place(a, o, h, w)
    if not cv.is_free(box, (SIDEWALK,), margin=margin):
        return False
    cv.stamp(s, box[0], box[2])
    cv.record(kind, box)
    return True


def furnish(cv: Canvas, rng: np.random.Generator, blocks: list[Block], lamp_spacing_m: float,
            furniture_per_100m: float, phone_booths: int) -> None:
    """Street trees, lamp posts, benches, bins and ``phone_booths`` phone booths on the sidewalks."""
    t = cv.texel
    sides: list[_Side] = []
    for block in blocks:
        for name, box in block.strips():
            sides.append(_Side(name, box, block.sidewalk + round(1.0 / t)))
    sides = [s for s in sides if s.length > round(4 / t)]
    if not sides:
        return
    # street trees on some blocks, in pits near the kerb
    for block in blocks:
        if rng.random() >= 0.4:
            continue
        spacing = rng.uniform(8.0, 14.0) / t
        radius, height = rng.uniform(2.0, 3.5), rng.uniform(6.0, 12.0)
        for name, box in block.strips():
            side = _Side(name, box, block.sidewalk + round(2.0 / t))
            for a in np.arange(side.a0 + spacing / 2, side.a1, spacing):
                r0, _, c0, _ = side.place(int(a), round(0.8 / t), 1, 1)
                if cv.label[r0, c0] == SIDEWALK:
                    paint_tree(cv, rng, r0, c0, radius * rng.uniform(0.85, 1.15),
                               height * rng.uniform(0.85, 1.15))
    # lamp posts at a regular spacing
    spacing = lamp_spacing_m / t
    for side in sides:
        for a in np.arange(side.a0 + rng.uniform(0, spacing), side.a1, spacing):
            for shift in (0, 4, -4, 8, -8):
                if _try(cv, side, sprites.lamp_post(rng, t), int(a) + shift, 1, "lamp_post", 0):
                    break
    # benches, bins and phone booths at random places of the furniture band
    lengths = np.array([s.length for s in sides], dtype=np.float64)
    weights = lengths / lengths.sum()
    n_small = int(rng.poisson(furniture_per_100m * lengths.sum() * t / 100.0))
    jobs = ["phone_booth"] * phone_booths + [("bench" if rng.random() < 0.5 else "bin")
                                             for _ in range(n_small)]
    build = {"phone_booth": sprites.phone_booth, "bench": sprites.bench, "bin": sprites.bin_}
    for kind in jobs:
        for _ in range(30):
            side = sides[int(rng.choice(len(sides), p=weights))]
            a = int(rng.integers(side.a0, max(side.a0 + 1, side.a1 - round(2 / t))))
            if _try(cv, side, build[kind](rng, t), a, int(rng.integers(0, 2)), kind, margin=2):
                break


def furnish_plazas(cv: Canvas, rng: np.random.Generator, per_1000m2: float) -> None:
    """Benches, bins and phone booths (in equal shares) standing free on the plazas, ``per_1000m2``
    per 1000 m^2 of plaza on average, each on free plaza with a margin around it; nothing (and no
    draw) when it is 0."""
    if per_1000m2 <= 0:
        return
    t = cv.texel
    rows, cols = np.nonzero(cv.label == PLAZA)
    if not rows.size:
        return
    kinds = list(PLAZA_FURNITURE)
    for _ in range(int(rng.poisson(per_1000m2 * rows.size * t * t / 1000.0))):
        kind = kinds[int(rng.integers(0, len(kinds)))]
        s = PLAZA_FURNITURE[kind](rng, t)
        if rng.random() < 0.5:
            s = s.turned()
        h, w = s.shape
        for _ in range(30):
            k = int(rng.integers(0, rows.size))
            box = (int(rows[k]), int(rows[k]) + h, int(cols[k]), int(cols[k]) + w)
            if cv.is_free(box, (PLAZA,), margin=2):
                cv.stamp(s, box[0], box[2])
                cv.record(kind, box)
                break
