"""Things that move between captures: pedestrians on sidewalks and plazas, vehicles on the streets.

Each mover goes back and forth along a straight run of free surface (sidewalk or plaza for people,
road for vehicles) that was checked, texel by texel, against the static city: it never walks
through a bench or drives through a parked car. A vehicle drives along one lane and comes back
along the opposite one. Its position is a function of time alone (a triangle wave of its speed and
phase), so the state at time t does not depend on the times asked before.

:meth:`Transients.advance` lifts every mover off the city (restoring the saved texels beneath, in
reverse order, so overlapping movers come off exactly) and stamps them at their new positions. It
returns the texel boxes that changed, for the renderer to refresh.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from landsite.errors import InputError
from landsite.labels import label_id
from landsite.world import materials as mat
from landsite.world import sprites
from landsite.world.canvas import Sprite

PERSON = label_id("person")
VEHICLE = label_id("vehicle")
ROAD = label_id("road")
SIDEWALK = label_id("sidewalk")
PLAZA = label_id("plaza")

KIND_PERSON, KIND_CAR, KIND_VAN = 0, 1, 2

#: Names of the per-mover arrays (all of length n), as stored in a city cache.
FIELDS: tuple[str, ...] = ("kind", "axis", "a0", "span", "lat0", "lat1", "speed", "phase", "length",
                           "width", "height_m", "colour", "colour2")

Box = tuple[int, int, int, int]


def _sprite(kind: int, length: int, width: int, height_m: float, colour, colour2,
            texel: float) -> Sprite:
    if kind == KIND_PERSON:
        return sprites.person(height_m, colour, colour2, texel)
    return sprites.vehicle(length * texel, width * texel, height_m, colour, colour2, texel,
                           van=kind == KIND_VAN)


@dataclass
class Transients:
    """Moving people and vehicles of a city, and where they are stamped now.

    Per-mover arrays (length n, texel units): ``kind`` (0 person, 1 car, 2 van), ``axis`` (0: moves
    along rows, north-south; 1: along columns), ``a0`` first texel of the run along the axis,
    ``span`` texels the sprite can travel, ``lat0``/``lat1`` lower across-axis texel of the sprite
    going out / coming back, ``speed`` (texels/s), ``phase`` (texels along the 2 span cycle at
    t = 0), ``length``/``width`` sprite size along / across the motion, ``height_m`` (m),
    ``colour``/``colour2`` (n, 3) uint8 (body and glass, or clothes and hair).
    """

    texel: float
    kind: np.ndarray
    axis: np.ndarray
    a0: np.ndarray
    span: np.ndarray
    lat0: np.ndarray
    lat1: np.ndarray
    speed: np.ndarray
    phase: np.ndarray
    length: np.ndarray
    width: np.ndarray
    height_m: np.ndarray
    colour: np.ndarray
    colour2: np.ndarray
    t: float | None = field(default=None, init=False)
    _sprites: list[Sprite] = field(default_factory=list, init=False, repr=False)
    _boxes: list[Box] = field(default_factory=list, init=False, repr=False)
    _under: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list,
                                                                       init=False, repr=False)

    def __post_init__(self) -> None:
        n = len(self.kind)
        for name in FIELDS:
            arr = np.asarray(getattr(self, name))
            if arr.shape[:1] != (n,):
                raise InputError(f"Transients.{name} must have {n} rows, got shape {arr.shape}")
        self._sprites = []
        for k in range(n):
            s = _sprite(int(self.kind[k]), int(self.length[k]), int(self.width[k]),
                        float(self.height_m[k]), self.colour[k], self.colour2[k], self.texel)
            self._sprites.append(s if self.axis[k] == 0 else s.turned())

    def __len__(self) -> int:
        return len(self.kind)

    @classmethod
    def empty(cls, texel: float) -> Transients:
        """No movers."""
        z = np.zeros(0, np.int64)
        f = np.zeros(0, np.float64)
        c = np.zeros((0, 3), np.uint8)
        return cls(texel, z, z, z, f, z, z, f, f, z, z, f, c, c)

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-mover arrays by name (for the cache)."""
        return {name: np.asarray(getattr(self, name)) for name in FIELDS}

    # -- kinematics -------------------------------------------------------------------------

    def positions(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(along, across, direction) of every mover's sprite origin at time ``t`` (s).

        ``along`` and ``across`` are int64 texels; ``direction`` is +1 on the way out, -1 back.
        """
        if not np.isfinite(t):
            raise InputError(f"transient time must be finite, got {t!r}")
        span = np.asarray(self.span, np.float64)
        cycle = np.maximum(2.0 * span, 1e-9)
        s = np.mod(np.asarray(self.phase, np.float64) + np.asarray(self.speed) * float(t), cycle)
        out = s < span
        along = np.where(out, s, cycle - s)
        along = np.floor(np.clip(along, 0, span) + 0.5).astype(np.int64) + self.a0
        across = np.where(out, self.lat0, self.lat1).astype(np.int64)
        return along, across, np.where(out, 1, -1)

    def boxes(self, t: float) -> list[Box]:
        """Grid boxes (r0, r1, c0, c1) of every mover at time ``t``."""
        along, across, _ = self.positions(t)
        out = []
        for k in range(len(self)):
            h, w = self._sprites[k].shape
            if self.axis[k] == 0:
                out.append((int(along[k]), int(along[k]) + h, int(across[k]), int(across[k]) + w))
            else:
                out.append((int(across[k]), int(across[k]) + h, int(along[k]), int(along[k]) + w))
        return out

    # -- stamping ---------------------------------------------------------------------------

    def clear(self, city) -> list[Box]:
        """Lift every mover off ``city`` (restoring what was beneath); returns the boxes freed."""
        for k in range(len(self._boxes) - 1, -1, -1):
            r0, r1, c0, c1 = self._boxes[k]
            h, lab, alb = self._under[k]
            city.height[r0:r1, c0:c1] = h
            city.label[r0:r1, c0:c1] = lab
            city.albedo[r0:r1, c0:c1] = alb
        freed = self._boxes
        self._boxes, self._under, self.t = [], [], None
        return freed

    def stamp(self, city, t: float) -> list[Box]:
        """Stamp every mover at its position at time ``t`` on a city where none is stamped."""
        if self._boxes:
            raise InputError("Transients.stamp: movers are already on the city; use advance()")
        direction = self.positions(t)[2]
        boxes = self.boxes(t)
        rows, cols = city.label.shape
        for k, (r0, r1, c0, c1) in enumerate(boxes):
            if r0 < 0 or c0 < 0 or r1 > rows or c1 > cols:
                raise InputError(f"mover {k} at {(r0, r1, c0, c1)} leaves the {rows} x {cols} city")
            s = self._sprites[k]
            if direction[k] < 0:
                s = s.flipped(int(self.axis[k]))
            win = (slice(r0, r1), slice(c0, c1))
            self._under.append((city.height[win].copy(), city.label[win].copy(),
                                city.albedo[win].copy()))
            m = s.mask
            city.height[win][m] = s.height[m]
            city.label[win][m] = s.label
            city.albedo[win][m] = s.albedo[m]
        self._boxes = boxes
        self.t = float(t)
        return boxes

    def advance(self, city, t: float) -> list[Box]:
        """Move every mover to where it is at time ``t`` (s); return the texel boxes that changed.

        Each moved or turned mover gives its old and its new box (r0, r1, c0, c1), half-open, grid
        order; movers that did neither give none. Height, label and albedo of ``city`` change in place.
        """
        if not np.isfinite(t):
            raise InputError(f"transient time must be finite, got {t!r}")
        if self.t is not None and float(t) == self.t:
            return []
        was = None if self.t is None else self.positions(self.t)[2]
        old = self.clear(city)
        new = self.stamp(city, t)
        if not old:
            return list(new)
        turned = self.positions(t)[2] != was  # same box, sprite flipped at the end of its span
        dirty: list[Box] = []
        for k, (a, b) in enumerate(zip(old, new, strict=True)):
            if a != b or turned[k]:
                dirty += [a, b]
        return dirty


# --------------------------------------------------------------------------------------------
# Spawning movers on a static city
# --------------------------------------------------------------------------------------------


def _free_run(free_line: np.ndarray, start: int) -> tuple[int, int]:
    """The run [lo, hi) of True around ``start`` in a 1-D bool array (empty if start is False)."""
    if not free_line[start]:
        return start, start
    blocked = np.flatnonzero(~free_line)
    lo = blocked[blocked < start]
    hi = blocked[blocked > start]
    return (int(lo[-1]) + 1 if lo.size else 0), (int(hi[0]) if hi.size else free_line.size)


def _band_free(label: np.ndarray, height: np.ndarray, axis: int, lat: int, width: int,
               allowed: tuple[int, ...]) -> np.ndarray:
    """Along-axis bool line: True where the whole across band [lat, lat + width) is free surface."""
    if axis == 0:
        lab, hgt = label[:, lat:lat + width], height[:, lat:lat + width]
        return (np.isin(lab, allowed) & (hgt == 0)).all(axis=1)
    lab, hgt = label[lat:lat + width, :], height[lat:lat + width, :]
    return (np.isin(lab, allowed) & (hgt == 0)).all(axis=0)


def spawn(rng: np.random.Generator, label: np.ndarray, height: np.ndarray, texel: float, roads,
          n_people: int, n_vehicles: int, walk_speed: float, drive_speed: tuple[float, float],
          prior: np.ndarray | None = None) -> Transients:
    """Place ``n_people`` walkers and ``n_vehicles`` drivers on free runs of a static city.

    Parameters
    ----------
    rng : numpy.random.Generator
    label, height : (rows, cols)
        The static city (no movers), grid order.
    texel : float
        Texel edge (m).
    roads : list of landsite.world.streets.Road
        The streets (drivers keep to their lanes).
    n_people, n_vehicles : int
        How many to try to place (fewer when the city has no room).
    walk_speed : float
        Mean walking speed (m/s); each walker gets +-15 %.
    drive_speed : (float, float)
        Range of driving speeds (m/s).
    prior : (rows, cols) uint8, optional
        The operator's label layer; texels where it differs from ``label`` are avoided.
    """
    cols_ = {name: [] for name in FIELDS}

    def add(**kw) -> None:
        for name in FIELDS:
            cols_[name].append(kw[name])

    same = None if prior is None else (prior == label)
    _place_walkers(rng, label, height, texel, n_people, walk_speed, same, add)
    _place_drivers(rng, label, height, texel, roads, n_vehicles, drive_speed, add)
    if not cols_["kind"]:
        return Transients.empty(texel)
    ints = ("kind", "axis", "a0", "lat0", "lat1", "length", "width")
    kw = {}
    for name in FIELDS:
        if name in ("colour", "colour2"):
            kw[name] = np.asarray(cols_[name], np.uint8).reshape(-1, 3)
        elif name in ints:
            kw[name] = np.asarray(cols_[name], np.int64)
        else:
            kw[name] = np.asarray(cols_[name], np.float64)
    return Transients(texel, **kw)


def _place_walkers(rng: np.random.Generator, label: np.ndarray, height: np.ndarray, texel: float,
                   n_people: int, walk_speed: float, same: np.ndarray | None, add) -> None:
    """Walkers at random points of sidewalk or plaza, each in a random direction along the free run
    through it (texels where ``same`` is False avoided); ``add`` takes each one's fields."""
    rows, cols = label.shape
    walk = np.isin(label, (SIDEWALK, PLAZA)) & (height == 0)
    if same is not None:
        walk &= same
    cand = np.flatnonzero(walk.ravel())
    min_run = round(6.0 / texel)
    tries = 0
    placed = 0
    while placed < n_people and cand.size and tries < 20 * n_people:
        tries += 1
        flat = int(cand[int(rng.integers(cand.size))])
        r, c = divmod(flat, cols)
        clothes, hair = sprites.person_colours(rng)
        height_m = float(rng.uniform(1.55, 1.9))
        n = sprites.person(height_m, clothes, hair, texel).shape[0]
        axis = int(rng.integers(2))
        lat = (c if axis == 0 else r) - n // 2
        if lat < 0 or lat + n > (cols if axis == 0 else rows):
            continue
        line = _band_free(label, height, axis, lat, n, (SIDEWALK, PLAZA))
        if same is not None:
            band = same[:, lat:lat + n].all(axis=1) if axis == 0 else same[lat:lat + n, :].all(axis=0)
            line &= band
        lo, hi = _free_run(line, r if axis == 0 else c)
        if hi - lo - n < min_run:
            continue
        span = hi - lo - n
        speed = walk_speed * rng.uniform(0.85, 1.15) / texel
        add(kind=KIND_PERSON, axis=axis, a0=lo, span=float(span), lat0=lat, lat1=lat, speed=speed,
            phase=rng.uniform(0, 2 * span), length=n, width=n, height_m=height_m, colour=clothes,
            colour2=hair)
        placed += 1


def _place_drivers(rng: np.random.Generator, label: np.ndarray, height: np.ndarray, texel: float, roads,
                   n_vehicles: int, drive_speed: tuple[float, float], add) -> None:
    """Cars and vans on a lane of a street, out and back on two lanes (one, for alleys), within the
    street's own extent; ``add`` takes each one's fields."""
    lengths = np.array([r.length for r in roads], dtype=np.float64)
    tries = 0
    placed = 0
    min_run = round(30.0 / texel)
    while placed < n_vehicles and roads and tries < 20 * n_vehicles:
        tries += 1
        road = roads[int(rng.choice(len(roads), p=lengths / lengths.sum()))]
        van = rng.random() < 0.1
        if van:
            length_m, width_m, height_m = rng.uniform(5.0, 6.0), rng.uniform(1.9, 2.1), rng.uniform(2.0, 2.4)
        else:
            length_m, width_m, height_m = rng.uniform(3.8, 5.0), rng.uniform(1.7, 1.9), rng.uniform(1.4, 1.6)
        length, width = round(length_m / texel), round(width_m / texel)
        if width > road.lane_w:
            continue
        if road.lanes == 1:
            k_out = k_back = 0
        else:
            k_out = int(rng.integers(road.lanes // 2, road.lanes))  # one lane of the far half
            k_back = road.lanes - 1 - k_out
        lat0 = round(road.lane_centre(k_out) - width / 2)
        lat1 = round(road.lane_centre(k_back) - width / 2)
        a = road.start + int(rng.integers(0, road.length))
        line = _band_free(label, height, road.axis, lat0, width, (ROAD,))
        line &= _band_free(label, height, road.axis, lat1, width, (ROAD,))
        # stay inside the street's own extent
        inside = np.zeros_like(line)
        inside[road.start: road.start + road.length] = True
        line &= inside
        lo, hi = _free_run(line, a)
        if hi - lo - length < min_run:
            continue
        span = hi - lo - length
        paint = mat.vehicle_paint(rng)
        glass = mat.grey(rng, 25, 70, 6)
        add(kind=KIND_VAN if van else KIND_CAR, axis=road.axis, a0=lo, span=float(span), lat0=lat0,
            lat1=lat1, speed=rng.uniform(*drive_speed) / texel, phase=rng.uniform(0, 2 * span),
            length=length, width=width, height_m=height_m, colour=paint, colour2=glass)
        placed += 1
