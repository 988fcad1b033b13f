"""Land use of the city blocks: buildings with roof detail, parks, plazas, parking lots, building sites.

Each ``paint_*`` function fills the interior of one block (inside its sidewalks) on a
:class:`~landsite.world.canvas.Canvas`. Sizes are drawn in metres and converted to texels; every
random choice comes from the generator passed in.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from landsite.labels import label_id
from landsite.world import materials as mat
from landsite.world import sprites
from landsite.world.canvas import Canvas, disc_mask

BUILDING = label_id("building")
SIDEWALK = label_id("sidewalk")
PLAZA = label_id("plaza")
GRASS = label_id("grass")
TREE = label_id("tree")
WATER = label_id("water")
CONSTRUCTION = label_id("construction")

Box = tuple[int, int, int, int]


def _dims(box: Box) -> tuple[int, int]:
    return box[1] - box[0], box[3] - box[2]


def split_lots(rng: np.random.Generator, box: Box, lot_min: int, lot_max: int) -> list[Box]:
    """Cut ``box`` into lots whose edges lie between ``lot_min`` and about ``lot_max`` texels."""
    out: list[Box] = []
    stack = [box]
    while stack:
        r0, r1, c0, c1 = stack.pop()
        h, w = r1 - r0, c1 - c0
        long = max(h, w)
        if long < 2 * lot_min or (long <= lot_max and rng.random() < 0.5):
            out.append((r0, r1, c0, c1))
            continue
        p = int(rng.integers(lot_min, long - lot_min + 1))
        if h >= w:
            stack += [(r0, r0 + p, c0, c1), (r0 + p, r1, c0, c1)]
        else:
            stack += [(r0, r1, c0, c0 + p), (r0, r1, c0 + p, c1)]
    return out


# --------------------------------------------------------------------------------------------
# Trees
# --------------------------------------------------------------------------------------------


def paint_tree(cv: Canvas, rng: np.random.Generator, r: float, c: float, radius_m: float,
               height_m: float) -> None:
    """A round canopy centred at texel (r, c): dome-shaped heights up to ``height_m``."""
    radius = radius_m / cv.texel
    mask, d = disc_mask(radius)
    # lumpy outline and crown
    n = mask.shape[0]
    lump = rng.uniform(-0.12, 0.12, (n, n)).astype(np.float32)
    lump = ndimage.uniform_filter(lump, size=max(3, n // 5))
    mask = d <= 1.0 + lump
    dd = np.clip(d, 0.0, 1.0)
    h = height_m * (0.62 + 0.38 * np.sqrt(1.0 - dd * dd)) + 0.8 * lump * height_m
    h = np.maximum(h, 2.0).astype(np.float32)
    base = mat.foliage(rng)
    shade = (1.0 + 0.5 * lump)[..., None]
    albedo = np.clip(base[None, None, :] * shade, 0, 255).astype(np.uint8)
    r0, c0 = round(r) - n // 2, round(c) - n // 2
    box = (r0, r0 + n, c0, c0 + n)
    cv.raise_max(box, TREE, albedo, mat.FOLIAGE, h, mask)
    cv.record("tree", box)


# --------------------------------------------------------------------------------------------
# Buildings
# --------------------------------------------------------------------------------------------


def _rim(mask: np.ndarray, k: int) -> np.ndarray:
    inner = ndimage.binary_erosion(mask, iterations=k, border_value=0)
    return mask & ~inner


def paint_roof_details(cv: Canvas, rng: np.random.Generator, box: Box, mask: np.ndarray,
                       h: float, roof_colour) -> None:
    """Parapet, HVAC boxes, stair housing, solar panels, skylights and a water tank on a flat roof."""
    t = cv.texel
    r0, r1, c0, c1 = box
    height = cv.height[r0:r1, c0:c1]
    albedo = cv.albedo[r0:r1, c0:c1]
    material = cv.material[r0:r1, c0:c1]
    # parapet
    k = int(rng.integers(1, 3))
    rim = _rim(mask, k)
    height[rim] = h + rng.uniform(0.5, 1.2)
    albedo[rim] = mat.vary(rng, roof_colour, 0.2) if rng.random() < 0.5 else mat.concrete(rng)
    material[rim] = mat.CONCRETE
    roof = _Roof(rng, t, h, _dims(box), height, albedo, material, mask & ~_rim(mask, k + round(0.5 / t)))
    area_m2 = float(mask.sum()) * t * t
    if rng.random() < 0.15 and area_m2 > 200:
        _solar_field(roof)
    if area_m2 > 120:  # stair / lift housing
        sh, sw = round(rng.uniform(2.5, 4.5) / t), round(rng.uniform(2.5, 4.5) / t)
        at = roof.place(sh, sw)
        if at is not None:
            roof.fill(at, sh, sw, h + rng.uniform(2.5, 3.5), mat.vary(rng, roof_colour, 0.25), mat.CONCRETE)
    for _ in range(int(rng.poisson(area_m2 / 250.0))):
        _hvac_box(roof)
    for _ in range(int(rng.poisson(area_m2 / 600.0))):  # skylights
        sh, sw = round(rng.uniform(1.0, 3.0) / t), round(rng.uniform(1.0, 3.0) / t)
        at = roof.place(sh, sw, tries=3)
        if at is not None:
            roof.fill(at, sh, sw, h + 0.3, mat.grey(rng, 60, 160, 10), mat.GLASS)
    if rng.random() < 0.05 and area_m2 > 150:  # water tank
        tank, _ = disc_mask(rng.uniform(1.2, 2.2) / t)
        at = roof.place(*tank.shape)
        if at is not None:
            a, b = at
            sub = (slice(a, a + tank.shape[0]), slice(b, b + tank.shape[1]))
            height[sub][tank] = h + rng.uniform(3.0, 5.0)
            albedo[sub][tank] = mat.vary(rng, [110, 85, 60], 0.3)
            material[sub][tank] = mat.WOOD


class _Roof:
    """A flat roof being furnished: its generator, texel (m), height h (m), size (texels), its
    height, albedo and material windows (views into the canvas) and the inner area (inside the
    parapet) items go on."""

    def __init__(self, rng: np.random.Generator, texel: float, h: float, dims: tuple[int, int],
                 height: np.ndarray, albedo: np.ndarray, material: np.ndarray, inner: np.ndarray) -> None:
        self.rng, self.t, self.h, self.dims = rng, texel, h, dims
        self.height, self.albedo, self.material, self.inner = height, albedo, material, inner

    def place(self, sh: int, sw: int, tries: int = 8) -> tuple[int, int] | None:
        """A random free spot (row, col) of ``sh`` x ``sw`` texels on the bare roof, or None."""
        hh, ww = self.dims
        if sh >= hh or sw >= ww:
            return None
        for _ in range(tries):
            a = int(self.rng.integers(0, hh - sh + 1))
            b = int(self.rng.integers(0, ww - sw + 1))
            if self.inner[a:a + sh, b:b + sw].all() and (self.height[a:a + sh, b:b + sw] == self.h).all():
                return a, b
        return None

    def fill(self, at: tuple[int, int], sh: int, sw: int, top: float, colour, material: int) -> None:
        """A box of ``sh`` x ``sw`` texels at ``at``, ``top`` m high, of one colour and material."""
        a, b = at
        self.height[a:a + sh, b:b + sw] = top
        self.albedo[a:a + sh, b:b + sw] = colour
        self.material[a:a + sh, b:b + sw] = material


def _solar_field(roof: _Roof) -> None:
    """Rows of solar panels over a random part of the roof."""
    rng, t = roof.rng, roof.t
    hh, ww = roof.dims
    fh = round(rng.uniform(0.3, 0.6) * hh)
    fw = round(rng.uniform(0.3, 0.6) * ww)
    at = roof.place(fh, fw)
    if at is None:
        return
    a, b = at
    panel = mat.roof(rng, mat.SOLAR)
    period = round(rng.uniform(1.5, 2.2) / t)
    rows = (np.arange(fh) % period) < round(1.0 / t)
    sub = (slice(a, a + fh), slice(b, b + fw))
    m = np.zeros((fh, fw), bool)
    m[rows] = True
    roof.height[sub][m] = roof.h + 0.4
    roof.albedo[sub][m] = panel
    roof.material[sub][m] = mat.SOLAR


def _hvac_box(roof: _Roof) -> None:
    """A metal HVAC box, half of the larger ones with a fan."""
    rng, t = roof.rng, roof.t
    sh, sw = round(rng.uniform(1.2, 5.0) / t), round(rng.uniform(1.2, 4.0) / t)
    at = roof.place(sh, sw, tries=4)
    if at is None:
        return
    top = roof.h + rng.uniform(1.0, 2.8)
    roof.fill(at, sh, sw, top, mat.roof(rng, mat.METAL), mat.METAL)
    if rng.random() < 0.5 and min(sh, sw) >= 4:
        a, b = at
        fan, _ = disc_mask(min(sh, sw) / 2.0 - 1.0)
        fa, fb = a + (sh - fan.shape[0]) // 2, b + (sw - fan.shape[1]) // 2
        sub = roof.albedo[fa:fa + fan.shape[0], fb:fb + fan.shape[1]]
        sub[fan[: sub.shape[0], : sub.shape[1]]] = mat.grey(rng, 30, 70)


def paint_building(cv: Canvas, rng: np.random.Generator, box: Box, h: float, yard: tuple) -> None:
    """One building on ``box``: a rectangle, L-shape, courtyard block or podium with a tower.

    ``yard`` is (label, colour, material) of the open ground left inside the box (courtyards).
    """
    t = cv.texel
    hh, ww = _dims(box)
    mask = np.ones((hh, ww), bool)
    u = rng.random()
    if u < 0.2 and min(hh, ww) > round(14 / t):  # L-shape: cut a corner
        ch, cw = round(hh * rng.uniform(0.3, 0.55)), round(ww * rng.uniform(0.3, 0.55))
        a = 0 if rng.random() < 0.5 else hh - ch
        b = 0 if rng.random() < 0.5 else ww - cw
        mask[a:a + ch, b:b + cw] = False
    elif u < 0.3 and min(hh, ww) > round(28 / t):  # courtyard
        k = round(rng.uniform(7, 11) / t)
        mask[k:hh - k, k:ww - k] = False
    tile = h < 16 and rng.random() < 0.4 and u >= 0.3
    if tile:
        kind = mat.ROOF_TILE
    else:
        kind = int(rng.choice([mat.ROOF_GRAVEL, mat.ROOF_TAR, mat.ROOF_MEMBRANE, mat.METAL,
                               mat.ROOF_GREEN], p=[0.45, 0.2, 0.2, 0.08, 0.07]))
    colour = mat.roof(rng, kind)
    heights = np.full((hh, ww), h, np.float32)
    albedo = np.empty((hh, ww, 3), np.uint8)
    albedo[:] = colour
    if tile:  # gable roof, ridge along the long side, tile courses across the slope
        along_rows = hh >= ww
        across = np.arange(ww if along_rows else hh)
        dist = np.minimum(across + 0.5, (ww if along_rows else hh) - across - 0.5)
        rise = (dist * t * np.tan(np.radians(rng.uniform(25, 40)))).astype(np.float32)
        heights += rise[None, :] if along_rows else rise[:, None]
        course = max(2, round(0.4 / t))
        lines = (np.round(dist).astype(int) % course) == 0
        dark = mat.vary(rng, colour, 0.0).astype(np.float64) * 0.85
        if along_rows:
            albedo[:, lines] = mat._rgb(dark)
        else:
            albedo[lines, :] = mat._rgb(dark)
    elif kind == mat.ROOF_MEMBRANE:  # welded seams
        seam = round(rng.uniform(1.0, 2.0) / t)
        axis_rows = rng.random() < 0.5
        idx = np.arange(hh if axis_rows else ww) % seam == 0
        shade = mat._rgb(colour.astype(np.float64) * 0.9)
        if axis_rows:
            albedo[idx, :] = shade
        else:
            albedo[:, idx] = shade
    elif kind == mat.ROOF_TAR:  # patched bitumen
        for _ in range(int(rng.integers(1, 6))):
            ph, pw = int(rng.integers(1, max(2, hh // 2))), int(rng.integers(1, max(2, ww // 2)))
            a, b = int(rng.integers(0, hh - ph + 1)), int(rng.integers(0, ww - pw + 1))
            albedo[a:a + ph, b:b + pw] = mat.vary(rng, colour, 0.25)
    cv.fill(box, BUILDING, albedo, kind, heights, mask)
    if not tile:
        paint_roof_details(cv, rng, box, mask, h, colour)
    yl, yc, ym = yard
    if (~mask).any():
        cv.fill(box, yl, yc, ym, 0.0, ~mask)


def paint_tower(cv: Canvas, rng: np.random.Generator, box: Box, h: float) -> None:
    """A podium (8-15 m) with a tower of height ``h`` on an inset part of it."""
    t = cv.texel
    r0, r1, c0, c1 = box
    hh, ww = _dims(box)
    podium = float(rng.uniform(8.0, 15.0))
    colour = mat.roof(rng, mat.ROOF_GRAVEL)
    cv.fill(box, BUILDING, colour, mat.ROOF_GRAVEL, podium)
    paint_roof_details(cv, rng, box, np.ones((hh, ww), bool), podium, colour)
    ih, iw = round(hh * rng.uniform(0.4, 0.7)), round(ww * rng.uniform(0.4, 0.7))
    if min(ih, iw) < round(8 / t):
        return
    a = r0 + int(rng.integers(1, max(2, hh - ih)))
    b = c0 + int(rng.integers(1, max(2, ww - iw)))
    tb = (a, min(a + ih, r1 - 1), b, min(b + iw, c1 - 1))
    kind = int(rng.choice([mat.ROOF_GRAVEL, mat.ROOF_MEMBRANE, mat.METAL]))
    tc = mat.roof(rng, kind)
    cv.fill(tb, BUILDING, tc, kind, max(h, podium + 10.0))
    th, tw = _dims(tb)
    paint_roof_details(cv, rng, tb, np.ones((th, tw), bool), max(h, podium + 10.0), tc)


def building_height(rng: np.random.Generator, downtown: float, h_min: float, h_max: float) -> float:
    """Roof height (m): log-normal, taller downtown (``downtown`` in [0, 1]), whole floors."""
    median = h_min + (0.2 + 0.8 * downtown) * 0.4 * (h_max - h_min)
    h = float(np.exp(rng.normal(np.log(median), 0.45)))
    floors = max(1, round(h / 3.3))
    return float(np.clip(floors * 3.3 + rng.uniform(0.3, 1.2), h_min, h_max))


def paint_building_block(cv: Canvas, rng: np.random.Generator, box: Box, downtown: float,
                         h_min: float, h_max: float, parked_share: float) -> None:
    """Lots of varied size, each with a building set back from its edges; paved or green yards.

    A few lots are left open instead: a small car park, a pocket park or a paved court.
    """
    t = cv.texel
    paved = rng.random() < 0.7
    yard = (PLAZA, mat.paving(rng), mat.PAVING) if paved else (GRASS, mat.grass(rng), mat.GRASS)
    cv.fill(box, yard[0], yard[1], yard[2])
    lot_max = round(rng.uniform(25, 45 + 25 * downtown) / t)
    for lot in split_lots(rng, box, round(10 / t), lot_max):
        r0, r1, c0, c1 = lot
        u = rng.random()
        big = min(r1 - r0, c1 - c0) > round(18 / t)
        if u < 0.06 and big:
            paint_parking(cv, rng, lot, parked_share)
            continue
        if u < 0.10 and big:
            cv.fill(lot, GRASS, mat.grass(rng), mat.GRASS)
            for _ in range(int(rng.integers(1, 5))):
                paint_tree(cv, rng, rng.uniform(r0, r1), rng.uniform(c0, c1), rng.uniform(2.0, 4.5),
                           rng.uniform(5.0, 14.0))
            continue
        if u < 0.13:
            continue  # an open paved or green court
        set_ = [round(s / t) for s in rng.choice([0, 0, 0, 0, 0.5, 1, 2], size=4)]
        fb = (r0 + set_[0], r1 - set_[1], c0 + set_[2], c1 - set_[3])
        fh, fw = _dims(fb)
        if fh < round(6 / t) or fw < round(6 / t):
            continue
        h = building_height(rng, downtown, h_min, h_max)
        if downtown > 0.5 and rng.random() < 0.2 and min(fh, fw) > round(20 / t):
            paint_tower(cv, rng, fb, min(h_max, h * 1.6))
        else:
            paint_building(cv, rng, fb, h, yard)
    # a few yard trees where there is room
    if yard[0] == GRASS:
        for _ in range(int(rng.poisson(2))):
            r = rng.uniform(box[0], box[1])
            c = rng.uniform(box[2], box[3])
            if cv.label[int(r), int(c)] == GRASS:
                paint_tree(cv, rng, r, c, rng.uniform(2.0, 4.5), rng.uniform(6.0, 14.0))


# --------------------------------------------------------------------------------------------
# Parks, plazas, parking lots, building sites
# --------------------------------------------------------------------------------------------


def _superellipse(h: int, w: int, p: float) -> np.ndarray:
    y = (np.arange(h) + 0.5) / h * 2 - 1
    x = (np.arange(w) + 0.5) / w * 2 - 1
    return (np.abs(y)[:, None] ** p + np.abs(x)[None, :] ** p) <= 1.0


def paint_bench_at(cv: Canvas, rng: np.random.Generator, r: int, c: int, turned: bool,
                   on: tuple[int, ...]) -> bool:
    """A bench with its lower-left texel at (r, c) if the ground there is free (labels ``on``)."""
    s = sprites.bench(rng, cv.texel)
    if turned:
        s = s.turned()
    h, w = s.shape
    box = (r, r + h, c, c + w)
    if not cv.is_free(box, on, margin=1):
        return False
    cv.stamp(s, r, c)
    cv.record("bench", box)
    return True


def paint_park(cv: Canvas, rng: np.random.Generator, box: Box, trees_per_ha: float,
               water_budget: list[int]) -> None:
    """Grass with mowing stripes, paths, maybe a pond, a playground, trees and benches."""
    t = cv.texel
    r0, r1, c0, c1 = box
    hh, ww = _dims(box)
    base = mat.grass(rng).astype(np.float64)
    albedo = np.empty((hh, ww, 3), np.uint8)
    albedo[:] = mat._rgb(base)
    if rng.random() < 0.5:
        period = round(rng.uniform(2.0, 4.0) / t)
        idx = (np.arange(hh) // period) % 2 == 1
        albedo[idx] = mat._rgb(base * rng.uniform(0.9, 0.96))
    cv.fill(box, GRASS, albedo, mat.GRASS)
    # pond
    if water_budget[0] > 0 and min(hh, ww) > round(20 / t):
        ph = min(round(hh * rng.uniform(0.35, 0.7)), hh - 2)
        pw = min(round(ww * rng.uniform(0.35, 0.7)), ww - 2)
        scale = min(1.0, np.sqrt(water_budget[0] / max(1.0, 0.8 * ph * pw)))
        ph, pw = max(4, round(ph * scale)), max(4, round(pw * scale))
        k = round(0.75 / t)
        a = r0 + k + int(rng.integers(1, max(2, hh - ph - 2 * k)))
        b = c0 + k + int(rng.integers(1, max(2, ww - pw - 2 * k)))
        pond = np.pad(_superellipse(ph, pw, rng.uniform(1.6, 3.0)), k)
        shore = ndimage.binary_dilation(pond, iterations=k)
        sbox = (a - k, a + ph + k, b - k, b + pw + k)
        cv.fill(sbox, PLAZA, mat.paving(rng), mat.PAVING, 0.0, shore & ~pond)
        cv.fill(sbox, WATER, mat.water(rng), mat.WATER, 0.0, pond)
        water_budget[0] -= int(pond.sum())
    # paths
    pcol, pmat = (mat.paving(rng), mat.PAVING) if rng.random() < 0.6 else (mat.dirt(rng), mat.DIRT)
    paths = []
    for _ in range(int(rng.integers(1, 4))):
        pw = round(rng.uniform(2.0, 4.0) / t)
        if rng.random() < 0.5 and hh > pw + 2:
            a = r0 + int(rng.integers(0, hh - pw))
            pbox = (a, a + pw, c0, c1)
        elif ww > pw + 2:
            b = c0 + int(rng.integers(0, ww - pw))
            pbox = (r0, r1, b, b + pw)
        else:
            continue
        sub = cv.label[pbox[0]:pbox[1], pbox[2]:pbox[3]]
        cv.fill(pbox, SIDEWALK, pcol, pmat, 0.0, sub == GRASS)
        paths.append(pbox)
    # playground
    if rng.random() < 0.25 and min(hh, ww) > round(30 / t):
        gh, gw = round(rng.uniform(8, 16) / t), round(rng.uniform(8, 16) / t)
        a, b = r0 + int(rng.integers(0, hh - gh)), c0 + int(rng.integers(0, ww - gw))
        sub = cv.label[a:a + gh, b:b + gw]
        cv.fill((a, a + gh, b, b + gw), PLAZA, mat.bright(rng), mat.PAVING, 0.0, sub == GRASS)
    # trees
    n_trees = int(rng.poisson(trees_per_ha * hh * ww * t * t / 1e4))
    for _ in range(n_trees):
        r = rng.uniform(r0, r1)
        c = rng.uniform(c0, c1)
        if cv.label[int(r), int(c)] != GRASS:
            continue
        paint_tree(cv, rng, r, c, rng.uniform(2.0, 6.0), rng.uniform(5.0, 20.0))
    # benches along the paths
    for pbox in paths:
        pr0, pr1, pc0, pc1 = pbox
        along_rows = (pr1 - pr0) > (pc1 - pc0)
        for _ in range(int(rng.integers(0, 4))):
            if along_rows:
                r = int(rng.integers(pr0, max(pr0 + 1, pr1 - round(2 / t))))
                paint_bench_at(cv, rng, r, pc0 + 1, False, (SIDEWALK,))
            else:
                c = int(rng.integers(pc0, max(pc0 + 1, pc1 - round(2 / t))))
                paint_bench_at(cv, rng, pr0 + 1, c, True, (SIDEWALK,))


def paint_plaza(cv: Canvas, rng: np.random.Generator, box: Box, water_budget: list[int]) -> None:
    """Paving (tiles or a two-tone checker), a fountain or pool, planted trees, benches, kiosks."""
    t = cv.texel
    r0, r1, c0, c1 = box
    hh, ww = _dims(box)
    a_col = mat.paving(rng)
    rr = np.arange(r0, r1)[:, None]
    cc = np.arange(c0, c1)[None, :]
    if rng.random() < 0.5:
        tile = max(2, round(rng.uniform(0.5, 1.5) / t))
        joints = (rr % tile == 0) | (cc % tile == 0)
        dark = mat._rgb(a_col.astype(np.float64) * rng.uniform(0.8, 0.92))
        albedo = np.where(joints[..., None], dark, a_col).astype(np.uint8)
    else:
        big = max(4, round(rng.uniform(2.0, 5.0) / t))
        b_col = mat.paving(rng)
        checker = ((rr // big) + (cc // big)) % 2 == 1
        albedo = np.where(checker[..., None], b_col, a_col).astype(np.uint8)
    cv.fill(box, PLAZA, albedo, mat.PAVING)
    cr, ccen = r0 + hh / 2 + rng.uniform(-0.2, 0.2) * hh, c0 + ww / 2 + rng.uniform(-0.2, 0.2) * ww
    # fountain or reflecting pool
    if rng.random() < 0.6 and min(hh, ww) > round(16 / t):
        if water_budget[0] > 0 and rng.random() < 0.4:
            ph, pw = round(hh * rng.uniform(0.15, 0.35)), round(ww * rng.uniform(0.15, 0.35))
            pool = np.ones((ph, pw), bool)
        else:
            pool, _ = disc_mask(rng.uniform(2.0, min(7.0, 0.15 * min(hh, ww) * t)) / t)
            ph, pw = pool.shape
        k = round(0.5 / t)
        pool = np.pad(pool, k)
        rim = ndimage.binary_dilation(pool, iterations=k) & ~pool
        a, b = round(cr - ph / 2) - k, round(ccen - pw / 2) - k
        pbox = (a, a + ph + 2 * k, b, b + pw + 2 * k)
        cv.fill(pbox, PLAZA, mat.paving(rng), mat.PAVING, 0.4, rim)
        colour = mat.pool_water(rng) if rng.random() < 0.5 else mat.water(rng)
        cv.fill(pbox, WATER, colour, mat.WATER, 0.0, pool)
        water_budget[0] -= int(pool.sum())
    # planted trees on a grid
    if rng.random() < 0.6:
        step = rng.uniform(8.0, 14.0) / t
        rad = rng.uniform(2.0, 3.5)
        margin = rad / t + 1
        for r in np.arange(r0 + margin, r1 - margin, step):
            for c in np.arange(c0 + margin, c1 - margin, step):
                if cv.label[int(r), int(c)] == PLAZA and rng.random() < 0.7:
                    paint_tree(cv, rng, r, c, rad * rng.uniform(0.85, 1.15), rng.uniform(6.0, 12.0))
    # benches and kiosks
    for _ in range(int(rng.poisson(hh * ww * t * t / 400.0))):
        r, c = int(rng.integers(r0, r1)), int(rng.integers(c0, c1))
        paint_bench_at(cv, rng, r, c, rng.random() < 0.5, (PLAZA,))
    for _ in range(int(rng.integers(0, 3))):
        s = sprites.kiosk(rng, t)
        r, c = int(rng.integers(r0, max(r0 + 1, r1 - s.shape[0]))), int(
            rng.integers(c0, max(c0 + 1, c1 - s.shape[1])))
        kbox = (r, r + s.shape[0], c, c + s.shape[1])
        if cv.is_free(kbox, (PLAZA,), margin=2):
            cv.stamp(s, r, c)
            cv.record("kiosk", kbox)


def paint_parking(cv: Canvas, rng: np.random.Generator, box: Box, occupancy: float) -> None:
    """An asphalt lot with rows of painted bays on both sides of each aisle; cars in some bays."""
    t = cv.texel
    r0, r1, c0, c1 = box
    hh, ww = _dims(box)
    cv.fill(box, PLAZA, mat.asphalt(rng), mat.ASPHALT)
    edge = round(rng.uniform(1.0, 2.5) / t)
    if rng.random() < 0.5:  # a planted edge
        ring = np.ones((hh, ww), bool)
        ring[edge:hh - edge, edge:ww - edge] = False
        cv.fill(box, GRASS, mat.grass(rng), mat.GRASS, 0.0, ring)
    inner = (r0 + edge, r1 - edge, c0 + edge, c1 - edge)
    ih, iw = _dims(inner)
    aisles_along_rows = ih >= iw  # aisles run along the long side, bays across it
    across = iw if aisles_along_rows else ih
    depth, aisle, bay_w = round(5.0 / t), round(6.5 / t), round(2.5 / t)
    line = max(1, round(0.12 / t))
    paint = mat.grey(rng, 180, 230, 4) if rng.random() < 0.7 else mat.vary(rng, [215, 185, 70], 0.1)
    along0, along1 = (inner[0], inner[1]) if aisles_along_rows else (inner[2], inner[3])
    side0 = inner[2] if aisles_along_rows else inner[0]
    # the cross-section: [bays][aisle][bays] [bays][aisle][bays] ...
    rows_at = []
    b = side0
    while b + 2 * depth + aisle <= side0 + across:
        rows_at += [(b, +1), (b + depth + aisle, -1)]
        b += 2 * depth + aisle
    for bstart, _facing in rows_at:
        for a in range(along0, along1 - bay_w + 1, bay_w):
            if aisles_along_rows:
                lbox = (a, a + line, bstart, bstart + depth)
                bay = (a, a + bay_w, bstart, bstart + depth)
            else:
                lbox = (bstart, bstart + depth, a, a + line)
                bay = (bstart, bstart + depth, a, a + bay_w)
            cv.fill(lbox, PLAZA, paint, mat.MARKING)
            if rng.random() < occupancy:
                s = sprites.random_vehicle(rng, t)
                if s.shape[0] > depth or s.shape[1] > bay_w - 2 * line:
                    continue
                if aisles_along_rows:
                    s = s.turned()
                if rng.random() < 0.5:
                    s = s.flipped(1 if aisles_along_rows else 0)
                sh, sw = s.shape
                rr = bay[0] + (bay[1] - bay[0] - sh) // 2 + int(rng.integers(-1, 2))
                cc = bay[2] + (bay[3] - bay[2] - sw) // 2 + int(rng.integers(-1, 2))
                vbox = (rr, rr + sh, cc, cc + sw)
                if cv.is_free(vbox, (PLAZA,)):
                    cv.stamp(s, rr, cc)
                    cv.record("parked_vehicle", vbox)


def paint_construction(cv: Canvas, rng: np.random.Generator, box: Box, stale: bool = False) -> None:
    """A fenced building site: earth, containers, material heaps, maybe a rising frame and a crane."""
    t = cv.texel
    r0, c0 = box[0], box[2]
    hh, ww = _dims(box)
    earth = mat.dirt(rng)
    cv.fill(box, CONSTRUCTION, earth, mat.DIRT, stale=stale)
    fence = np.zeros((hh, ww), bool)
    fence[0] = fence[-1] = True
    fence[:, 0] = fence[:, -1] = True
    cv.fill(box, CONSTRUCTION, mat.bright(rng), mat.PAINT, 2.0, fence, stale=stale)
    area = hh * ww * t * t
    if area > 600 and rng.random() < 0.6:  # a rising frame: columns and slabs
        fh, fw = round(hh * rng.uniform(0.35, 0.65)), round(ww * rng.uniform(0.35, 0.65))
        a, b = r0 + int(rng.integers(2, max(3, hh - fh - 1))), c0 + int(rng.integers(2, max(3, ww - fw - 1)))
        top = float(rng.uniform(4.0, 25.0))
        frame = np.full((fh, fw), top, np.float32)
        grid = round(rng.uniform(5.0, 7.0) / t)
        open_ = (np.arange(fh)[:, None] % grid > 1) & (np.arange(fw)[None, :] % grid > 1)
        frame[open_] = top - 3.2 if top > 4 else 0.0
        cv.fill((a, a + fh, b, b + fw), CONSTRUCTION, mat.grey(rng, 110, 180), mat.CONCRETE,
                frame, stale=stale)
        if rng.random() < 0.5:  # crane mast
            m = round(2.0 / t)
            cv.fill((a - m - 1, a - 1, b, b + m), CONSTRUCTION, mat.vary(rng, [220, 180, 40], 0.1),
                    mat.PAINT, float(rng.uniform(30.0, 50.0)), stale=stale)
    for _ in range(int(rng.integers(1, 2 + int(area // 300)))):
        s = sprites.container(rng, t)
        if rng.random() < 0.5:
            s = s.turned()
        sh, sw = s.shape
        if sh >= hh - 2 or sw >= ww - 2:
            continue
        a, b = r0 + int(rng.integers(1, hh - sh - 1)), c0 + int(rng.integers(1, ww - sw - 1))
        if (cv.height[a:a + sh, b:b + sw] == 0).all():
            cv.stamp(s, a, b, stale=stale)
    for _ in range(int(rng.integers(0, 4))):  # heaps of sand or gravel
        heap, d = disc_mask(rng.uniform(1.0, 3.0) / t)
        sh = heap.shape[0]
        if sh >= min(hh, ww) - 2:
            continue
        a, b = r0 + int(rng.integers(1, hh - sh - 1)), c0 + int(rng.integers(1, ww - sh - 1))
        if (cv.height[a:a + sh, b:b + sh] == 0).all():
            hts = (rng.uniform(0.8, 2.0) * (1.0 - np.clip(d, 0, 1))).astype(np.float32)
            cv.fill((a, a + sh, b, b + sh), CONSTRUCTION, mat.dirt(rng), mat.DIRT, hts, heap,
                    stale=stale)
