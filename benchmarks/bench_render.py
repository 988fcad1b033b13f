"""Ray-cast camera (landsite.world.render) on a 1 km x 1 km city-like height field at 0.25 m texels.

640 x 480, HFOV 90 deg, nadir at 50, 100 and 200 m (and one oblique view): the full capture
(area-integrated colour, shading, blur, noise) against a plain nadir ray cast measured in the same
run (one texel-by-texel DDA per pixel, point-sampled albedo, no tiles, no shading), plus the class
coverage of truth(), the per-city precompute and the peak memory. Run: ``python -m benchmarks render``.
"""

from __future__ import annotations

import math
import tempfile
import time

import numba
import numpy as np
from numba import njit, prange

from benchmarks.harness import Results, best_time, peak_rss_mib, peak_traced_mib
from landsite.config import RenderConfig
from landsite.grid import Grid
from landsite.labels import label_id
from landsite.sensing.camera import BodyPose, Intrinsics, Mount, camera_to_world
from landsite.world.city import City
from landsite.world.render import Renderer

SIZE_M = 1000.0
TEXEL = 0.25


def synthetic_city(seed: int = 0) -> City:
    """A quick city-like world: 100 m blocks between 15 m streets, 5-80 m buildings, street furniture
    and vehicles, textured albedo (numpy only; not the procedural city generator)."""
    rng = np.random.default_rng(seed)
    n = round(SIZE_M / TEXEL)
    g = Grid(0.0, 0.0, TEXEL, n, n)
    height = np.zeros((n, n), dtype=np.float32)
    label = np.full((n, n), label_id("road"), dtype=np.uint8)
    grey = np.full((n, n), 90, dtype=np.int16)
    block, street, walk = 400, 60, 12  # texels
    for b0 in range(0, n, block):
        for a0 in range(0, n, block):
            r0, r1 = b0 + street // 2, b0 + block - street // 2
            c0, c1 = a0 + street // 2, a0 + block - street // 2
            label[r0:r1, c0:c1] = label_id("sidewalk")
            grey[r0:r1, c0:c1] = rng.integers(110, 160)
            r0, r1, c0, c1 = r0 + walk, r1 - walk, c0 + walk, c1 - walk
            kind = rng.random()
            label[r0:r1, c0:c1] = label_id("plaza") if kind < 0.8 else label_id("grass")
            grey[r0:r1, c0:c1] = rng.integers(100, 170)
            if kind >= 0.8:
                continue
            for _ in range(rng.integers(4, 14)):
                h, w = rng.integers(30, 160, size=2)
                rr, cc = rng.integers(r0, max(r0 + 1, r1 - h)), rng.integers(c0, max(c0 + 1, c1 - w))
                height[rr:rr + h, cc:cc + w] = rng.uniform(5.0, 80.0)
                label[rr:rr + h, cc:cc + w] = label_id("building")
                grey[rr:rr + h, cc:cc + w] = rng.integers(70, 180)
    ground = height == 0
    rows, cols = np.nonzero(ground)
    pick = rng.choice(rows.size, size=8000, replace=False)
    for k, p in enumerate(pick):
        r, c = rows[p], cols[p]
        if label[r, c] == label_id("road"):
            sl = (slice(r, r + 8), slice(c, c + 18))
            hh, lab, gg = 1.5, label_id("vehicle"), rng.integers(30, 220)
        else:
            sl = (slice(r, r + 4), slice(c, c + 4))
            hh, lab, gg = 2.5, label_id("street_furniture"), rng.integers(60, 230)
        if k % 2 == 0 and np.all(height[sl] == 0):
            height[sl], label[sl], grey[sl] = hh, lab, gg
    tint = rng.integers(-12, 13, size=(n, n, 3), dtype=np.int16)
    albedo = np.clip(grey[..., None] + tint, 0, 255).astype(np.uint8)
    return City(g, height, label, albedo, seed=seed)


@njit(cache=True, parallel=True, fastmath=False)
def _plain_cast(height, albedo, hmax, rot, pos, fx, fy, cx, cy, depth, rgb):  # pragma: no cover
    """Baseline: one texel-by-texel DDA per pixel from the zmax plane, point-sampled albedo."""
    rows, cols = height.shape
    hgt, wid = depth.shape
    for v in prange(hgt):
        for u in range(wid):
            a, b = (u - cx) / fx, (v - cy) / fy
            dx = rot[0, 0] * a + rot[0, 1] * b + rot[0, 2]
            dy = rot[1, 0] * a + rot[1, 1] * b + rot[1, 2]
            dz = rot[2, 0] * a + rot[2, 1] * b + rot[2, 2]
            t = max(0.0, (hmax - pos[2]) / dz)
            x, y = pos[0] + t * dx, pos[1] + t * dy
            j, i = math.floor(x), math.floor(y)
            sx, sy = (1 if dx > 0 else -1), (1 if dy > 0 else -1)
            tnx = ((j + (sx > 0)) - pos[0]) / dx if dx != 0 else np.inf
            tny = ((i + (sy > 0)) - pos[1]) / dy if dy != 0 else np.inf
            tdx = abs(1.0 / dx) if dx != 0 else np.inf
            tdy = abs(1.0 / dy) if dy != 0 else np.inf
            depth[v, u] = np.nan
            rgb[v, u, 0] = rgb[v, u, 1] = rgb[v, u, 2] = 0
            while 0 <= i < rows and 0 <= j < cols:
                h = height[i, j]
                tn = min(tnx, tny)
                if pos[2] + t * dz <= h or pos[2] + tn * dz <= h:
                    depth[v, u] = max(t, (h - pos[2]) / dz)
                    for k in range(3):
                        rgb[v, u, k] = albedo[i, j, k]
                    break
                if tnx <= tny:
                    j += sx
                    t = tnx
                    tnx += tdx
                else:
                    i += sy
                    t = tny
                    tny += tdy


