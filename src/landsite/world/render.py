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
from numba import njit, prange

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

#: Edge (texels) of the tiles whose maximum height lets a ray skip empty space.
TILE = 16
#: Smallest pyramid level (cells of 2^2 = 4 x 4 texels); smaller footprints read texels directly.
FIRST_LEVEL = 2
#: Footprints (texels) from which the pyramid is used instead of the texels.
PYRAMID_FROM = 8.0
_ZMAX_MARGIN = 0.01  # m above the tallest object where rays stop
_SHADOW_LIFT = 1e-3  # m: shadow rays start this far above the surface they leave
_MISS, _TOP, _WALL_X, _WALL_Y, _INSIDE = 0, 1, 2, 3, 4


# ------------------------------------------------------------------------------------------------
# Compiled kernels
# ------------------------------------------------------------------------------------------------


@njit(cache=True, fastmath=False)
def _trace(ox, oy, oz, dx, dy, dz, height, tilemax, tile, zmax):  # pragma: no cover - compiled
    """First column hit by the ray (ox + t dx, oy + t dy, oz + t dz), t >= 0.

    x, y in texel units (column, row), z in metres. Returns (t, i, j, face) with face one of
    _MISS, _TOP, _WALL_X (entered through an x = const wall), _WALL_Y, _INSIDE (started inside
    a column). Two-level traversal: tile x tile tiles whose maximum is below the ray are skipped,
    the others are walked texel by texel (Amanatides-Woo).
    """
    rows, cols = height.shape
    inf = np.inf
    t0 = 0.0
    t1 = inf
    face = _INSIDE
    if dx != 0.0:
        ta = -ox / dx
        tb = (cols - ox) / dx
        if ta > tb:
            ta, tb = tb, ta
        if ta > t0:
            t0 = ta
            face = _WALL_X
        t1 = min(t1, tb)
    elif ox < 0.0 or ox >= cols:
        return -1.0, -1, -1, _MISS
    if dy != 0.0:
        ta = -oy / dy
        tb = (rows - oy) / dy
        if ta > tb:
            ta, tb = tb, ta
        if ta > t0:
            t0 = ta
            face = _WALL_Y
        t1 = min(t1, tb)
    elif oy < 0.0 or oy >= rows:
        return -1.0, -1, -1, _MISS
    if dz != 0.0:
        ta = -oz / dz
        tb = (zmax - oz) / dz
        if ta > tb:
            ta, tb = tb, ta
        if ta > t0:
            t0 = ta
            face = _TOP
        t1 = min(t1, tb)
    elif oz < 0.0 or oz > zmax:
        return -1.0, -1, -1, _MISS
    if not t0 < t1:
        return -1.0, -1, -1, _MISS

    trows, tcols = tilemax.shape
    sx = 1 if dx > 0.0 else -1
    sy = 1 if dy > 0.0 else -1
    tj = min(max(math.floor((ox + t0 * dx) / tile), 0), tcols - 1)
    ti = min(max(math.floor((oy + t0 * dy) / tile), 0), trows - 1)
    if dx > 0.0:
        tnx, dtx = ((tj + 1) * tile - ox) / dx, tile / dx
    elif dx < 0.0:
        tnx, dtx = (tj * tile - ox) / dx, -tile / dx
    else:
        tnx, dtx = inf, inf
    if dy > 0.0:
        tny, dty = ((ti + 1) * tile - oy) / dy, tile / dy
    elif dy < 0.0:
        tny, dty = (ti * tile - oy) / dy, -tile / dy
    else:
        tny, dty = inf, inf
    tc = t0
    while True:
        tb = min(tnx, tny, t1)
        zlo = oz + (tb if dz < 0.0 else tc) * dz
        if zlo <= tilemax[ti, tj] + 1e-9:
            jlo = tj * tile
            jhi = min(jlo + tile, cols) - 1
            ilo = ti * tile
            ihi = min(ilo + tile, rows) - 1
            j = min(max(math.floor(ox + tc * dx), jlo), jhi)
            i = min(max(math.floor(oy + tc * dy), ilo), ihi)
            if dx > 0.0:
                fnx, fdx = (j + 1 - ox) / dx, 1.0 / dx
            elif dx < 0.0:
                fnx, fdx = (j - ox) / dx, -1.0 / dx
            else:
                fnx, fdx = inf, inf
            if dy > 0.0:
                fny, fdy = (i + 1 - oy) / dy, 1.0 / dy
            elif dy < 0.0:
                fny, fdy = (i - oy) / dy, -1.0 / dy
            else:
                fny, fdy = inf, inf
            tt = tc
            ff = face
            while True:
                tn = min(fnx, fny, tb)
                h = height[i, j]
                if oz + (tn if dz < 0.0 else tt) * dz <= h + 1e-9:  # lowest point in the texel
                    if oz + tt * dz <= h:
                        return tt, i, j, ff
                    if dz < 0.0:
                        return max((h - oz) / dz, tt), i, j, _TOP
                if tn >= tb:
                    break
                if fnx <= fny:
                    j += sx
                    tt = fnx
                    fnx += fdx
                    ff = _WALL_X
                    if j < jlo or j > jhi:
                        break
                else:
                    i += sy
                    tt = fny
                    fny += fdy
                    ff = _WALL_Y
                    if i < ilo or i > ihi:
                        break
        if tb >= t1:
            return -1.0, -1, -1, _MISS
        if tnx <= tny:
            tj += sx
            tc = tnx
            tnx += dtx
            face = _WALL_X
            if tj < 0 or tj >= tcols:
                return -1.0, -1, -1, _MISS
        else:
            ti += sy
            tc = tny
            tny += dty
            face = _WALL_Y
            if ti < 0 or ti >= trows:
                return -1.0, -1, -1, _MISS


