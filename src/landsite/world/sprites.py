"""Small objects of the city as sprites: vehicles, people, street furniture, kiosks, containers.

Each builder returns a :class:`~landsite.world.canvas.Sprite` whose rows run along the object's
length (northward); turn it with ``Sprite.turned()`` for east-west objects. Sizes are in texels of
``texel`` metres; heights in metres above ground. Colours come from ``landsite.world.materials``.
"""

from __future__ import annotations

import numpy as np

from landsite.labels import label_id
from landsite.world import materials as mat
from landsite.world.canvas import Sprite, disc_mask

VEHICLE = label_id("vehicle")
PERSON = label_id("person")
FURNITURE = label_id("street_furniture")
CONSTRUCTION = label_id("construction")


def _n(metres: float, texel: float) -> int:
    return max(1, round(metres / texel))


def vehicle(length_m: float, width_m: float, height_m: float, paint, glass, texel: float,
            van: bool = False) -> Sprite:
    """A car or van seen from above: rounded corners, hood and trunk lower than the cabin.

    Parameters
    ----------
    length_m, width_m : float
        Footprint (m); rows run along the length, the front at the high-row end.
    height_m : float
        Roof height (m); the hood and trunk are lower (cars) or the roof runs almost to the
        front (vans).
    paint, glass : (3,) uint8
        Body and window colours.
    """
    nl, nw = _n(length_m, texel), _n(width_m, texel)
    mask = np.ones((nl, nw), bool)
    cut = max(1, round(0.25 / texel))
    for k in range(cut):  # rounded corners
        mask[k, : cut - k] = mask[k, nw - cut + k:] = False
        mask[nl - 1 - k, : cut - k] = mask[nl - 1 - k, nw - cut + k:] = False
    u = (np.arange(nl) + 0.5) / nl  # 0 at the rear, 1 at the front
    if van:
        prof = np.where(u > 0.82, 0.6, 1.0) * height_m
        cabin = (u > 0.68) & (u < 0.82)
    else:
        prof = np.where((u > 0.22) & (u < 0.72), 1.0, 0.66) * height_m
        cabin = ((u > 0.16) & (u < 0.24)) | ((u > 0.70) & (u < 0.80))  # rear window, windscreen
    height = np.repeat(prof.astype(np.float32)[:, None], nw, axis=1)
    albedo = np.empty((nl, nw, 3), np.uint8)
    albedo[:] = paint
    side = max(1, round(0.15 / texel))
    albedo[cabin, side: nw - side] = glass
    return Sprite(mask, np.where(mask, height, 0).astype(np.float32), VEHICLE, albedo, mat.PAINT)


def random_vehicle(rng: np.random.Generator, texel: float) -> Sprite:
    """A random car (90 %) or van (10 %) with random paint."""
    van = rng.random() < 0.1
    if van:
        length, width, height = rng.uniform(5.0, 6.0), rng.uniform(1.9, 2.1), rng.uniform(2.0, 2.4)
    else:
        length, width, height = rng.uniform(3.8, 5.0), rng.uniform(1.7, 1.9), rng.uniform(1.4, 1.6)
    glass = mat.grey(rng, 25, 70, 6)
    return vehicle(length, width, height, mat.vehicle_paint(rng), glass, texel, van)


