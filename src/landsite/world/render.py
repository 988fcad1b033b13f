"""The embedded RGB-D camera: a pinhole ray cast against the full-resolution 2.5D height field.

Geometry follows :mod:`landsite.sensing.camera` (``docs/conventions.md``): the ray of pixel (u, v)
is ``R_WC ((u - cx) / fx, (v - cy) / fy, 1)``, so the ray parameter at a hit *is* the planar depth.
Each texel of the :class:`~landsite.world.city.City` is a vertical column of its height, from the
ground z = 0 up; a ray hits either the top of a column or one of its walls. Rays that leave the area,
or climb above the tallest object, hit nothing: NaN depth, the void colour, all-void coverage.

Area-integrated sampling
    One ray per pixel (or n x n sub-rays, ``render.supersample``) finds the visible surface; the
    pixel's colour and class coverage are then the *box integral* of the surface layers over the
    pixel's footprint at the hit, so that an object smaller than a pixel contributes its area share
    instead of aliasing in and out. On a top face the footprint is the pixel's projection on the
    horizontal plane of the hit (an axis-aligned box of the same area and aspect); on a wall it is
    the pixel's cross-section at the hit distance, pushed into the wall's column by the share of the
    pixel that the wall fills (a low step seen from above: half in; a facade: all in). Footprints under
    8 texels are integrated over the texels themselves; larger ones over a pyramid of 2^L-texel
    cells (L >= 2) holding mean shaded colour (float32) and class fractions (uint8, 1/255). Level 1
    is left out on purpose: footprints of 2 to 8 texels read at most 81 texels directly, and the
    pyramid then costs 1/12 of the texel layers (32 MiB for a 4000 x 4000 texel city) instead of a
    12-class full-resolution coverage stack (768 MiB).

Lighting
    A static sun, azimuth clockwise from north and elevation above the horizon (``render``
    config): the cast-shadow layer (a ray marched from every texel towards the sun over the height
    field) and the Lambert shading of the top faces (normals from the height field; steps steeper
    than ``render.max_surface_slope`` are walls, not slopes) are computed once per city (or read
    from the layer cache, ``cache_dir``) and refreshed, before the next cast, only in the boxes
    that transients dirtied (:meth:`Renderer.update`). A lit flat
    surface of albedo a renders as ``exposure * a``; in shadow it keeps the ``ambient`` share.
    Walls are lit by their own normal, with a shadow ray per wall hit.

Optics and sensor: Gaussian blur (``blur_sigma_px``) and Gaussian read + shot noise drawn from the
Generator passed in. Depth is exact.

Approximation: within one ray's footprint the surface is taken as flat at the hit's height (no
parallax inside a pixel), so along the silhouette of a raised object the pixels whose centre ray
misses it lose the part of it they would see beyond their ground box. Against the exact projected
area, a 1 x 1 x 2.5 m booth gets 96-99 % of its coverage 0.5 m off the nadir (20-150 m, at most
1 % change between altitudes 5 m apart), and 88-100 % 3.6 m off it (up to 8 % from one altitude to
the next near 150 m, where it covers 5 pixels); 2 x 2 supersampling roughly halves the errors.
"""

from __future__ import annotations

import hashlib
import math
import os
import zipfile
from collections.abc import Iterable
from pathlib import Path

import numba
import numpy as np

from landsite.config import RenderConfig
from landsite.errors import FileFormatError, GeometryError, InputError
from landsite.files import atomic_path, cache_lock, mark_used
from landsite.labels import BY_ID, NUM_CLASSES
from landsite.sensing.camera import Intrinsics, check_transform
from landsite.world.cache import (
    check_digest,
    clear_entry,
    code_version,
    content_digest,
    entry_path,
    notice_rebuilt,
    read_entry,
    trim,
)
from landsite.world.city import City
from landsite.world.raycast import (
    FIRST_LEVEL,
    TILE,
    ZMAX_MARGIN,
    cast_frame,
    changed_boxes,
    fill_pyramid,
    shade,
    tile_max,
)


def sun_direction(cfg: RenderConfig) -> np.ndarray:
    """(3,) unit vector towards the sun in {W} (ENU) from the azimuth (clockwise from north) and
    elevation of ``cfg`` (deg).

    >>> np.round(sun_direction(RenderConfig(sun_azimuth_deg=90.0, sun_elevation_deg=0.5)), 3)
    array([1.   , 0.   , 0.009])
    """
    az = math.radians(cfg.sun_azimuth_deg)
    el = math.radians(cfg.sun_elevation_deg)
    return np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])