@njit(cache=True, parallel=True, fastmath=False)
def _shade(height, albedo, tilemax, tile, zmax, segs, sun, ambient, exposure, step_max, texel, shaded,
           lit):  # pragma: no cover - compiled
    """Cast shadows and Lambert-shaded top colour of the texel row segments (row, c0, c1), in place."""
    rows, cols = height.shape
    lx, ly, lz = sun[0], sun[1], sun[2]
    for s in prange(segs.shape[0]):
        r = segs[s, 0]
        for c in range(segs[s, 1], segs[s, 2]):
            h = height[r, c]
            g = 0.0
            n = 0
            if c + 1 < cols and abs(height[r, c + 1] - h) <= step_max:
                g += height[r, c + 1] - h
                n += 1
            if c > 0 and abs(h - height[r, c - 1]) <= step_max:
                g += h - height[r, c - 1]
                n += 1
            gx = g / (n * texel) if n > 0 else 0.0
            g = 0.0
            n = 0
            if r + 1 < rows and abs(height[r + 1, c] - h) <= step_max:
                g += height[r + 1, c] - h
                n += 1
            if r > 0 and abs(h - height[r - 1, c]) <= step_max:
                g += h - height[r - 1, c]
                n += 1
            gy = g / (n * texel) if n > 0 else 0.0
            ndl = (lz - gx * lx - gy * ly) / math.sqrt(gx * gx + gy * gy + 1.0)
            sunlit = 0
            if ndl > 0.0:
                hit = _trace(c + 0.5, r + 0.5, h + _SHADOW_LIFT, lx / texel, ly / texel, lz,
                             height, tilemax, tile, zmax)
                sunlit = 1 if hit[3] == _MISS else 0
            lit[r, c] = sunlit
            light = exposure * (ambient + (1.0 - ambient) * (ndl / lz) * sunlit)
            for k in range(3):
                shaded[r, c, k] = np.uint8(min(255.0, albedo[r, c, k] * light) + 0.5)


