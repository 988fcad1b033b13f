"""The procedural city: full-resolution truth layers over a texel grid, its generation and cache.

A :class:`City` holds, on a texel :class:`~landsite.grid.Grid` (grid order: row 0 at the south
edge), the surface height (DSM, metres above the flat ground z = 0), the true label id of each
texel, and its albedo colour. A generated city also carries the operator's label layer (what an
outdated map shows: no transients, no staleness changes), the boxes of its small objects and of its
staleness changes, and its moving people and vehicles (:mod:`landsite.world.transients`), stamped
on the layers at time 0.

:func:`generate_city` builds a city from a seed: a street network of blocks of varied size
(:mod:`~landsite.world.streets`), their land use (:mod:`~landsite.world.blocks`), what stands along
the streets (:mod:`~landsite.world.streetscape`), the staleness changes
(:mod:`~landsite.world.staleness`), textures (:mod:`~landsite.world.materials`) and the movers.
One seed gives one city: every random draw comes from child streams of ``SeedSequence(seed)``.
:func:`load_city` caches generated cities on disk (``.npz``, no pickle, with a digest of their content:
:mod:`landsite.world.cache`).
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from landsite.errors import ConfigError, FileFormatError, InputError
from landsite.files import atomic_path, cache_limit_bytes, cache_lock, mark_used
from landsite.grid import Grid
from landsite.labels import TRANSIENT, check_label_array
from landsite.world.cache import (
    ENTRY_LIMIT,
    check_digest,
    clear_entry,
    code_version,
    content_digest,
    entry_path,
    notice_rebuilt,
    read_entry,
    trim,
)


@dataclass
class City:
    """Truth layers of a city on a texel grid.

    Attributes
    ----------
    grid : Grid
        Texel grid (``grid.cell_size`` is the texel edge, m).
    height : (rows, cols) float32
        Surface height above ground (m), >= 0.
    label : (rows, cols) uint8
        True label id per texel (``landsite.labels``).
    albedo : (rows, cols, 3) uint8
        Surface colour before lighting.
    seed : int
        Seed the city was generated from (-1 for hand-built worlds).
    prior_label : (rows, cols) uint8 or None
        The operator's label per texel: the city before its staleness changes, with the surface
        beneath every transient. Never a transient label. None for hand-built worlds.
    objects : (n, 5) int32
        Small static objects as (kind, r0, r1, c0, c1) texel boxes, half-open; kinds are
        ``landsite.world.canvas.OBJECT_KINDS`` (phone_booth, bench, bin, lamp_post, kiosk,
        parked_vehicle, tree).
    changes : (m, 5) int32
        Staleness changes (kind, r0, r1, c0, c1), kinds ``landsite.world.canvas.CHANGE_KINDS``:
        hazards in the truth that the operator's map does not show.
    transients : Transients or None
        The moving people and vehicles, stamped on the layers at time ``transients.t``.
    """

    grid: Grid
    height: np.ndarray
    label: np.ndarray
    albedo: np.ndarray
    seed: int = -1
    prior_label: np.ndarray | None = None
    objects: np.ndarray = field(default_factory=lambda: np.zeros((0, 5), np.int32))
    changes: np.ndarray = field(default_factory=lambda: np.zeros((0, 5), np.int32))
    transients: object | None = None

    def __post_init__(self) -> None:
        shape = self.grid.shape
        h = np.asarray(self.height)
        if h.shape != shape or h.dtype != np.float32:
            raise InputError(f"City.height must be float32 {shape}, got {h.dtype} {h.shape}")
        if not np.all(np.isfinite(h)) or h.min(initial=0.0) < 0:
            raise InputError("City.height must be finite and >= 0 m")
        if np.asarray(self.label).shape != shape:
            raise InputError(f"City.label must have shape {shape}, got {np.asarray(self.label).shape}")
        self.label = check_label_array(self.label, "City.label")
        a = np.asarray(self.albedo)
        if a.shape != (*shape, 3) or a.dtype != np.uint8:
            raise InputError(f"City.albedo must be uint8 {(*shape, 3)}, got {a.dtype} {a.shape}")
        self.height, self.albedo = h, a
        if self.prior_label is not None:
            if np.asarray(self.prior_label).shape != shape:
                raise InputError(f"City.prior_label must have shape {shape}, got "
                                 f"{np.asarray(self.prior_label).shape}")
            self.prior_label = check_label_array(self.prior_label, "City.prior_label")
            if TRANSIENT[self.prior_label].any():
                raise InputError("City.prior_label holds transient labels; the operator's map has none")
        for name in ("objects", "changes"):
            arr = np.asarray(getattr(self, name))
            if arr.size == 0:
                arr = arr.reshape(0, 5)
            if arr.ndim != 2 or arr.shape[1] != 5 or arr.dtype.kind not in "iu":
                raise InputError(f"City.{name} must be an (n, 5) integer array, got {arr.dtype} "
                                 f"{arr.shape}")
            setattr(self, name, arr.astype(np.int32))

    @property
    def texel(self) -> float:
        """Texel edge (m)."""
        return self.grid.cell_size

    def object_boxes(self, kind: str) -> np.ndarray:
        """(n, 4) int32 texel boxes (r0, r1, c0, c1) of the small objects of one kind."""
        from landsite.world.canvas import OBJECT_KIND

        if kind not in OBJECT_KIND:
            raise InputError(f"unknown object kind {kind!r}; known kinds: {', '.join(OBJECT_KIND)}")
        return self.objects[self.objects[:, 0] == OBJECT_KIND[kind], 1:]


# --------------------------------------------------------------------------------------------
# Generation
# --------------------------------------------------------------------------------------------

#: The city's random streams, one each (a stream added at the end leaves the others as they were).
_STREAMS = ("layout", "roads", "blocks", "vehicles", "furniture", "staleness", "texture", "movers",
            "plaza_furniture")


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= seed < 2**63:
        raise InputError(f"city seed must be an integer in [0, 2**63), got {seed!r}")
    return int(seed)


def _assign_land_use(rng: np.random.Generator, blocks, c) -> list[str]:
    """One land use per block so that each use covers about its share of the block area."""
    areas = np.array([b.area for b in blocks], dtype=np.float64)
    total = areas.sum()
    uses = ["buildings"] * len(blocks)
    order = rng.permutation(len(blocks))
    for use, share in (("park", c.park_share), ("plaza", c.plaza_share),
                       ("parking", c.parking_share), ("construction", c.construction_share)):
        goal, acc = share * total, 0.0
        for i in order:
            if acc >= goal:
                break
            if uses[i] != "buildings" or (acc > 0 and acc + areas[i] > 1.3 * goal):
                continue
            if acc == 0 and areas[i] > 2.0 * goal:  # one block would overshoot by far
                continue
            uses[i] = use
            acc += areas[i]
    return uses


def _stochastic_round(rng: np.random.Generator, x: float) -> int:
    base = int(np.floor(x))
    return base + int(rng.random() < x - base)


def city_grid(cfg) -> Grid:
    """The texel grid of every generated city under ``cfg``: ``city.size_m`` square in
    ``city.texel_m`` texels, south-west corner (0, 0) m (known before a city is built)."""
    n = round(cfg.city.size_m / cfg.city.texel_m)
    return Grid(0.0, 0.0, cfg.city.texel_m, n, n)


def _paint_blocks(cv, rng: np.random.Generator, blocks: list, uses: list[str], cbd: np.ndarray, c) -> None:
    """Paint each block's interior by its land use (parks, then plazas, take the water first; a
    building block's heights grow towards the business district centred at ``cbd`` (texels))."""
    from landsite.world import blocks as bl

    n = cv.height.shape[0]
    water = [round(c.water_share * n * n)]
    h_min, h_max = c.building_height_min_m, c.building_height_max_m
    rank = {"park": 0, "plaza": 1}  # water goes to parks first, then plazas
    for i in sorted(range(len(blocks)), key=lambda i: rank.get(uses[i], 2)):
        box = blocks[i].interior
        if box[1] - box[0] < 4 or box[3] - box[2] < 4:
            continue
        centre = np.array([(box[0] + box[1]) / 2, (box[2] + box[3]) / 2])
        downtown = float(np.exp(-((np.linalg.norm(centre - cbd) / (0.3 * n)) ** 2)))
        use = uses[i]
        if use == "park":
            bl.paint_park(cv, rng, box, c.trees_per_ha, water)
        elif use == "plaza":
            bl.paint_plaza(cv, rng, box, water)
        elif use == "parking":
            bl.paint_parking(cv, rng, box, c.parked_share)
        elif use == "construction":
            bl.paint_construction(cv, rng, box)
        else:
            bl.paint_building_block(cv, rng, box, downtown, h_min, h_max, c.parked_share)


