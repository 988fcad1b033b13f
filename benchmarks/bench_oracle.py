"""The oracle sensor on one 640 x 480 frame, and the descent GIF of a mission's 67 frames.

Oracle: ``OracleSegmenter.segment`` on a city-like (12, 480, 640) coverage (blocks of the common
classes, small objects scattered, mixed pixels at the edges) at 110 m, and its two compiled steps:
the blur (baseline in the same run: ``scipy.ndimage.gaussian_filter`` per covered class plane, the
filter it reproduces) and the degradation kernel (baseline: the same kernel on one thread); and the
cost of the ground-anchored fields (baseline: the same segment with ``persistence`` 0).
GIF: ``write_descent_gif`` of 67 city-like 160 x 214 thumbnails (the mission's size for a 640 x 480
camera); baseline: imageio's GIF writer, which quantises every frame on its own.

Run: ``python -m benchmarks oracle``.
"""

from __future__ import annotations

import io
import math
import tempfile
from pathlib import Path

import numba
import numpy as np

from benchmarks.harness import Results, best_time
from landsite.labels import NUM_CLASSES, label_id
from landsite.segmentation import oracle
from landsite.sensing.camera import BodyPose, Frame, Intrinsics, camera_to_world

ALTITUDE = 110.0
FRAMES = 67

#: (class, share of the blocks, block edge range in px at 2x): a city-like frame
_LAYOUT = (("road", 0.25, (20, 120)), ("sidewalk", 0.15, (10, 60)), ("building", 0.2, (40, 160)),
           ("grass", 0.12, (20, 100)), ("tree", 0.08, (8, 30)), ("plaza", 0.05, (20, 80)),
           ("vehicle", 0.1, (4, 10)), ("street_furniture", 0.04, (2, 5)), ("person", 0.01, (1, 3)))


def city_coverage(h: int = 480, w: int = 640, seed: int = 0) -> np.ndarray:
    """(C, h, w) float32 class coverage of a city-like frame, mixed at the block edges."""
    rng = np.random.default_rng(seed)
    lab = np.full((2 * h, 2 * w), label_id("road"), dtype=np.int64)
    names, shares, sizes = zip(*_LAYOUT, strict=True)
    for _ in range(1500):
        k = rng.choice(len(names), p=np.array(shares) / sum(shares))
        a, b = sizes[k]
        i, j = rng.integers(0, 2 * h), rng.integers(0, 2 * w)
        lab[i:i + rng.integers(a, b + 1), j:j + rng.integers(a, b + 1)] = label_id(names[k])
    one = (np.arange(NUM_CLASSES)[:, None, None] == lab[None]).astype(np.float32)
    return one.reshape(NUM_CLASSES, h, 2, w, 2).mean(axis=(2, 4))


def city_thumbs(n: int = FRAMES, h: int = 160, w: int = 214) -> list[np.ndarray]:
    """``n`` city-like RGB thumbnails: material blocks, shading and texture, each a new window."""
    rng = np.random.default_rng(1)
    materials = np.array([(90, 90, 95), (150, 150, 145), (170, 70, 50), (60, 130, 50), (30, 90, 30),
                          (200, 190, 160), (40, 70, 140), (230, 230, 230)], dtype=float)
    big = np.empty((3 * h, 3 * w, 3))
    big[:] = materials[0]
    for _ in range(900):
        i, j = rng.integers(0, 3 * h), rng.integers(0, 3 * w)
        big[i:i + rng.integers(4, 60), j:j + rng.integers(4, 60)] = materials[rng.integers(0, 8)]
    big *= np.linspace(0.8, 1.1, 3 * w)[None, :, None]
    big = np.clip(big + rng.normal(0.0, 6.0, big.shape), 0, 255).astype(np.uint8)
    out = []
    for k in range(n):
        step = 1 + k % 2
        i, j = (7 * k) % h, (11 * k) % w
        out.append(np.ascontiguousarray(big[i:i + h * step:step, j:j + w * step:step][:h, :w]))
    return out


class _Truth:
    def __init__(self, cov: np.ndarray) -> None:
        self.cov = cov

    def truth(self, frame: Frame) -> np.ndarray:
        return self.cov


