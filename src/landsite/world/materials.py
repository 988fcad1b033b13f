"""Materials of the procedural city: colour palettes, value noise, and the texture pass.

Painting gives every texel a flat base colour (chosen per object and per block from the palettes
below) and a material id. :func:`apply_texture` then modulates the colours with multi-scale value
noise, grain and stains whose strength depends on the material. The palettes overlap on purpose:
grey roofs, roads, sidewalks and plazas share greys, vehicle paint is often road grey, dark water
looks like wet asphalt, dry grass like dirt. Colour alone must not give the class away.

Colours are albedo (before lighting), uint8 RGB.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Material ids (uint8), one per surface kind; 0 is "none" (never left after painting).
NONE, ASPHALT, CONCRETE, PAVING, MARKING, ROOF_GRAVEL, ROOF_TAR, ROOF_MEMBRANE, ROOF_TILE = range(9)
ROOF_GREEN, METAL, GRASS, FOLIAGE, WATER, DIRT, PAINT, GLASS, CLOTH, WOOD, SOLAR = range(9, 20)
NUM_MATERIALS = 20


@dataclass(frozen=True)
class Texture:
    """Texture strength of one material (relative colour modulation)."""

    low: float    # large-scale mottling (~8 m), relative amplitude
    mid: float    # medium-scale mottling (~1.5 m)
    grain: float  # per-texel grain
    stain: float  # darkening of stains (oil, water, tar) where the stain noise is high
    hue: float    # green/yellow-brown shift of vegetation and dirt


_TEXTURE = {
    NONE: Texture(0, 0, 0, 0, 0),
    ASPHALT: Texture(0.10, 0.07, 0.07, 0.30, 0.0),
    CONCRETE: Texture(0.08, 0.06, 0.05, 0.22, 0.0),
    PAVING: Texture(0.07, 0.06, 0.05, 0.18, 0.0),
    MARKING: Texture(0.08, 0.10, 0.06, 0.30, 0.0),
    ROOF_GRAVEL: Texture(0.10, 0.08, 0.10, 0.25, 0.0),
    ROOF_TAR: Texture(0.12, 0.08, 0.05, 0.30, 0.0),
    ROOF_MEMBRANE: Texture(0.08, 0.05, 0.03, 0.30, 0.0),
    ROOF_TILE: Texture(0.08, 0.06, 0.06, 0.20, 0.0),
    ROOF_GREEN: Texture(0.15, 0.12, 0.08, 0.10, 0.25),
    METAL: Texture(0.05, 0.04, 0.03, 0.20, 0.0),
    GRASS: Texture(0.14, 0.10, 0.08, 0.12, 0.35),
    FOLIAGE: Texture(0.12, 0.14, 0.12, 0.10, 0.20),
    WATER: Texture(0.08, 0.05, 0.02, 0.05, 0.10),
    DIRT: Texture(0.14, 0.10, 0.10, 0.20, 0.10),
    PAINT: Texture(0.03, 0.02, 0.03, 0.10, 0.0),
    GLASS: Texture(0.04, 0.03, 0.04, 0.0, 0.0),
    CLOTH: Texture(0.03, 0.05, 0.06, 0.0, 0.0),
    WOOD: Texture(0.06, 0.06, 0.06, 0.15, 0.0),
    SOLAR: Texture(0.03, 0.02, 0.03, 0.05, 0.0),
}
_TEX = np.array([[_TEXTURE[m].low, _TEXTURE[m].mid, _TEXTURE[m].grain, _TEXTURE[m].stain,
                  _TEXTURE[m].hue] for m in range(NUM_MATERIALS)], dtype=np.float32)


# --------------------------------------------------------------------------------------------
# Palettes: each returns one base colour (3,) uint8 drawn from rng
# --------------------------------------------------------------------------------------------


def _rgb(values) -> np.ndarray:
    return np.clip(np.round(np.asarray(values, dtype=np.float64)), 0, 255).astype(np.uint8)


def grey(rng: np.random.Generator, lo: float, hi: float, tint: float = 6.0) -> np.ndarray:
    """A grey of level U(lo, hi) with a small random warm/cool tint (+-tint per channel)."""
    g = rng.uniform(lo, hi)
    return _rgb(g + rng.uniform(-tint, tint, 3))


def asphalt(rng: np.random.Generator) -> np.ndarray:
    """Road and parking-lot asphalt: dark to mid grey (old asphalt is lighter)."""
    return grey(rng, 55, 125, 5)


def concrete(rng: np.random.Generator) -> np.ndarray:
    """Sidewalk slabs: mid to light grey, sometimes beige or reddish."""
    c = grey(rng, 95, 185, 6).astype(np.float64)
    if rng.random() < 0.3:
        c += rng.choice([[14, 8, -6], [16, 2, -4], [-4, 0, 6]])
    return _rgb(c)


def paving(rng: np.random.Generator) -> np.ndarray:
    """Plaza stone and tiles: greys, beiges, reddish brick."""
    u = rng.random()
    if u < 0.55:
        return grey(rng, 85, 195, 7)
    if u < 0.8:
        g = rng.uniform(120, 190)
        return _rgb([g + 14, g + 6, g - 10])
    g = rng.uniform(90, 140)
    return _rgb([g + 35, g - 5, g - 20])


def roof(rng: np.random.Generator, kind: int) -> np.ndarray:
    """Roof base colour by roof material (ROOF_* ids)."""
    if kind == ROOF_GRAVEL:
        return grey(rng, 80, 175, 7)
    if kind == ROOF_TAR:
        return grey(rng, 45, 95, 4)
    if kind == ROOF_MEMBRANE:
        return grey(rng, 150, 225, 5)
    if kind == ROOF_TILE:
        u = rng.random()
        if u < 0.5:  # terracotta
            return _rgb([rng.uniform(130, 175), rng.uniform(65, 95), rng.uniform(45, 70)])
        if u < 0.8:  # slate / dark grey tiles
            return grey(rng, 60, 110, 6)
        return _rgb([rng.uniform(90, 120), rng.uniform(70, 90), rng.uniform(60, 75)])  # brown
    if kind == ROOF_GREEN:
        return _rgb([rng.uniform(70, 115), rng.uniform(95, 140), rng.uniform(45, 75)])
    if kind == METAL:
        return grey(rng, 110, 200, 8)
    if kind == SOLAR:
        return _rgb([rng.uniform(35, 55), rng.uniform(45, 65), rng.uniform(65, 95)])
    raise ValueError(f"not a roof material: {kind}")


def vehicle_paint(rng: np.random.Generator) -> np.ndarray:
    """Car paint: mostly greys, black, white and silver (like the road), some colours."""
    u = rng.random()
    if u < 0.65:
        return grey(rng, 25, 225, 5)
    colours = [[150, 30, 30], [40, 60, 120], [30, 80, 50], [190, 170, 130], [110, 40, 40],
               [70, 90, 110], [200, 120, 40], [60, 60, 80]]
    base = np.asarray(colours[int(rng.integers(len(colours)))], dtype=np.float64)
    return _rgb(base * rng.uniform(0.7, 1.2) + rng.uniform(-10, 10, 3))


def grass(rng: np.random.Generator) -> np.ndarray:
    """Lawn: greens, some dry yellow-brown."""
    if rng.random() < 0.2:
        return _rgb([rng.uniform(115, 150), rng.uniform(115, 140), rng.uniform(60, 85)])
    return _rgb([rng.uniform(65, 115), rng.uniform(100, 150), rng.uniform(40, 75)])


def foliage(rng: np.random.Generator) -> np.ndarray:
    """Tree canopy: darker greens, some yellow or red autumn trees."""
    u = rng.random()
    if u < 0.85:
        return _rgb([rng.uniform(40, 95), rng.uniform(65, 125), rng.uniform(30, 70)])
    if u < 0.93:
        return _rgb([rng.uniform(120, 160), rng.uniform(110, 140), rng.uniform(40, 60)])
    return _rgb([rng.uniform(120, 150), rng.uniform(60, 85), rng.uniform(40, 55)])


def water(rng: np.random.Generator) -> np.ndarray:
    """Ponds: dark blue-grey, murky green or brown, close to wet asphalt."""
    u = rng.random()
    if u < 0.5:
        return _rgb([rng.uniform(35, 70), rng.uniform(55, 90), rng.uniform(65, 100)])
    if u < 0.8:
        return _rgb([rng.uniform(45, 75), rng.uniform(70, 95), rng.uniform(55, 75)])
    return _rgb([rng.uniform(60, 85), rng.uniform(65, 85), rng.uniform(55, 70)])


def pool_water(rng: np.random.Generator) -> np.ndarray:
    """Fountains and pools: light blue-green."""
    return _rgb([rng.uniform(60, 110), rng.uniform(120, 160), rng.uniform(140, 180)])


def dirt(rng: np.random.Generator) -> np.ndarray:
    """Bare earth and gravel of construction sites."""
    if rng.random() < 0.3:
        return grey(rng, 100, 150, 5)
    return _rgb([rng.uniform(115, 160), rng.uniform(95, 130), rng.uniform(65, 100)])


def cloth(rng: np.random.Generator) -> np.ndarray:
    """Clothes and hair seen from above: mostly dark, some bright."""
    if rng.random() < 0.6:
        return grey(rng, 20, 110, 12)
    return _rgb(rng.uniform(30, 220, 3))


def bright(rng: np.random.Generator) -> np.ndarray:
    """Painted objects: awnings, containers, play equipment, fences."""
    colours = [[200, 60, 40], [230, 150, 30], [40, 90, 160], [40, 130, 70], [210, 200, 190],
               [170, 40, 40], [90, 90, 95], [220, 190, 60]]
    base = np.asarray(colours[int(rng.integers(len(colours)))], dtype=np.float64)
    return _rgb(base * rng.uniform(0.75, 1.1) + rng.uniform(-12, 12, 3))


def vary(rng: np.random.Generator, colour, amount: float) -> np.ndarray:
    """``colour`` with each channel scaled by a common factor 1 +- amount and jittered."""
    c = np.asarray(colour, dtype=np.float64)
    return _rgb(c * rng.uniform(1 - amount, 1 + amount) + rng.uniform(-3, 3, 3))


# --------------------------------------------------------------------------------------------
# Value noise and the texture pass
# --------------------------------------------------------------------------------------------


class ValueNoise:
    """Smooth value noise over a (rows, cols) raster, evaluated one band of rows at a time.

    A coarse lattice of uniform values in [-1, 1], one node every ``scale`` texels, is
    interpolated with smoothstep weights; octaves at halving scales add detail.

    Parameters
    ----------
    rng : numpy.random.Generator
    shape : (rows, cols)
    scale : float
        Lattice spacing of the first octave, texels (> 1).
    octaves : int
        Number of octaves (amplitudes 1, 1/2, 1/4 ...; the sum is normalised to about [-1, 1]).
    """

    def __init__(self, rng: np.random.Generator, shape: tuple[int, int], scale: float,
                 octaves: int = 1) -> None:
        self.shape = shape
        self._octaves = []
        total = 0.0
        for k in range(octaves):
            s = max(scale / 2**k, 1.5)
            nr = int(np.ceil(shape[0] / s)) + 2
            nc = int(np.ceil(shape[1] / s)) + 2
            lattice = rng.uniform(-1.0, 1.0, (nr, nc)).astype(np.float32)
            amp = 0.5**k
            total += amp
            c = np.arange(shape[1]) / s
            c0 = np.floor(c).astype(np.int64)
            wc = _smooth(c - c0).astype(np.float32)
            self._octaves.append((s, lattice, amp, c0, wc))
        self._norm = np.float32(1.0 / total)

    def rows(self, r0: int, r1: int) -> np.ndarray:
        """Noise of rows r0..r1-1: (r1 - r0, cols) float32, about [-1, 1]."""
        out = np.zeros((r1 - r0, self.shape[1]), np.float32)
        for s, lattice, amp, c0, wc in self._octaves:
            r = np.arange(r0, r1) / s
            i0 = np.floor(r).astype(np.int64)
            wr = _smooth(r - i0).astype(np.float32)[:, None]
            band = lattice[i0] * (1 - wr) + lattice[i0 + 1] * wr  # (n, nc)
            out += amp * (band[:, c0] * (1 - wc) + band[:, c0 + 1] * wc)
        out *= self._norm
        return out


def _smooth(t: np.ndarray) -> np.ndarray:
    return t * t * (3.0 - 2.0 * t)


def apply_texture(albedo: np.ndarray, material: np.ndarray, rng: np.random.Generator,
                  texel: float, band: int = 256) -> None:
    """Modulate ``albedo`` in place by material-dependent noise, grain and stains.

    Parameters
    ----------
    albedo : (rows, cols, 3) uint8
        Base colours; overwritten with the textured colours.
    material : (rows, cols) uint8
        Material id per texel (module constants).
    rng : numpy.random.Generator
        Source of the noise lattices and the grain.
    texel : float
        Texel edge (m): noise scales are set in metres.
    band : int
        Rows processed at a time (bounds the temporary memory).
    """
    shape = material.shape
    low = ValueNoise(rng, shape, 8.0 / texel, octaves=2)
    mid = ValueNoise(rng, shape, 1.5 / texel, octaves=2)
    stain = ValueNoise(rng, shape, 3.0 / texel, octaves=3)
    hue = ValueNoise(rng, shape, 12.0 / texel, octaves=2)
    shift = np.array([1.0, 0.35, -0.6], np.float32)  # green -> yellow-brown
    for r0 in range(0, shape[0], band):
        r1 = min(r0 + band, shape[0])
        tex = _TEX[material[r0:r1]]  # (n, cols, 5)
        g = rng.standard_normal((r1 - r0, shape[1]), dtype=np.float32)
        f = 1.0 + tex[..., 0] * low.rows(r0, r1) + tex[..., 1] * mid.rows(r0, r1) + tex[..., 2] * g
        s = np.clip((stain.rows(r0, r1) - 0.35) * 3.0, 0.0, 1.0)
        f *= 1.0 - tex[..., 3] * s
        h = (tex[..., 4] * hue.rows(r0, r1) * 40.0)[..., None] * shift
        out = albedo[r0:r1].astype(np.float32) * f[..., None] + h
        np.clip(out, 0, 255, out=out)
        albedo[r0:r1] = (out + 0.5).astype(np.uint8)