def _movers(cv, rng: np.random.Generator, roads: list, c):
    """The city's people and vehicles: Poisson numbers of them for its pavement area and street
    length, placed on the static city (:func:`landsite.world.transients.spawn`)."""
    from landsite.world.prior_map import PAVEMENT
    from landsite.world.transients import spawn

    t = cv.texel
    pave_m2 = float(np.isin(cv.label, PAVEMENT).sum()) * t * t
    road_km = sum(r.length for r in roads) * t / 1000.0
    return spawn(rng, cv.label, cv.height, t, roads, int(rng.poisson(c.people_per_1000m2 * pave_m2 / 1e3)),
                 int(rng.poisson(c.driving_per_km * road_km)), c.walk_speed_mps,
                 (c.drive_speed_min_mps, c.drive_speed_max_mps), prior=cv.prior)


def generate_city(seed: int, cfg=None) -> City:
    """Generate the city of ``seed`` under ``cfg`` (the defaults if None).

    Parameters
    ----------
    seed : int
        Seed in [0, 2**63): the same seed and configuration give the identical city.
    cfg : landsite.config.Config, optional
        Uses the ``city`` section, and ``grid.cell_size`` for the staleness share.

    Returns
    -------
    City
        ``size_m / texel_m`` texels square, origin (0, 0), movers stamped at time 0.

    Examples
    --------
    >>> from landsite.config import load_config
    >>> cfg = load_config(overrides={"city": {"size_m": 60.0}})
    >>> city = generate_city(4, cfg)
    >>> city.grid.shape, city.texel
    ((240, 240), 0.25)
    >>> bool(np.array_equal(city.albedo, generate_city(4, cfg).albedo))
    True
    >>> generate_city(-1, cfg)
    Traceback (most recent call last):
    ...
    landsite.errors.InputError: city seed must be an integer in [0, 2**63), got -1
    """
    from landsite.config import load_config
    from landsite.world import streets
    from landsite.world.canvas import Canvas
    from landsite.world.materials import apply_texture
    from landsite.world.staleness import apply_staleness
    from landsite.world.streetscape import furnish, furnish_plazas, park_along

    seed = _check_seed(seed)
    cfg = load_config() if cfg is None else cfg
    c = cfg.city
    t = c.texel_m
    grid = city_grid(cfg)
    n = grid.rows
    try:
        k_cell = grid.coarsen(cfg.grid.cell_size)[1]
    except InputError:
        raise ConfigError(f"grid.cell_size = {cfg.grid.cell_size:g} m must be a whole number of "
                          f"city.texel_m = {t:g} m texels and divide city.size_m = {c.size_m:g} m"
                          ) from None
    rngs = dict(zip(_STREAMS, (np.random.default_rng(s) for s in
                               np.random.SeedSequence(seed).spawn(len(_STREAMS))), strict=True))
    cv = Canvas(n, n, t)
    lay = rngs["layout"]
    roads, blocks = streets.street_network(lay, n, n, t, c.block_min_m, c.block_max_m)
    yellow = lay.random() < 0.5
    for road in roads:
        streets.paint_road(cv, rngs["roads"], road, yellow)
    for block in blocks:
        streets.paint_sidewalks(cv, rngs["roads"], block)
    uses = _assign_land_use(lay, blocks, c)
    cbd = lay.uniform(0.25, 0.75, 2) * n
    _paint_blocks(cv, rngs["blocks"], blocks, uses, cbd, c)
    for road in roads:
        park_along(cv, rngs["vehicles"], road, c.parked_share)
    rf = rngs["furniture"]
    booths = _stochastic_round(rf, c.phone_booths_per_km2 * (c.size_m / 1000.0) ** 2)
    furnish(cv, rf, blocks, c.lamp_spacing_m, c.furniture_per_100m, booths)
    furnish_plazas(cv, rngs["plaza_furniture"], c.plaza_furniture_per_1000m2)
    apply_staleness(cv, rngs["staleness"], c.stale_share, k_cell)
    apply_texture(cv.albedo, cv.material, rngs["texture"], t)
    del cv.material
    movers = _movers(cv, rngs["movers"], roads, c)
    city = City(grid, cv.height, cv.label, cv.albedo, seed, prior_label=cv.prior,
                objects=np.asarray(cv.objects, np.int32).reshape(-1, 5),
                changes=np.asarray(cv.changes, np.int32).reshape(-1, 5), transients=movers)
    movers.stamp(city, 0.0)
    return city


