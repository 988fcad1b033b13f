"""The compiled kernels of the embedded camera (:mod:`landsite.world.render`): the ray cast against
the height field, the sun's shadows and shading, the per-frame cast with area-integrated sampling,
the tile maxima that let a ray skip empty space, and the area-integration pyramid. Their method is
the render module's docstring; they take plain arrays and are called only by its :class:`Renderer`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

#: Edge (texels) of the tiles whose maximum height lets a ray skip empty space.
TILE = 16
#: Smallest pyramid level (cells of 2^2 = 4 x 4 texels); smaller footprints read texels directly.
FIRST_LEVEL = 2
#: Footprints (texels) from which the pyramid is used instead of the texels.
PYRAMID_FROM = 8.0
ZMAX_MARGIN = 0.01  # m above the tallest object where rays stop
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
def shade(height, albedo, tilemax, tile, zmax, segs, sun, ambient, exposure, step_max, texel, shaded,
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
def cast_frame(height, label, albedo, shaded, tilemax, tile, zmax, pyr_rgb, pyr_cov, lev_off, lev_rows,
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
def tile_max(height, tile, boxes, tilemax):  # pragma: no cover - compiled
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
def changed_boxes(height, seen, boxes):  # pragma: no cover - compiled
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
def fill_pyramid(label, shaded, void, pyr_rgb, pyr_cov, lev_off, lev_rows, lev_cols,
                 cells):  # pragma: no cover - compiled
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