def person(height_m: float, clothes, hair, texel: float) -> Sprite:
    """A pedestrian about 0.5 m across: shoulders in ``clothes`` colour, head at ``height_m``."""
    n = _n(0.5, texel)
    if n >= 3:
        mask, d = disc_mask((n - 1) / 2.0 + 0.5)
        n = mask.shape[0]
    else:  # too few texels for a disc: a square with the head in one texel
        mask = np.ones((n, n), bool)
        d = np.ones((n, n), np.float32)
        d[n // 2, n // 2] = 0.0
    height = np.where(d < 0.45, height_m, 0.85 * height_m).astype(np.float32)
    albedo = np.empty((n, n, 3), np.uint8)
    albedo[:] = clothes
    albedo[d < 0.45] = hair
    return Sprite(mask, np.where(mask, height, 0).astype(np.float32), PERSON, albedo, mat.CLOTH)


def person_colours(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random (clothes, hair or hat) colours of a pedestrian."""
    clothes = mat.cloth(rng)
    hair = mat.grey(rng, 15, 90, 15) if rng.random() < 0.85 else mat.cloth(rng)
    return clothes, hair


def box(length_m: float, width_m: float, height_m: float, label: int, colour, material: int,
        texel: float, rim=None, rim_m: float = 0.0) -> Sprite:
    """A flat-topped box, with an optional rim of colour ``rim`` and width ``rim_m`` (m)."""
    nl, nw = _n(length_m, texel), _n(width_m, texel)
    albedo = np.empty((nl, nw, 3), np.uint8)
    albedo[:] = rim if rim is not None else colour
    k = round(rim_m / texel) if rim is not None else 0
    if rim is not None and nl > 2 * k and nw > 2 * k:
        albedo[k: nl - k, k: nw - k] = colour
    height = np.full((nl, nw), height_m, np.float32)
    return Sprite(np.ones((nl, nw), bool), height, label, albedo, material)


def phone_booth(rng: np.random.Generator, texel: float) -> Sprite:
    """A phone booth, about 1 x 1 x 2.5 m, roof of a random colour with a lighter or darker rim."""
    u = rng.random()
    if u < 0.35:
        top = mat.vary(rng, [175, 35, 35], 0.15)  # red
    elif u < 0.75:
        top = mat.grey(rng, 60, 190, 6)
    else:
        top = mat.vary(rng, [50, 70, 110], 0.2)
    rim = mat.vary(rng, top, 0.25)
    size = rng.uniform(0.95, 1.1)
    return box(size, size, rng.uniform(2.35, 2.6), FURNITURE, top, mat.METAL, texel, rim, 0.25)


def bench(rng: np.random.Generator, texel: float) -> Sprite:
    """A bench about 1.8 x 0.6 m: seat at 0.45 m and a backrest at 0.85 m along one long edge."""
    wood = mat.vary(rng, [120, 85, 55], 0.25) if rng.random() < 0.6 else mat.grey(rng, 50, 140)
    s = box(rng.uniform(1.6, 2.0), 0.6, 0.45, FURNITURE, wood, mat.WOOD, texel)
    s.height[:, -1] = 0.85
    s.albedo[:, -1] = mat.vary(rng, wood, 0.15)
    return s


def bin_(rng: np.random.Generator, texel: float) -> Sprite:
    """A litter bin, about 0.6 m across and 1.0 m tall."""
    colour = mat.vary(rng, [40, 90, 50], 0.3) if rng.random() < 0.4 else mat.grey(rng, 30, 140)
    return box(0.6, 0.6, rng.uniform(0.9, 1.1), FURNITURE, colour, mat.METAL, texel)


def lamp_post(rng: np.random.Generator, texel: float) -> Sprite:
    """A lamp post: a thin pole 0.25-0.5 m wide and 6-8 m tall."""
    w = rng.uniform(0.25, 0.5)
    return box(w, w, rng.uniform(6.0, 8.0), FURNITURE, mat.grey(rng, 40, 150), mat.METAL, texel)


def kiosk(rng: np.random.Generator, texel: float, length_m: float | None = None,
          width_m: float | None = None) -> Sprite:
    """A kiosk or market stall (2-3 m, 2.3-2.8 m tall) with a striped or plain awning."""
    length = length_m if length_m is not None else rng.uniform(2.0, 3.0)
    width = width_m if width_m is not None else rng.uniform(2.0, 3.0)
    a, b = mat.bright(rng), (mat.bright(rng) if rng.random() < 0.5 else mat.grey(rng, 150, 230))
    s = box(length, width, rng.uniform(2.3, 2.8), FURNITURE, a, mat.CLOTH, texel)
    if rng.random() < 0.6:
        period = max(2, round(0.5 / texel))
        stripes = (np.arange(s.shape[1]) // period) % 2 == 1
        s.albedo[:, stripes] = b
    s.height[:, : max(1, s.shape[1] // 5)] -= 0.3  # sloping awning
    return s


def container(rng: np.random.Generator, texel: float) -> Sprite:
    """A shipping or site container (6 x 2.4 x 2.6 m) with corrugated roof lines."""
    colour = mat.bright(rng)
    s = box(rng.choice([6.0, 3.0]), 2.4, 2.6, CONSTRUCTION, colour, mat.PAINT, texel)
    period = max(2, round(0.3 / texel))
    s.albedo[np.arange(s.shape[0]) % period == 0] = mat.vary(rng, colour, 0.15)
    return s