# --------------------------------------------------------------------------------------------
# Files and the cache
# --------------------------------------------------------------------------------------------

def config_hash(cfg) -> str:
    """Hash of the configuration a city depends on (``city`` section and ``grid.cell_size``)."""
    data = {"city": cfg.city.model_dump(), "cell_size": cfg.grid.cell_size}
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def cache_path(seed: int, cfg, directory: str | os.PathLike | None = None) -> Path:
    """Where the city of ``seed`` under ``cfg`` is cached (:func:`landsite.world.cache.entry_path`)."""
    return entry_path("city", f"{_check_seed(seed)}-{config_hash(cfg)[:12]}", directory)


def save_city(city: City, path: str | os.PathLike, key: str = "") -> None:
    """Write ``city`` to ``path`` (.npz, no pickle) atomically; ``key`` is stored for checks, and
    the digest of the content (:func:`landsite.world.cache.content_digest`).

    The layers are written without the movers, which are re-stamped on reading.
    """
    from landsite.world.transients import Transients

    path = Path(path)
    if path.suffix != ".npz":
        raise InputError(f"a city file must end in .npz, got {str(path)!r}")
    movers = city.transients
    if movers is not None and not isinstance(movers, Transients):
        raise InputError(f"City.transients must be a Transients, got {type(movers).__name__}")
    t = movers.t if movers is not None else None
    if movers is not None and t is not None:
        movers.clear(city)
    try:
        g = city.grid
        data = {
            "height": city.height, "label": city.label, "albedo": city.albedo,
            "grid": np.array([g.x0, g.y0, g.cell_size, g.rows, g.cols], np.float64),
            "crs": np.array(g.crs or ""), "seed": np.array(city.seed, np.int64),
            "objects": city.objects, "changes": city.changes, "key": np.array(key),
        }
        if city.prior_label is not None:
            data["prior_label"] = city.prior_label
        if movers is not None:
            data["movers_t"] = np.array(np.nan if t is None else t, np.float64)
            data["movers_texel"] = np.array(movers.texel, np.float64)
            for name, arr in movers.arrays().items():
                data[f"movers_{name}"] = arr
        data["digest"] = np.array(content_digest(data))
        with atomic_path(path) as tmp:
            np.savez(tmp, **data)
    finally:
        if movers is not None and t is not None:
            movers.stamp(city, t)