def main(results: Results) -> None:
    numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
    t0 = time.perf_counter()
    city = synthetic_city()
    gen_s = time.perf_counter() - t0
    print(f"synthetic city {city.grid.rows} x {city.grid.cols} texels in {gen_s:.1f} s "
          f"(tallest {city.height.max():.1f} m)", flush=True)
    small = City(Grid(0.0, 0.0, TEXEL, 64, 64), city.height[:64, :64].copy(), city.label[:64, :64].copy(),
                 city.albedo[:64, :64].copy())
    Renderer(small).render(camera_to_world(BodyPose(8.0, 8.0, 100.0)), Intrinsics.from_hfov(8, 6, 1.0),
                           np.random.default_rng(0))  # compile / load the kernels
    holder = {}
    t0 = time.perf_counter()
    mem = peak_traced_mib(lambda: holder.setdefault("r", Renderer(city, RenderConfig())))
    pre_s = time.perf_counter() - t0
    renderer = holder["r"]
    results.add("render: Renderer precompute (shadows, shading, pyramid)", pre_s, memory_mib=mem,
                note=f"{city.grid.rows}x{city.grid.cols} texels; traced peak")
    with tempfile.TemporaryDirectory() as cache:
        Renderer(city, RenderConfig(), cache_dir=cache)  # computes and writes the layers
        cached = best_time(lambda: Renderer(city, RenderConfig(), cache_dir=cache), repeat=3)
    results.add("render: Renderer from its layer cache", cached, baseline="precompute",
                baseline_seconds=pre_s, note="hash of the city + read of the cached layers")
    k = Intrinsics.from_hfov(640, 480, math.radians(90.0))
    rng = np.random.default_rng(1)
    g = city.grid
    hmax = float(city.height.max()) + 0.01
    poses = {alt: camera_to_world(BodyPose(503.3, 497.1, alt, yaw=0.3)) for alt in (50.0, 100.0, 200.0)}
    plain_s = {}
    for alt, t in poses.items():
        depth = np.empty((k.height, k.width), dtype=np.float32)
        rgb = np.empty((k.height, k.width, 3), dtype=np.uint8)
        pos = np.array([(t[0, 3] - g.x0) / TEXEL, (t[1, 3] - g.y0) / TEXEL, t[2, 3]])
        scaled = np.ascontiguousarray(t[:3, :3])
        scaled[:2] /= TEXEL  # x, y of the ray in texels per metre of depth

        def plain(scaled=scaled, pos=pos, depth=depth, rgb=rgb):
            _plain_cast(city.height, city.albedo, hmax, scaled, pos, k.fx, k.fy, k.cx, k.cy, depth, rgb)

        base = plain_s[alt] = best_time(plain, repeat=5)
        results.add(f"render: plain nadir ray cast {alt:.0f} m (baseline)", base)
        full = best_time(lambda t=t: renderer.render(t, k, rng), repeat=5)
        results.add(f"render: capture {alt:.0f} m, area-integrated", full, target=0.250,
                    baseline="plain", baseline_seconds=base)
        geo = best_time(lambda t=t: renderer.depth(t, k), repeat=5)
        results.add(f"render: depth only {alt:.0f} m (tiled traversal)", geo, baseline="plain",
                    baseline_seconds=base)
        cov = best_time(lambda t=t: renderer.coverage(t, k), repeat=5)
        results.add(f"render: coverage (truth) {alt:.0f} m", cov, baseline="plain", baseline_seconds=base)
        both = best_time(lambda t=t: renderer.render_with_coverage(t, k, rng), repeat=5)
        results.add(f"render: capture + coverage in one cast {alt:.0f} m", both,
                    baseline="capture, then coverage", baseline_seconds=full + cov)
    t = camera_to_world(BodyPose(503.3, 497.1, 100.0, yaw=0.3), Mount(pitch=math.radians(30.0)))
    obl = best_time(lambda: renderer.render(t, k, rng), repeat=5)
    results.add("render: capture 100 m, camera pitched 30 deg", obl, target=0.250)
    # 50 vehicles (4.5 m x 2 m x 1.5 m) appear, then leave: each call refreshes 50 boxes that changed
    boxes = [(int(r), int(r) + 8, int(c), int(c) + 18)
             for r, c in np.random.default_rng(2).integers(0, 3980, size=(50, 2))]
    saved = [city.height[r0:r1, c0:c1].copy() for r0, r1, c0, c1 in boxes]
    state = {"on": False}

    def move():
        for (r0, r1, c0, c1), h in zip(boxes, saved, strict=True):
            city.height[r0:r1, c0:c1] = h if state["on"] else np.maximum(h, 1.5)
        state["on"] = not state["on"]
        renderer.update(boxes)
        return renderer.lit  # the layers are refreshed lazily, before the next cast or read

    upd = best_time(move, repeat=4)
    results.add("render: update after 50 vehicles moved", upd, note=f"{upd / 50 * 1e3:.2f} ms per box")
    results.add("render: peak RSS of the process (1 renderer)", 0.0, memory_mib=peak_rss_mib())
    holder.clear()
    renderer = None  # free the first renderer's layers before building the supersampled one
    ss2 = Renderer(city, RenderConfig(supersample=2))
    for alt, t in poses.items():
        sup = best_time(lambda t=t: ss2.render(t, k, rng), repeat=3)
        results.add(f"render: capture {alt:.0f} m, 2x2 supersampled", sup, baseline="plain",
                    baseline_seconds=plain_s[alt])