def _oracle(results: Results) -> None:
    k = Intrinsics.from_hfov(640, 480, math.pi / 2)
    pose = BodyPose(500.0, 500.0, ALTITUDE)
    frame = Frame(np.zeros((480, 640, 3), np.uint8), np.full((480, 640), ALTITUDE, np.float32),
                  camera_to_world(pose), k, 0.0, ALTITUDE, pose, frame_id=3)
    seg = oracle.OracleSegmenter(_Truth(city_coverage()), seed=1)
    cov = seg._coverage(frame)
    sigma = seg.degradation(ALTITUDE)["blur_px"]
    out = np.empty_like(cov)

    def scipy_blur():
        from scipy import ndimage

        for c in np.flatnonzero(cov.reshape(NUM_CLASSES, -1).max(axis=1) > 0):
            ndimage.gaussian_filter(cov[c], sigma, output=out[c], mode="nearest", truncate=3.0)

    base = best_time(scipy_blur, repeat=5)
    results.add(f"scipy gaussian_filter per class plane, sigma {sigma:.2f} px", base)
    sec = best_time(lambda: oracle._blur(cov, sigma), repeat=5)
    results.add("oracle blur (compiled, parallel rows)", sec, baseline="scipy", baseline_seconds=base)

    blurred = oracle._blur(cov, sigma)
    rng = np.random.default_rng(0)
    factors = np.exp(0.35 * rng.standard_normal((NUM_CLASSES, 62, 82)))
    fallback = np.full(NUM_CLASSES, 1.0 / NUM_CLASSES)
    pscale = float(seg.cfg.patch_m) * k.fx / ALTITUDE  # the configured patches, in px
    fields = rng.standard_normal((2, math.ceil(479 / pscale) + 2, math.ceil(639 / pscale) + 2))
    anchored = rng.standard_normal((2, 480, 640))
    miss_t, false_t = np.full(NUM_CLASSES, -np.inf), np.full(NUM_CLASSES, -np.inf)
    miss_t[oracle._SURFACE_IDS], false_t[oracle._SURFACE_IDS] = -1.0, -1.2
    grown = np.empty((480, 640), np.float32)
    oracle._grown_hazards(blurred, oracle._IS_SMALL, oracle._IS_SURFACE, 0.5, 1, grown)

    def kernel():
        oracle._degrade_kernel(blurred, oracle._GROUP_OF, oracle._GROUP_SIZE, oracle._IS_SMALL, fallback,
                               0.5, 0.1, 0.015, factors, 8.0, 1.0, grown, True, fields, pscale, anchored,
                               True, 0.6, 0.8, miss_t, false_t, oracle._MISSED_AS, out)

    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        one = best_time(kernel, repeat=5)
    finally:
        numba.set_num_threads(threads)
    results.add("oracle degradation kernel, 1 thread", one)
    results.add(f"oracle degradation kernel, {threads} threads", best_time(kernel, repeat=5),
                baseline="1 thread", baseline_seconds=one)
    numba.set_num_threads(1)
    try:
        one = best_time(lambda: seg.segment(frame), repeat=5)
    finally:
        numba.set_num_threads(threads)
    results.add(f"oracle segment, 640 x 480 at {ALTITUDE:.0f} m, 1 thread", one,
                note=f"(x {FRAMES} frames: {one * FRAMES:.2f} s)")
    total = best_time(lambda: seg.segment(frame), repeat=5)
    results.add(f"oracle segment, 640 x 480 at {ALTITUDE:.0f} m, {threads} threads", total,
                baseline="1 thread", baseline_seconds=one,
                note=f"(x {FRAMES} frames: {total * FRAMES:.2f} s)")
    anew = oracle.OracleSegmenter(seg.truth_source, seg.cfg.model_copy(
        update={"persistence": [0.0] * len(seg.cfg.rate_altitudes)}), seed=1)
    drawn = best_time(lambda: anew.segment(frame), repeat=5)
    results.add(f"oracle segment without persistence, {threads} threads", drawn)
    results.add(f"oracle segment with persistence {seg.surface_rates(ALTITUDE)['persistence']:.2f} "
                f"(the ground-anchored fields), {threads} threads", total,
                baseline="without", baseline_seconds=drawn)


def _gif(results: Results) -> None:
    import imageio.v3 as iio
    from PIL import Image, ImageDraw

    from landsite.report.mission import CAPTION_PX, write_descent_gif

    thumbs = city_thumbs()
    captions = [f"#{n} level {n // 12 + 1} {200 - 2 * n} m  t={3 * n} s" for n in range(FRAMES)]

    def per_frame():  # the former writer: caption bars, then imageio quantising every frame
        frames = []
        for t, cap in zip(thumbs, captions, strict=True):
            canvas = Image.new("RGB", (t.shape[1], t.shape[0] + CAPTION_PX))
            canvas.paste(Image.fromarray(t), (0, CAPTION_PX))
            ImageDraw.Draw(canvas).text((3, 2), cap, fill=(255, 255, 255))
            frames.append(np.asarray(canvas))
        buf = io.BytesIO()
        iio.imwrite(buf, np.stack(frames), extension=".gif", duration=600, loop=0)

    base = best_time(per_frame, repeat=3)
    results.add(f"descent GIF, imageio per-frame palettes ({FRAMES} frames)", base)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "descent.gif"
        sec = best_time(lambda: write_descent_gif(path, thumbs, captions), repeat=3)
        got = iio.imread(path, index=None)[:, CAPTION_PX:, :, :3].astype(int)
        err = np.abs(got - np.stack(thumbs)).mean()
        results.add(f"descent GIF, one palette ({FRAMES} frames)", sec, baseline="imageio",
                    baseline_seconds=base, note=f"(mean abs error {err:.2f} levels)")


def main(results: Results) -> None:
    _oracle(results)
    _gif(results)