def read_city(path: str | os.PathLike, key: str | None = None, limit: int = ENTRY_LIMIT) -> City:
    """Read a city written by :func:`save_city`; with ``key``, check it matches the stored one.

    Raises :class:`FileFormatError` if the file is missing, not a regular file inside its folder,
    larger than ``limit`` bytes, corrupt, does not match its content digest, or does not match
    ``key``.
    """
    from landsite.world.transients import FIELDS, Transients

    path = Path(path)
    try:
        a = read_entry(path, limit)
        need = {"height", "label", "albedo", "grid", "crs", "seed", "objects", "changes", "key"}
        if not need <= set(a):
            raise FileFormatError(f"{str(path)!r} is not a landsite city file (missing "
                                  f"{', '.join(sorted(need - set(a)))})")
        if key is not None and str(a["key"]) != key:
            raise FileFormatError(f"{str(path)!r} holds another city or code version")
        check_digest(a, path)
        x0, y0, cell, rows, cols = (float(v) for v in a["grid"])
        grid = Grid(x0, y0, cell, int(rows), int(cols), str(a["crs"]) or None)
        city = City(grid, a["height"], a["label"], a["albedo"], int(a["seed"]),
                    prior_label=a.get("prior_label"), objects=a["objects"], changes=a["changes"])
        if "movers_t" in a:
            movers = Transients(float(a["movers_texel"]), **{name: a[f"movers_{name}"] for name in FIELDS})
            city.transients = movers
            t = float(a["movers_t"])
            if np.isfinite(t):
                movers.stamp(city, t)
    except FileNotFoundError:
        raise FileFormatError(f"city file {str(path)!r} does not exist") from None
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        if isinstance(exc, FileFormatError):
            raise
        raise FileFormatError(f"city file {str(path)!r} is unreadable: {exc}") from None
    return city