@njit(cache=True, parallel=True, fastmath=False)
def _frame(height, label, albedo, shaded, tilemax, tile, zmax, pyr_rgb, pyr_cov, lev_off, lev_rows,
           lev_cols, n_levels, rot, pos, fx, fy, cx, cy, nss, texel, sun, ambient, exposure, void,
           do_rgb, do_cov, depth, rgb, cov):  # pragma: no cover - compiled
    """Ray-cast one image: planar depth, box-integrated colour and/or class coverage per pixel."""
    hgt, wid = depth.shape
    ncls = pyr_cov.shape[1]
    ox, oy, oz = pos[0], pos[1], pos[2]
    lx, ly, lz = sun[0], sun[1], sun[2]
    # pixel edge vectors in {W} (m per unit planar depth), for one sub-ray
    eux, euy, euz = rot[0, 0] / (fx * nss), rot[1, 0] / (fx * nss), rot[2, 0] / (fx * nss)
    evx, evy, evz = rot[0, 1] / (fy * nss), rot[1, 1] / (fy * nss), rot[2, 1] / (fy * nss)
    perp = 1.0 / (math.sqrt(fx * fy) * nss * texel)  # texels per metre of depth, across a wall
    top_level = FIRST_LEVEL + n_levels - 1
    wmax = 4.0 * 2.0 ** top_level
    wsub = 1.0 / (nss * nss)
    for v in prange(hgt):
        for u in range(wid):
            a0 = (u - cx) / fx
            b0 = (v - cy) / fy
            dx = rot[0, 0] * a0 + rot[0, 1] * b0 + rot[0, 2]
            dy = rot[1, 0] * a0 + rot[1, 1] * b0 + rot[1, 2]
            dz = rot[2, 0] * a0 + rot[2, 1] * b0 + rot[2, 2]
            t, i, j, f = _trace(ox, oy, oz, dx / texel, dy / texel, dz, height, tilemax, tile, zmax)
            depth[v, u] = t if (_TOP <= f <= _WALL_Y) else np.nan
            if do_rgb:
                for k in range(3):
                    rgb[v, u, k] = 0.0
            if do_cov:
                for k in range(ncls):
                    cov[k, v, u] = 0.0
            for s in range(nss * nss):
                if nss > 1:
                    a = a0 + ((s % nss + 0.5) / nss - 0.5) / fx
                    b = b0 + ((s // nss + 0.5) / nss - 0.5) / fy
                    dx = rot[0, 0] * a + rot[0, 1] * b + rot[0, 2]
                    dy = rot[1, 0] * a + rot[1, 1] * b + rot[1, 2]
                    dz = rot[2, 0] * a + rot[2, 1] * b + rot[2, 2]
                    t, i, j, f = _trace(ox, oy, oz, dx / texel, dy / texel, dz, height, tilemax, tile, zmax)
                if not (_TOP <= f <= _WALL_Y):
                    if do_rgb:
                        for k in range(3):
                            rgb[v, u, k] += wsub * void[k]
                    if do_cov:
                        cov[0, v, u] += wsub
                    continue
                xc = ox + t * dx / texel
                yc = oy + t * dy / texel
                sx_ = 1 if dx > 0.0 else -1
                sy_ = 1 if dy > 0.0 else -1
                if f == _TOP:
                    # footprint on the horizontal plane of the hit: edges t (e - d e_z / d_z)
                    e1x = t * (eux - dx * euz / dz) / texel
                    e1y = t * (euy - dy * euz / dz) / texel
                    e2x = t * (evx - dx * evz / dz) / texel
                    e2y = t * (evy - dy * evz / dz) / texel
                    ax = abs(e1x) + abs(e2x)
                    ay = abs(e1y) + abs(e2y)
                    area = abs(e1x * e2y - e1y * e2x)
                    if ax * ay > 1e-30 and area > 1e-30:
                        k_ = math.sqrt(area / (ax * ay))
                        hx = 0.5 * min(ax * k_, wmax)
                        hy = 0.5 * min(ay * k_, wmax)
                    else:
                        hx = hy = 1e-6
                else:
                    # a wall: a box of the pixel's cross-section at the hit, pushed into the hit
                    # column by the share q of the pixel the wall fills (its image band, in pixels,
                    # capped at 1): q -> 0 for a low step seen from above (half roof, half ground),
                    # q = 1 for a facade seen from the side.
                    hx = hy = 0.5 * min(t * perp, wmax)
                    hn = math.sqrt(dx * dx + dy * dy)
                    q = 1.0
                    if dz < 0.0:
                        pi_, pj_ = (i, j - sx_) if f == _WALL_X else (i - sy_, j)
                        step = height[i, j]
                        if 0 <= pi_ < height.shape[0] and 0 <= pj_ < height.shape[1]:
                            step -= height[pi_, pj_]
                        q = min(1.0, step * hn / -dz / (2.0 * hx * texel))
                    if f == _WALL_X:  # push across the wall, into the column
                        xc += q * hx * sx_
                    else:
                        yc += q * hy * sy_
                wm = 2.0 * max(hx, hy)
                lev = 0
                if wm >= PYRAMID_FROM:
                    lev = min(math.floor(math.log2(wm / 2.0)), top_level)
                scale = 2.0 ** lev
                bx0 = (xc - hx) / scale
                bx1 = (xc + hx) / scale
                by0 = (yc - hy) / scale
                by1 = (yc + hy) / scale
                barea = (bx1 - bx0) * (by1 - by0)
                off = 0
                if lev == 0:
                    nr, nc = height.shape
                else:
                    nr, nc = lev_rows[lev - FIRST_LEVEL], lev_cols[lev - FIRST_LEVEL]
                    off = lev_off[lev - FIRST_LEVEL]
                cr = 0.0
                cg = 0.0
                cb = 0.0
                for ci in range(math.floor(by0), math.floor(by1) + 1):
                    wy_ = min(by1, ci + 1.0) - max(by0, float(ci))
                    if wy_ <= 0.0:
                        continue
                    for cj in range(math.floor(bx0), math.floor(bx1) + 1):
                        wx_ = min(bx1, cj + 1.0) - max(bx0, float(cj))
                        if wx_ <= 0.0:
                            continue
                        w = wx_ * wy_ / barea
                        if ci < 0 or ci >= nr or cj < 0 or cj >= nc:
                            cr += w * void[0]
                            cg += w * void[1]
                            cb += w * void[2]
                            if do_cov:
                                cov[0, v, u] += wsub * w
                        elif lev == 0:
                            cr += w * shaded[ci, cj, 0]
                            cg += w * shaded[ci, cj, 1]
                            cb += w * shaded[ci, cj, 2]
                            if do_cov:
                                cov[label[ci, cj], v, u] += wsub * w
                        else:
                            idx = off + ci * nc + cj
                            cr += w * pyr_rgb[idx, 0]
                            cg += w * pyr_rgb[idx, 1]
                            cb += w * pyr_rgb[idx, 2]
                            if do_cov:
                                for k in range(ncls):
                                    cov[k, v, u] += wsub * w * (pyr_cov[idx, k] / 255.0)
                if do_rgb:
                    if f != _TOP:
                        # the share q of the pixel that the wall fills shows the lit wall
                        nx = -1.0 if (f == _WALL_X and dx > 0.0) else (1.0 if f == _WALL_X else 0.0)
                        ny = -1.0 if (f == _WALL_Y and dy > 0.0) else (1.0 if f == _WALL_Y else 0.0)
                        ndl = nx * lx + ny * ly
                        sunlit = 0.0
                        if ndl > 0.0:
                            px = ox + t * dx / texel + 1e-4 * nx
                            py = oy + t * dy / texel + 1e-4 * ny
                            sh = _trace(px, py, oz + t * dz, lx / texel, ly / texel, lz, height,
                                        tilemax, tile, zmax)
                            sunlit = 1.0 if sh[3] == _MISS else 0.0
                        light = exposure * (ambient + (1.0 - ambient) * (ndl / lz) * sunlit)
                        cr = (1.0 - q) * cr + q * min(255.0, albedo[i, j, 0] * light)
                        cg = (1.0 - q) * cg + q * min(255.0, albedo[i, j, 1] * light)
                        cb = (1.0 - q) * cb + q * min(255.0, albedo[i, j, 2] * light)
                    rgb[v, u, 0] += wsub * cr
                    rgb[v, u, 1] += wsub * cg
                    rgb[v, u, 2] += wsub * cb
            if do_cov:
                tot = 0.0
                for k in range(ncls):
                    tot += cov[k, v, u]
                for k in range(ncls):
                    cov[k, v, u] /= tot


@njit(cache=True)
def _tile_max(height, tile, boxes, tilemax):  # pragma: no cover - compiled
    """Recompute ``tilemax`` over the tile x tile tiles that the texel boxes (r0, r1, c0, c1) touch."""
    rows, cols = height.shape
    for b in range(boxes.shape[0]):
        r0, r1, c0, c1 = boxes[b, 0], boxes[b, 1], boxes[b, 2], boxes[b, 3]
        for ti in range(r0 // tile, -(-r1 // tile)):
            for tj in range(c0 // tile, -(-c1 // tile)):
                m = height[ti * tile, tj * tile]
                for r in range(ti * tile, min((ti + 1) * tile, rows)):
                    for c in range(tj * tile, min((tj + 1) * tile, cols)):
                        m = max(m, height[r, c])
                tilemax[ti, tj] = m


@njit(cache=True)
def _changes(height, seen, boxes):  # pragma: no cover - compiled
    """Per texel box, in order: the tallest of the old and new heights where they differ (-1: none).

    ``seen`` (the heights the layers were made from) takes the new heights as the boxes are read, so
    a texel shared by two boxes counts for the first.
    """
    top = np.full(boxes.shape[0], -1.0)
    for b in range(boxes.shape[0]):
        m = -1.0
        for r in range(boxes[b, 0], boxes[b, 1]):
            for c in range(boxes[b, 2], boxes[b, 3]):
                now, before = height[r, c], seen[r, c]
                if now != before:
                    m = max(m, float(now), float(before))
                    seen[r, c] = now
        top[b] = m
    return top


@njit(cache=True)
def _pyramid(label, shaded, void, pyr_rgb, pyr_cov, lev_off, lev_rows, lev_cols, cells):  # pragma: no cover
    """Rebuild the pyramid cells above the sorted first-level cell keys ``cells`` (i * cols + j).

    The first level averages its f x f texels (void beyond the city), each higher level its 2 x 2
    children (void beyond the level), float32 colour summed in child order and uint8 class shares
    rounded half up.
    """
    f = 2**FIRST_LEVEL
    rows, cols = label.shape
    ncls = pyr_cov.shape[1]
    counts = np.zeros(ncls, dtype=np.int64)
    csum = np.zeros(ncls, dtype=np.int64)
    keys = cells
    void32 = np.float32(void)
    for lv in range(lev_rows.size):
        nc, off = lev_cols[lv], lev_off[lv]
        if lv > 0:
            pr, pc, poff = lev_rows[lv - 1], lev_cols[lv - 1], lev_off[lv - 1]
            parents = np.empty(keys.size, dtype=np.int64)
            for n in range(keys.size):
                parents[n] = (keys[n] // pc // 2) * nc + (keys[n] % pc) // 2
            keys = np.unique(parents)
        for n in range(keys.size):
            i, j = keys[n] // nc, keys[n] % nc
            idx = off + keys[n]
            if lv == 0:
                s0 = s1 = s2 = 0
                counts[:] = 0
                for r in range(i * f, i * f + f):
                    for c in range(j * f, j * f + f):
                        if r < rows and c < cols:
                            s0 += shaded[r, c, 0]
                            s1 += shaded[r, c, 1]
                            s2 += shaded[r, c, 2]
                            counts[label[r, c]] += 1
                        else:
                            s0 += void
                            s1 += void
                            s2 += void
                            counts[0] += 1
                pyr_rgb[idx, 0] = np.float32(s0 / (f * f))
                pyr_rgb[idx, 1] = np.float32(s1 / (f * f))
                pyr_rgb[idx, 2] = np.float32(s2 / (f * f))
                for k in range(ncls):
                    pyr_cov[idx, k] = (counts[k] * 255 + f * f // 2) // (f * f)
            else:
                a0 = a1 = a2 = np.float32(0.0)
                csum[:] = 0
                for di in range(2):
                    for dj in range(2):
                        ci, cj = 2 * i + di, 2 * j + dj
                        if ci < pr and cj < pc:
                            child = poff + ci * pc + cj
                            a0 += pyr_rgb[child, 0]
                            a1 += pyr_rgb[child, 1]
                            a2 += pyr_rgb[child, 2]
                            for k in range(ncls):
                                csum[k] += pyr_cov[child, k]
                        else:
                            a0 += void32
                            a1 += void32
                            a2 += void32
                            csum[0] += 255
                pyr_rgb[idx, 0] = a0 * np.float32(0.25)
                pyr_rgb[idx, 1] = a1 * np.float32(0.25)
                pyr_rgb[idx, 2] = a2 * np.float32(0.25)
                for k in range(ncls):
                    pyr_cov[idx, k] = (csum[k] + 2) // 4


# ------------------------------------------------------------------------------------------------
# Python side
# ------------------------------------------------------------------------------------------------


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
        _tile_max(city.height, TILE, np.array([[0, rows, 0, cols]], dtype=np.int64), self._tilemax)
        self._height_seen = city.height.copy()  # what the layers were made from (see update)
        self._zmax = float(self._tilemax.max()) + _ZMAX_MARGIN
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
        _shade(city.height, city.albedo, self._tilemax, self._tile, self._zmax, segs, self.sun,
               cfg.ambient, cfg.exposure, self._step_max, city.texel, self._shaded, self._lit)
        # the first-level cells the segments touch, then the pyramid above them
        f = 2**FIRST_LEVEL
        j0, j1 = segs[:, 1] // f, (segs[:, 2] - 1) // f + 1
        cells = _ranges((segs[:, 0] // f) * self._lev_cols[0] + j0, j1 - j0)
        mark = np.zeros(self._lev_rows[0] * self._lev_cols[0], dtype=bool)
        mark[cells] = True  # sorted, each once
        _pyramid(city.label, self._shaded, int(cfg.void_level), self._pyr_rgb, self._pyr_cov,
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
        top = _changes(self.city.height, self._height_seen, boxes)
        changed = top >= 0.0
        if changed.any():
            _tile_max(self.city.height, self._tile, boxes[changed], self._tilemax)
            self._zmax = float(self._tilemax.max()) + _ZMAX_MARGIN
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
        _frame(city.height, city.label, city.albedo, self._shaded, self._tilemax, self._tile, self._zmax,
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
