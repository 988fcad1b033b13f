"""The drawing surface of city generation: truth layers plus the operator's label layer.

A :class:`Canvas` holds the layers being painted (height, label, albedo, material) and ``prior``,
the label an operator's map would show: it follows every non-transient label painted, but not
vehicles, street furniture and people (the map keeps the surface beneath them) and not the
staleness changes (painted with ``stale=True``). All geometry is in texels, (row, col) with row 0
at the south edge; boxes are half-open ``(r0, r1, c0, c1)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from landsite.labels import TRANSIENT

#: Kinds of recorded small objects (``Canvas.objects`` / ``City.objects`` first column).
OBJECT_KINDS: tuple[str, ...] = ("phone_booth", "bench", "bin", "lamp_post", "kiosk",
                                 "parked_vehicle", "tree")
OBJECT_KIND: dict[str, int] = {name: k for k, name in enumerate(OBJECT_KINDS)}

#: Kinds of staleness changes (``City.changes`` first column).
CHANGE_KINDS: tuple[str, ...] = ("kiosk", "sidewalk_works", "construction", "market", "pavilion")
CHANGE_KIND: dict[str, int] = {name: k for k, name in enumerate(CHANGE_KINDS)}


@dataclass
class Sprite:
    """A small object ready to stamp: footprint mask, heights, one label, colours.

    ``mask`` (h, w) bool, ``height`` (h, w) float32 metres above ground, ``albedo`` (h, w, 3) uint8,
    ``material`` a material id. Rows of the sprite run along grid rows (northward).
    """

    mask: np.ndarray
    height: np.ndarray
    label: int
    albedo: np.ndarray
    material: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.mask.shape

    def turned(self) -> Sprite:
        """The sprite rotated a quarter turn (rows <-> cols)."""
        return Sprite(self.mask.T, self.height.T, self.label, self.albedo.transpose(1, 0, 2),
                      self.material)

    def flipped(self, axis: int) -> Sprite:
        """The sprite mirrored along ``axis`` (0: rows, 1: cols)."""
        sl = (slice(None, None, -1), slice(None)) if axis == 0 else (slice(None), slice(None, None, -1))
        return Sprite(self.mask[sl], self.height[sl], self.label, self.albedo[sl], self.material)


@dataclass
class Canvas:
    """Layers under construction; see the module docstring."""

    rows: int
    cols: int
    texel: float
    height: np.ndarray = field(init=False)
    label: np.ndarray = field(init=False)
    prior: np.ndarray = field(init=False)
    albedo: np.ndarray = field(init=False)
    material: np.ndarray = field(init=False)
    objects: list[tuple[int, int, int, int, int]] = field(default_factory=list)
    changes: list[tuple[int, int, int, int, int]] = field(default_factory=list)

    def __post_init__(self) -> None:
        shape = (self.rows, self.cols)
        self.height = np.zeros(shape, np.float32)
        self.label = np.zeros(shape, np.uint8)
        self.prior = np.zeros(shape, np.uint8)
        self.albedo = np.zeros((*shape, 3), np.uint8)
        self.material = np.zeros(shape, np.uint8)

    # -- geometry ---------------------------------------------------------------------------

    def tex(self, metres: float) -> int:
        """A length in metres as a whole number of texels (at least 1)."""
        return max(1, round(metres / self.texel))

    def clip(self, r0: int, r1: int, c0: int, c1: int) -> tuple[int, int, int, int] | None:
        """The box clipped to the canvas, or None if nothing is left."""
        r0, r1 = max(int(r0), 0), min(int(r1), self.rows)
        c0, c1 = max(int(c0), 0), min(int(c1), self.cols)
        if r0 >= r1 or c0 >= c1:
            return None
        return r0, r1, c0, c1

    def _windows(self, box) -> tuple[tuple[slice, slice], tuple[slice, slice]] | None:
        """(slices into the unclipped box, slices into the canvas) of ``box`` clipped, or None."""
        r0, r1, c0, c1 = (int(v) for v in box)
        cb = self.clip(r0, r1, c0, c1)
        if cb is None:
            return None
        a0, a1, b0, b1 = cb
        return (slice(a0 - r0, a1 - r0), slice(b0 - c0, b1 - c0)), (slice(a0, a1), slice(b0, b1))

    # -- painting ---------------------------------------------------------------------------

    def fill(self, box, label: int, colour, material: int, height=0.0, mask=None,
             stale: bool = False) -> None:
        """Paint a box (optionally only where ``mask``), clipped to the canvas.

        ``colour`` is (3,) or (h, w, 3) for the unclipped box, ``height`` a scalar or (h, w)
        array (m), ``mask`` None or (h, w) bool. ``stale=True`` leaves the prior label alone.
        """
        windows = self._windows(box)
        if windows is None:
            return
        sub, win = windows
        colour = np.asarray(colour)
        height = np.asarray(height, dtype=np.float32)
        if colour.ndim == 3:
            colour = colour[sub]
        if height.ndim == 2:
            height = height[sub]
        update_prior = not stale and not TRANSIENT[label]
        if mask is None:
            self.label[win] = label
            self.albedo[win] = colour
            self.material[win] = material
            self.height[win] = height
            if update_prior:
                self.prior[win] = label
            return
        m = np.asarray(mask, dtype=bool)[sub]
        self.label[win][m] = label
        self.albedo[win][m] = colour[m] if colour.ndim == 3 else colour
        self.material[win][m] = material
        self.height[win][m] = height[m] if height.ndim == 2 else height
        if update_prior:
            self.prior[win][m] = label

    def raise_max(self, box, label: int, colour, material: int, height: np.ndarray, mask) -> None:
        """Paint where ``mask`` and ``height`` exceeds what is there (canopies over lower things)."""
        windows = self._windows(box)
        if windows is None:
            return
        sub, win = windows
        h = np.asarray(height, dtype=np.float32)[sub]
        m = np.asarray(mask, dtype=bool)[sub] & (h > self.height[win])
        colour = np.asarray(colour)
        self.label[win][m] = label
        self.albedo[win][m] = colour[sub][m] if colour.ndim == 3 else colour
        self.material[win][m] = material
        self.height[win][m] = h[m]
        if not TRANSIENT[label]:
            self.prior[win][m] = label

    def stamp(self, sprite: Sprite, r0: int, c0: int, stale: bool = False) -> None:
        """Paint ``sprite`` with its lower-left texel at (r0, c0)."""
        h, w = sprite.shape
        self.fill((r0, r0 + h, c0, c0 + w), sprite.label, sprite.albedo, sprite.material,
                  sprite.height, sprite.mask, stale=stale)

    # -- queries ----------------------------------------------------------------------------

    def is_free(self, box, labels, margin: int = 0) -> bool:
        """True when the box (grown by ``margin``) lies inside the canvas, every texel has one of
        ``labels``, is at ground height and is not changed from the operator's map."""
        r0, r1, c0, c1 = (int(v) for v in box)
        r0, r1, c0, c1 = r0 - margin, r1 + margin, c0 - margin, c1 + margin
        if r0 < 0 or c0 < 0 or r1 > self.rows or c1 > self.cols or r0 >= r1 or c0 >= c1:
            return False
        lab = self.label[r0:r1, c0:c1]
        if not np.isin(lab, labels).all():
            return False
        if self.height[r0:r1, c0:c1].any():
            return False
        return bool((self.prior[r0:r1, c0:c1] == lab).all())

    def record(self, kind: str, box) -> None:
        """Remember a small object (for experiments that need, say, the phone booths)."""
        r0, r1, c0, c1 = (int(v) for v in box)
        self.objects.append((OBJECT_KIND[kind], r0, r1, c0, c1))


def disc_mask(radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(n, n) bool disc of ``radius`` texels centred in an odd square, and r / radius (float32)."""
    n = 2 * int(np.ceil(radius)) + 1
    k = np.arange(n) - (n - 1) / 2.0
    d = np.hypot(k[:, None], k[None, :]).astype(np.float32) / np.float32(max(radius, 1e-6))
    return d <= 1.0, d