def city_file_limit(cfg) -> int:
    """Largest city file of ``cfg`` read from the cache (bytes): 32 bytes a texel (a city file holds
    about 9) and room for its objects."""
    return 32 * city_grid(cfg).size + 64 * 2**20


def load_city(seed: int, cfg=None, cache_dir: str | os.PathLike | None = None) -> City:
    """The city of ``seed`` under ``cfg``, from the cache if there, else generated and cached.

    The cache key is (seed, configuration hash, code version); files are ``.npz`` under
    ``cache_dir``, ``$LANDSITE_CACHE`` or ``~/.cache/landsite`` (:mod:`landsite.world.cache`),
    written atomically with a digest of their content. A cache file that cannot be read or fails its
    digest is generated again, with a :class:`~landsite.world.cache.CacheRebuilt` notice. After a
    write the cache is trimmed to ``$LANDSITE_CACHE_MAX_GB`` (4 GiB), files of old code versions
    first (:func:`landsite.world.cache.trim`). A bad ``$LANDSITE_CACHE`` or
    ``$LANDSITE_CACHE_MAX_GB`` is an :class:`InputError` before anything is generated.
    """
    from landsite.config import load_config

    cfg = load_config() if cfg is None else cfg
    cache_limit_bytes()  # a bad limit is refused now, not after minutes of generation
    path = cache_path(seed, cfg, cache_dir)
    key = f"{int(seed)}/{config_hash(cfg)}/{code_version('city')}"
    with cache_lock(path):  # one builder per entry; the others wait and read what it wrote
        clear_entry(path)
        if path.exists() or path.is_symlink():
            try:
                city = read_city(path, key, city_file_limit(cfg))
            except FileFormatError as exc:
                notice_rebuilt(path, str(exc))
            else:
                mark_used(path)
                return city
        city = generate_city(seed, cfg)
        save_city(city, path, key)
    trim(path)
    return city