def majority_label(coverage: np.ndarray) -> np.ndarray:
    """(C, H, W) class coverage fractions -> (H, W) uint8 id of the class covering most of each pixel."""
    cov = np.asarray(coverage)
    if cov.ndim != 3 or cov.shape[0] != NUM_CLASSES:
        raise InputError(f"coverage must have shape ({NUM_CLASSES}, H, W), got {cov.shape}")
    return np.argmax(cov, axis=0).astype(np.uint8)


def _ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenated ``arange(start, start + count)`` for each (start, count) pair: (sum(counts),) int64."""
    offset = np.repeat(np.cumsum(counts) - counts, counts)
    return np.repeat(starts, counts) + np.arange(offset.size) - offset


#: The per-city layers a :class:`Renderer` can keep in its cache file.
_CACHED_LAYERS = ("_shaded", "_lit", "_pyr_rgb", "_pyr_cov")


class Renderer:
    """Ray-cast RGB-D camera over one :class:`~landsite.world.city.City`.

    The constructor computes the per-city layers once (tile maxima, cast shadows, shaded colour and
    the area-integration pyramid); :meth:`update` refreshes them where transients moved.

    Parameters
    ----------
    city : City
        The world; its arrays are read, never copied, so an in-place change needs :meth:`update`.
    cfg : RenderConfig, optional
        Lighting, sampling, optics and noise (defaults: ``RenderConfig()``).
    cache_dir : path, optional
        Keep the per-city layers in ``render-<version>-<key>.npz`` there (with a digest of their
        content, :mod:`landsite.world.cache`) and read them back when the city, the lighting and
        this module are unchanged (the key hashes all three), instead of computing them (seconds
        for a 1 km^2 city); a file that fails its checks is computed again, with a notice. After a
        write the cache is trimmed to its size limit (:func:`landsite.world.cache.trim`).

    Attributes
    ----------
    lit, shaded
        The sunlit mask and the lit top colour of every texel (properties, current after updates).
    """

    def __init__(self, city: City, cfg: RenderConfig | None = None, *,
                 cache_dir: str | os.PathLike | None = None) -> None:
        if not isinstance(city, City):
            raise InputError(f"Renderer needs a landsite.world.city.City, got {type(city).__name__}")
        cfg = RenderConfig() if cfg is None else cfg
        if not isinstance(cfg, RenderConfig):
            raise InputError(f"cfg must be a RenderConfig, got {type(cfg).__name__}")
        self.city = city
        self.cfg = cfg
        self.sun = sun_direction(cfg)
        self._void = np.full(3, float(cfg.void_level))
        rows, cols = city.grid.shape
        texel = city.texel
        self._step_max = cfg.max_surface_slope * texel
        self._tile = TILE
        trows, tcols = -(-rows // TILE), -(-cols // TILE)
        self._tilemax = np.empty((trows, tcols), dtype=np.float32)
        tile_max(city.height, TILE, np.array([[0, rows, 0, cols]], dtype=np.int64), self._tilemax)
        self._height_seen = city.height.copy()  # what the layers were made from (see update)
        self._zmax = float(self._tilemax.max()) + ZMAX_MARGIN
        # pyramid levels FIRST_LEVEL.. until one cell covers the area
        shapes, r, c = [], -(-rows // 2**FIRST_LEVEL), -(-cols // 2**FIRST_LEVEL)
        while True:
            shapes.append((r, c))
            if r == 1 and c == 1:
                break
            r, c = -(-r // 2), -(-c // 2)
        sizes = np.array([a * b for a, b in shapes], dtype=np.int64)
        self._lev_off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self._lev_rows = np.array([a for a, _ in shapes], dtype=np.int64)
        self._lev_cols = np.array([b for _, b in shapes], dtype=np.int64)
        self._pyr_rgb = np.zeros((int(sizes.sum()), 3), dtype=np.float32)
        self._pyr_cov = np.zeros((int(sizes.sum()), NUM_CLASSES), dtype=np.uint8)
        self._rgb_lv = [self._pyr_rgb[o:o + n].reshape(a, b, 3)
                        for o, n, (a, b) in zip(self._lev_off, sizes, shapes, strict=True)]
        self._cov_lv = [self._pyr_cov[o:o + n].reshape(a, b, NUM_CLASSES)
                        for o, n, (a, b) in zip(self._lev_off, sizes, shapes, strict=True)]
        self._shaded = np.empty((rows, cols, 3), dtype=np.uint8)
        self._lit = np.empty((rows, cols), dtype=np.uint8)
        self._pending: list[np.ndarray] = []  # dirty boxes not yet refreshed (see update)
        key = None if cache_dir is None else self._layers_key()
        if key is None:
            self._refresh(np.array([[0, rows, 0, cols]], dtype=np.int64))
            return
        path = entry_path("render", key[:24], cache_dir)
        with cache_lock(path):  # one builder per entry; the others wait and read what it wrote
            clear_entry(path)
            if self._read_layers(path, key):
                mark_used(path)
                return
            self._refresh(np.array([[0, rows, 0, cols]], dtype=np.int64))
            data = {"key": np.array(key), **{name: getattr(self, name) for name in _CACHED_LAYERS}}
            data["digest"] = np.array(content_digest(data))
            with atomic_path(path) as tmp:
                np.savez(tmp, **data)
        trim(path)

    def _layers_key(self) -> str:
        """Hash of what the per-city layers are made from: the city's arrays, the lighting, this code."""
        h = hashlib.sha1(usedforsecurity=False)
        cfg = self.cfg
        h.update(repr((self.city.grid.shape, self.city.texel, cfg.sun_azimuth_deg, cfg.sun_elevation_deg,
                       cfg.ambient, cfg.exposure, cfg.max_surface_slope, cfg.void_level)).encode())
        for arr in (self.city.height, self.city.label, self.city.albedo):
            h.update(memoryview(np.ascontiguousarray(arr)).cast("B"))
        h.update(code_version("render").encode())
        return h.hexdigest()

    def _read_layers(self, path: Path, key: str) -> bool:
        """Fill the layers from a cache file of ``key``; False if absent, or unusable (then with a
        :class:`~landsite.world.cache.CacheRebuilt` notice)."""
        if not path.exists() and not path.is_symlink():
            return False
        try:
            mine = {name: getattr(self, name) for name in _CACHED_LAYERS}
            arrays = read_entry(path, sum(a.nbytes for a in mine.values()) + 16 * 2**20,
                                {name: a.shape for name, a in mine.items()})
            if str(arrays["key"]) != key:
                raise FileFormatError(f"cache file {str(path)!r} holds the layers of another city")
            check_digest(arrays, path)
            for name in _CACHED_LAYERS:
                mine = getattr(self, name)
                if arrays[name].shape != mine.shape or arrays[name].dtype != mine.dtype:
                    raise FileFormatError(f"cache file {str(path)!r}: {name} has {arrays[name].dtype} "
                                          f"{arrays[name].shape}, not {mine.dtype} {mine.shape}")
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
            notice_rebuilt(path, str(exc) if isinstance(exc, FileFormatError)
                           else f"it is unreadable ({exc})")
            return False
        for name in _CACHED_LAYERS:
            getattr(self, name)[...] = arrays[name]
        return True

    # -- per-city layers --------------------------------------------------------------------------

    @property
    def lit(self) -> np.ndarray:
        """(rows, cols) uint8: 1 where the top of a texel is in direct sun, 0 where it is in shadow."""
        self._flush()
        return self._lit

    @property
    def shaded(self) -> np.ndarray:
        """(rows, cols, 3) uint8 lit colour of the top face of every texel."""
        self._flush()
        return self._shaded

    def _refresh(self, regions: np.ndarray) -> None:
        """Re-shade the (n, 4) texel boxes (r0, r1, c0, c1) in one parallel call, then the pyramid above."""
        city = self.city
        cols = city.grid.shape[1]
        # row segments of the boxes, merged where they overlap (each texel shaded once)
        r0, r1, c0, c1 = regions.T
        n_rows = r1 - r0
        row = _ranges(r0, n_rows)
        start = row * (cols + 1) + np.repeat(c0, n_rows)  # rows never overlap in this key
        end = row * (cols + 1) + np.repeat(c1, n_rows)
        order = np.argsort(start, kind="stable")
        start, end = start[order], np.maximum.accumulate(end[order])
        new = np.ones(start.size, dtype=bool)
        new[1:] = start[1:] > end[:-1]
        lo, hi = start[new], end[np.append(np.flatnonzero(new)[1:] - 1, start.size - 1)]
        seg_row = lo // (cols + 1)
        segs = np.column_stack([seg_row, lo - seg_row * (cols + 1), hi - seg_row * (cols + 1)])
        cfg = self.cfg
        shade(city.height, city.albedo, self._tilemax, self._tile, self._zmax, segs, self.sun,
               cfg.ambient, cfg.exposure, self._step_max, city.texel, self._shaded, self._lit)
        # the first-level cells the segments touch, then the pyramid above them
        f = 2**FIRST_LEVEL
        j0, j1 = segs[:, 1] // f, (segs[:, 2] - 1) // f + 1
        cells = _ranges((segs[:, 0] // f) * self._lev_cols[0] + j0, j1 - j0)
        mark = np.zeros(self._lev_rows[0] * self._lev_cols[0], dtype=bool)
        mark[cells] = True  # sorted, each once
        fill_pyramid(city.label, self._shaded, int(cfg.void_level), self._pyr_rgb, self._pyr_cov,
                 self._lev_off, self._lev_rows, self._lev_cols, np.flatnonzero(mark))

    def update(self, boxes: Iterable[tuple[int, int, int, int]]) -> None:
        """Note that the city's arrays changed inside texel boxes; the layers follow before the next cast.

        Parameters
        ----------
        boxes : iterable of (r0, r1, c0, c1)
            Half-open texel index ranges (rows, cols) that changed, e.g. from
            ``Transients.advance``; clipped to the grid. Boxes gather until the next capture, which
            first re-reads colour and labels in them (and one texel around, for the normals) and,
            where heights changed, as far downwind as the shadows of the old and new heights can
            fall. The renderer keeps a copy of the heights it was made from to know what changed, so
            several updates between two captures cost one refresh.
        """
        items = list(boxes)
        try:
            arr = np.array(items, dtype=np.int64).reshape(len(items), 4)
        except (TypeError, ValueError, OverflowError):
            for box in items:  # name the first bad one
                try:
                    if len([int(v) for v in box]) != 4:
                        raise ValueError
                except (TypeError, ValueError, OverflowError):
                    raise InputError(f"a dirty box must be (r0, r1, c0, c1) integers, got {box!r}") from None
            raise InputError("dirty boxes must be (r0, r1, c0, c1) integers") from None
        bad = np.flatnonzero((arr[:, 0] > arr[:, 1]) | (arr[:, 2] > arr[:, 3]))
        if bad.size:
            raise InputError(f"dirty box {items[bad[0]]!r} has r0 > r1 or c0 > c1")
        rows, cols = self.city.grid.shape
        np.clip(arr, 0, [rows, rows, cols, cols], out=arr)
        arr = arr[(arr[:, 0] < arr[:, 1]) & (arr[:, 2] < arr[:, 3])]
        if arr.size:
            self._pending.append(arr)

    def _flush(self) -> None:
        """Bring the layers up to the city's arrays inside the pending boxes (see :meth:`update`)."""
        if not self._pending:
            return
        boxes = np.concatenate(self._pending)
        self._pending = []
        rows, cols = self.city.grid.shape
        top = changed_boxes(self.city.height, self._height_seen, boxes)
        changed = top >= 0.0
        if changed.any():
            tile_max(self.city.height, self._tile, boxes[changed], self._tilemax)
            self._zmax = float(self._tilemax.max()) + ZMAX_MARGIN
        # shadows fall away from the sun, as far as the taller of the old and new heights casts them
        reach = np.where(changed, top, 0.0) / math.tan(math.radians(self.cfg.sun_elevation_deg)) \
            / self.city.texel
        horiz = self.sun[:2] / max(float(np.hypot(*self.sun[:2])), 1e-12)
        ex = np.ceil(reach * abs(horiz[0])).astype(np.int64) + 1
        ey = np.ceil(reach * abs(horiz[1])).astype(np.int64) + 1
        r0, r1, c0, c1 = boxes.T.copy()
        if horiz[0] > 0:
            c0 -= ex
        else:
            c1 += ex
        if horiz[1] > 0:
            r0 -= ey
        else:
            r1 += ey
        self._refresh(np.column_stack([np.maximum(r0 - 1, 0), np.minimum(r1 + 1, rows),
                                       np.maximum(c0 - 1, 0), np.minimum(c1 + 1, cols)]))

    # -- capture ---------------------------------------------------------------------------------

    def _check_pose(self, t_world_camera, intrinsics) -> np.ndarray:
        if not isinstance(intrinsics, Intrinsics):
            raise InputError(f"intrinsics must be an Intrinsics, got {type(intrinsics).__name__}")
        t = check_transform(t_world_camera)
        x, y, z = (float(v) for v in t[:3, 3])
        if z < 0.0:
            raise GeometryError(f"camera at ({x:.3f}, {y:.3f}, {z:.3f}) m is below the ground z = 0")
        i, j, inside = self.city.grid.world_to_cell(x, y)
        if inside:
            h = float(self.city.height[i, j])
            if z <= h:
                name = BY_ID[int(self.city.label[i, j])].name
                what = (f"on the {name} ground (z = 0)" if h <= 0.0 else
                        f"inside a {name} column {h:.3f} m tall")
                raise GeometryError(f"camera at ({x:.3f}, {y:.3f}, {z:.3f}) m is {what} "
                                    f"(texel {int(i)}, {int(j)}); it must be above the surface")
        return t

    def _cast(self, t: np.ndarray, k: Intrinsics, do_rgb: bool, do_cov: bool):
        g = self.city.grid
        texel = g.cell_size
        pos = np.array([(t[0, 3] - g.x0) / texel, (t[1, 3] - g.y0) / texel, t[2, 3]])
        depth = np.empty((k.height, k.width), dtype=np.float32)
        rgb = np.empty((k.height, k.width, 3) if do_rgb else (1, 1, 3), dtype=np.float32)
        cov = np.empty((NUM_CLASSES, k.height, k.width) if do_cov else (NUM_CLASSES, 1, 1),
                       dtype=np.float32)
        numba.set_num_threads(min(self.cfg.threads, numba.config.NUMBA_NUM_THREADS))
        self._flush()
        city, cfg = self.city, self.cfg
        cast_frame(city.height, city.label, city.albedo, self._shaded, self._tilemax, self._tile, self._zmax,
               self._pyr_rgb, self._pyr_cov, self._lev_off, self._lev_rows, self._lev_cols,
               len(self._rgb_lv), np.ascontiguousarray(t[:3, :3]), pos, k.fx, k.fy, k.cx, k.cy,
               cfg.supersample, texel, self.sun, cfg.ambient, cfg.exposure, self._void,
               do_rgb, do_cov, depth, rgb, cov)
        return depth, rgb, cov

    def render(self, t_world_camera: np.ndarray, intrinsics: Intrinsics,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """One capture from the camera-to-world transform ``t_world_camera`` (4 x 4).

        Returns
        -------
        rgb : (H, W, 3) uint8
            Area-integrated, lit, blurred and noisy colour (void colour where rays hit nothing).
        depth : (H, W) float32
            Planar depth (m) along the optical axis of each pixel's centre ray; NaN where it hits
            nothing (outside the area, above the tallest object).

        Raises :class:`~landsite.errors.GeometryError` for a camera below the ground or inside a
        column of the height field.
        """
        return self._capture(t_world_camera, intrinsics, rng, False)[:2]

    def render_with_coverage(self, t_world_camera: np.ndarray, intrinsics: Intrinsics,
                             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`render` and :meth:`coverage` of one pose from one ray cast: (rgb, depth, coverage).

        The same arrays as the two calls give (and the same draws from ``rng``), for about the cost
        of one. Coverage is truth: for the evaluator, the oracle and training data only.
        """
        return self._capture(t_world_camera, intrinsics, rng, True)

    def _capture(self, t_world_camera, intrinsics, rng, do_cov: bool):
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        t = self._check_pose(t_world_camera, intrinsics)
        depth, rgb, cov = self._cast(t, intrinsics, True, do_cov)
        cfg = self.cfg
        if cfg.blur_sigma_px > 0:
            from scipy.ndimage import gaussian_filter

            rgb = gaussian_filter(rgb, sigma=(cfg.blur_sigma_px, cfg.blur_sigma_px, 0.0),
                                  mode="nearest")
        if cfg.noise_sigma > 0 or cfg.shot_noise > 0:
            sigma = np.sqrt(np.float32(cfg.noise_sigma**2) + np.float32(cfg.shot_noise)
                            * np.maximum(rgb, 0.0))
            rgb = rgb + sigma * rng.standard_normal(rgb.shape, dtype=np.float32)
        return np.clip(np.rint(rgb), 0, 255).astype(np.uint8), depth, cov

    def coverage(self, t_world_camera: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
        """(C, H, W) float32 share of each pixel covered by each class (C = NUM_CLASSES).

        Same rays and footprints as :meth:`render`; sums to 1 over classes in every pixel, and is
        all void (class 0) where the rays hit nothing. Truth: for the evaluator and the oracle only.
        """
        t = self._check_pose(t_world_camera, intrinsics)
        return self._cast(t, intrinsics, False, True)[2]

    def depth(self, t_world_camera: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
        """(H, W) float32 planar depth (m) of :meth:`render`, NaN where rays hit nothing."""
        t = self._check_pose(t_world_camera, intrinsics)
        return self._cast(t, intrinsics, False, False)[0]
