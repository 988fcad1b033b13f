"""The oracle segmenter (landsite.segmentation.oracle): truth degraded like a net at altitude."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from landsite.belief import BeliefGrid
from landsite.config import ConfigError, OracleConfig, load_config
from landsite.errors import InputError, SimulatorError
from landsite.grid import Grid
from landsite.labels import NUM_CLASSES, label_id
from landsite.levels import Rates
from landsite.segmentation.oracle import (
    _GROUP_OF,
    _GROUP_SIZE,
    _IS_SMALL,
    _IS_SURFACE,
    _MISSED_AS,
    GROUPS,
    SMALL_OBJECTS,
    SURFACES,
    OracleSegmenter,
    _blur,
    _degrade_kernel,
    _field_key,
    _ground_fields,
    _grown_hazards,
    _node_normal,
    _quantile,
    confusion_matrix,
)
from landsite.sensing.camera import BodyPose, Frame, Intrinsics, camera_to_world
from landsite.sensing.ledger import LevelLedger
from landsite.sensing.trials import count_cells, pixel_fitness
from landsite.world.city import City
from landsite.world.render import Renderer

SIDEWALK, ROAD, FURNITURE = label_id("sidewalk"), label_id("road"), label_id("street_furniture")
TEXEL = 0.25
#: Step 3 (overlooked, grown and missed hazards) off: the oracle of the other steps alone.
NO_RATES = {"spread_m": [0.0] * 6, "persistence": [0.0] * 6,
            **{f"{k}_{n}": [0.0] * 6 for k in ("miss", "false") for n in SURFACES}}
WITHOUT_STEP_3 = OracleConfig(**NO_RATES)
# 640 px over 90 deg has fx = 320 px; a 64 x 64 crop of that camera keeps its GSD (h / 320)
K64 = Intrinsics(320.0, 320.0, 31.5, 31.5, 64, 64)


class RenderedTruth:
    """The truth source of the embedded simulator: the ray-cast renderer's per-pixel class coverage."""

    def __init__(self, city: City) -> None:
        self.renderer = Renderer(city)

    def truth(self, frame: Frame) -> np.ndarray:
        return self.renderer.coverage(frame.t_world_camera, frame.intrinsics)

    def capture(self, x: float, y: float, h: float, frame_id: int, k: Intrinsics = K64) -> Frame:
        """A nadir frame with the renderer's depth (booth tops are nearer than the ground)."""
        f = nadir(x, y, h, frame_id, k)
        depth = self.renderer.depth(f.t_world_camera, k)
        return nadir(x, y, h, frame_id, k, depth=depth)


def nadir(x: float, y: float, h: float, frame_id: int, k: Intrinsics = K64, rgb=None, depth=None) -> Frame:
    pose = BodyPose(x, y, h)
    rgb = np.zeros((k.height, k.width, 3), np.uint8) if rgb is None else rgb
    depth = np.full((k.height, k.width), h, np.float32) if depth is None else depth
    return Frame(rgb, depth, camera_to_world(pose), k, float(frame_id), h, pose, frame_id=frame_id)


def booth_city(n_side: int = 6, spacing: float = 16.0, seed: int = 1):
    """A sidewalk plaza with n_side^2 phone booths (1 x 1 x 2.5 m, street furniture), each with its
    centre at a random place inside a chosen 2 m cell, so it covers 1/4 to all of that cell."""
    size = n_side * spacing + 32.0
    tg = Grid(0.0, 0.0, TEXEL, int(size / TEXEL), int(size / TEXEL))
    label = np.full(tg.shape, SIDEWALK, np.uint8)
    height = np.zeros(tg.shape, np.float32)
    rng = np.random.default_rng(seed)
    cells = []
    for a in range(n_side):
        for b in range(n_side):
            ci, cj = int((16.0 + a * spacing) / 2), int((16.0 + b * spacing) / 2)
            bx, by = cj * 2 + rng.uniform(0.0, 2.0), ci * 2 + rng.uniform(0.0, 2.0)
            j0, i0 = round((bx - 0.5) / TEXEL), round((by - 0.5) / TEXEL)
            label[i0:i0 + 4, j0:j0 + 4] = FURNITURE
            height[i0:i0 + 4, j0:j0 + 4] = 2.5
            cells.append((ci, cj))
    city = City(tg, height, label, np.zeros((*tg.shape, 3), np.uint8))
    return city, Grid(0.0, 0.0, 2.0, int(size / 2), int(size / 2)), cells


# ------------------------------------------------------------------------------- figure 14


@pytest.mark.slow
def test_phone_booths_are_seen_at_20_m_and_lost_at_150_m():
    # GIVEN 36 phone-booth cells (the paper used 31) and one nadir frame over each at each level
    city, grid, cells = booth_city()
    world = RenderedTruth(city)
    oracle = OracleSegmenter(world, WITHOUT_STEP_3, seed=7)  # the fitted misses apart (step 3)
    ledger = LevelLedger(grid, [150.0, 20.0], tolerance=3.0, n_min_fraction=0.5, rho=0.99)
    rates = [Rates(0.0, 0.9, 0.6), Rates(0.3, 0.95, 0.05)]
    belief = BeliefGrid(np.full(grid.shape, 2.0), np.full(grid.shape, 2.0), n_max=2)
    fid = 0
    for n, h in enumerate((150.0, 20.0)):
        for ci, cj in cells:
            frame = world.capture(cj * 2 + 1.0, ci * 2 + 1.0, h, fid)
            ledger.add_view(frame, count_cells(frame, oracle.segment(frame), grid), n)
            fid += 1
        trials = ledger.close_level()
        r = rates[trials.level]
        belief.apply_trials(trials.cells, trials.outcomes, r.theta, r.hit, r.false_alarm)
    flat = np.array([ci * grid.cols + cj for ci, cj in cells])
    passed = {}
    for level in (0, 1):
        trials = ledger.trials(level)
        k = np.searchsorted(trials.cells, flat)
        assert np.array_equal(trials.cells[k], flat)  # every booth cell got its trial
        passed[level] = trials.outcomes[k].mean()
    # THEN at 150 m most booth cells look fit (>= 60 %), at 20 m at least 90 % fail
    assert passed[0] >= 0.6
    assert 1.0 - passed[1] >= 0.9
    assert np.all(belief.trial_counts().reshape(-1)[flat] == 2)


def test_clean_sidewalk_passes_and_road_fails_at_every_level():
    tg = Grid(0.0, 0.0, TEXEL, 400, 400)
    label = np.full(tg.shape, SIDEWALK, np.uint8)
    label[:, 200:] = ROAD  # x >= 50 m is road
    city = City(tg, np.zeros(tg.shape, np.float32), label, np.zeros((*tg.shape, 3), np.uint8))
    grid = Grid(0.0, 0.0, 2.0, 50, 50)
    world = RenderedTruth(city)
    oracle = OracleSegmenter(world, WITHOUT_STEP_3, seed=3)  # the fitted misses apart (step 3)
    k = Intrinsics(320.0, 320.0, 127.5, 127.5, 256, 256)  # 16 m across at 20 m
    for n, h in enumerate((20.0, 60.0, 120.0, 200.0)):
        frame = world.capture(50.0, 50.0, h, n, k=k)
        counts = count_cells(frame, oracle.segment(frame), grid)
        ok = counts.n_p > 0.99 * counts.n_pc
        i, j = np.divmod(counts.cells, grid.cols)
        x = j * 2.0  # west edge of the cell; the road starts at x = 50 m
        full = (counts.n_pc >= 0.9 * (2.0 * 320.0 / h) ** 2) & (i >= 2) & (i < 48)  # off the city edge
        side, road = full & (x >= 4.0) & (x <= 44.0), full & (x >= 54.0) & (x < 94.0)
        assert side.sum() >= 2 and road.sum() >= 2
        assert ok[side].mean() >= 0.9, h
        assert not ok[road].any(), h


# ------------------------------------------------------------------------------- interface


class ConstantTruth:
    """Truth of one fixed array, whatever the frame (checks P depends on truth, not the Frame)."""

    def __init__(self, cov: np.ndarray) -> None:
        self.cov = cov

    def truth(self, frame: Frame) -> np.ndarray:
        return self.cov


def _mixed_cov(h: int = 64, w: int = 64, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lab = rng.integers(0, NUM_CLASSES, (h // 8, w // 8)).repeat(8, 0).repeat(8, 1)
    return (np.arange(NUM_CLASSES)[:, None, None] == lab[None]).astype(np.float32)


def test_output_is_float32_probabilities_and_deterministic_per_seed():
    oracle = OracleSegmenter(ConstantTruth(_mixed_cov()), seed=11)
    p = oracle.segment(nadir(0.0, 0.0, 80.0, 4))
    assert p.dtype == np.float32 and p.shape == (NUM_CLASSES, 64, 64) and p.flags.c_contiguous
    assert np.all(p >= 0) and np.allclose(p.sum(axis=0), 1.0, atol=1e-5)
    again = OracleSegmenter(ConstantTruth(_mixed_cov()), seed=11).segment(nadir(0.0, 0.0, 80.0, 4))
    assert np.array_equal(p, again)
    other_seed = OracleSegmenter(ConstantTruth(_mixed_cov()), seed=12).segment(nadir(0.0, 0.0, 80.0, 4))
    other_frame = oracle.segment(nadir(0.0, 0.0, 80.0, 5))
    assert not np.array_equal(p, other_seed) and not np.array_equal(p, other_frame)


def test_it_never_reads_truth_from_the_frame():
    cov = _mixed_cov()
    oracle = OracleSegmenter(ConstantTruth(cov), seed=2)
    clean = oracle.segment(nadir(5.0, 5.0, 60.0, 3))
    rng = np.random.default_rng(0)
    garbage = nadir(5.0, 5.0, 60.0, 3, rgb=rng.integers(0, 256, (64, 64, 3), dtype=np.uint8))
    assert np.array_equal(oracle.segment(garbage), clean)
    # the depth only says where on the ground the persistent patches are: without persistence,
    # garbage depth changes nothing either
    anew = OracleSegmenter(ConstantTruth(cov), OracleConfig(persistence=[0.0] * 6), seed=2)
    garbage = nadir(5.0, 5.0, 60.0, 3, rgb=garbage.rgb,
                    depth=rng.uniform(1.0, 500.0, (64, 64)).astype(np.float32))
    assert np.array_equal(anew.segment(garbage), anew.segment(nadir(5.0, 5.0, 60.0, 3)))
    assert np.array_equal(cov, _mixed_cov())  # and it leaves its source's array alone
    assert not any("truth" in name or "label" in name for name in vars(garbage))


def test_without_degradation_it_returns_the_confused_coverage():
    # no blur, noise or confusion: P is the coverage itself (floored at 1e-6, renormalised)
    flat = dict(blur_px=[0.0], confusion_within=[0.0], confusion_between=[0.0], noise=[0.0], **NO_RATES)
    cfg = OracleConfig(altitudes=[50.0], detect_coverage=0.01, **flat)
    cov = _mixed_cov()
    p = OracleSegmenter(ConstantTruth(cov), cfg).segment(nadir(0.0, 0.0, 50.0, 0))
    assert np.allclose(p, cov, atol=2e-5)
    # confusion only: P = M^T coverage, as confusion_matrix states it
    cfg = OracleConfig(altitudes=[50.0], detect_coverage=0.01, blur_px=[0.0], noise=[0.0],
                       confusion_within=[0.2], confusion_between=[0.05], **NO_RATES)
    p = OracleSegmenter(ConstantTruth(cov), cfg).segment(nadir(0.0, 0.0, 50.0, 0))
    m = confusion_matrix(0.2, 0.05)
    assert np.allclose(p, np.tensordot(m.T, cov, axes=1), atol=2e-5)


def test_confusion_matrix_groups():
    m = confusion_matrix(0.2, 0.06)
    assert np.allclose(m.sum(axis=1), 1.0)
    road, side, plaza, grass = (label_id(n) for n in ("road", "sidewalk", "plaza", "grass"))
    assert m[road, road] == pytest.approx(0.74)
    assert m[road, side] == pytest.approx(0.1) and m[road, plaza] == pytest.approx(0.1)
    assert m[road, grass] == pytest.approx(0.06 / 9)
    water = label_id("water")
    assert m[water, water] == pytest.approx(0.94)  # alone in its group: keeps the within share
    from landsite.labels import BY_NAME

    assert sorted(c for g in GROUPS for c in g) == sorted(BY_NAME)  # every label in one group
    with pytest.raises(InputError, match="confusion"):
        confusion_matrix(0.6, 0.0)


def test_small_objects_fade_into_their_surface():
    # a 1 m phone booth at 150 m (2 px across) fades into the sidewalk; at 20 m it stays
    city, _, cells = booth_city(n_side=1)
    world = RenderedTruth(city)
    oracle = OracleSegmenter(world, WITHOUT_STEP_3, seed=0)
    ci, cj = cells[0]
    for h, seen in ((150.0, False), (20.0, True)):
        frame = world.capture(cj * 2 + 1.0, ci * 2 + 1.0, h, 0)
        p = oracle.segment(frame)
        assert bool(p[FURNITURE].max() > 0.5) == seen, h
        assert bool(pixel_fitness(p).min() < 0.5) == seen, h


def test_bad_truth_and_bad_arguments():
    frame = nadir(0.0, 0.0, 50.0, 0)
    with pytest.raises(SimulatorError, match="shape"):
        OracleSegmenter(ConstantTruth(np.zeros((NUM_CLASSES, 10, 10), np.float32))).segment(frame)
    bad = _mixed_cov()
    bad[0, 0, 0] = np.nan
    with pytest.raises(SimulatorError, match="NaN"):
        OracleSegmenter(ConstantTruth(bad)).segment(frame)
    empty = OracleSegmenter(ConstantTruth(np.zeros((NUM_CLASSES, 64, 64), np.float32))).segment(frame)
    assert np.all(empty.argmax(axis=0) == label_id("void"))  # nothing hit: void
    with pytest.raises(InputError, match="truth"):
        OracleSegmenter(object())
    with pytest.raises(InputError, match="seed"):
        OracleSegmenter(ConstantTruth(bad), seed=-1)
    with pytest.raises(InputError, match="frame ids"):
        OracleSegmenter(ConstantTruth(_mixed_cov())).segment(nadir(0.0, 0.0, 50.0, -3))


def test_config_lists_are_checked():
    with pytest.raises(ConfigError, match="oracle.noise has 2 values but oracle.altitudes has 5"):
        load_config(overrides={"oracle": {"noise": [0.1, 0.2]}})
    with pytest.raises(ConfigError, match="strictly increasing"):
        load_config(overrides={"oracle": {"altitudes": [50.0, 20.0, 100.0, 150.0, 200.0]}})
    with pytest.raises(ConfigError, match="out of range"):
        load_config(overrides={"oracle": {"confusion_within": [0.1, 0.1, 0.1, 0.1, 0.9]}})
    oracle = OracleSegmenter(ConstantTruth(_mixed_cov()), load_config())
    d = oracle.degradation(125.0)
    c = OracleConfig()
    assert d["blur_px"] == pytest.approx((c.blur_px[2] + c.blur_px[3]) / 2)
    assert oracle.degradation(1000.0)["noise"] == c.noise[-1]


def test_full_camera_frame():
    # the default 640 x 480 camera: a real-size call works and is a distribution
    k = Intrinsics.from_hfov(640, 480, math.pi / 2)
    oracle = OracleSegmenter(ConstantTruth(_mixed_cov(480, 640)), seed=1)
    p = oracle.segment(nadir(0.0, 0.0, 100.0, 0, k=k))
    assert p.shape == (NUM_CLASSES, 480, 640) and np.allclose(p.sum(axis=0), 1.0, atol=1e-5)


# ------------------------------------------------------------------------------- compiled kernels


@settings(max_examples=60)
@given(h=st.integers(1, 24), w=st.integers(1, 24), sigma=st.floats(0.05, 6.0), seed=st.integers(0, 2**16))
def test_blur_is_scipys_gaussian_filter(h, w, sigma, seed):
    # nearest mode, truncate 3: also for sigma < 1 and images smaller than the kernel
    rng = np.random.default_rng(seed)
    cov = np.zeros((4, h, w), np.float32)
    cov[0] = rng.random((h, w))
    cov[1][rng.random((h, w)) < 0.1] = 1.0  # sparse: isolated pixels, often none in a row
    cov[2, 0, -1] = 0.5  # a corner pixel (edge replication)
    got = _blur(cov, sigma)
    assert got.dtype == np.float32 and got.shape == cov.shape
    for c in range(4):
        want = ndimage.gaussian_filter(cov[c], sigma, mode="nearest", truncate=3.0)
        np.testing.assert_allclose(got[c], want, rtol=0, atol=4 * np.finfo(np.float32).eps)
        assert np.all(got[c][want == 0] == 0)  # far from any coverage: exactly 0, as scipy
    assert not np.any(got[3])  # an empty plane stays empty
    assert _blur(cov, 0.0) is cov


def test_blur_of_a_real_size_frame_matches_scipy():
    cov = _mixed_cov(480, 640, seed=4)
    cov[:, 100:110, 200:203] = 0.25  # mixed pixels
    got = _blur(cov, 1.16)
    want = np.stack([ndimage.gaussian_filter(p, 1.16, mode="nearest", truncate=3.0) for p in cov])
    np.testing.assert_allclose(got, want, rtol=0, atol=4 * np.finfo(np.float32).eps)


def _unit_field(nodes, h, w, pscale):
    """A node field interpolated bilinearly to (h, w) pixels and rescaled to unit variance."""
    y, x = np.arange(h) / pscale, np.arange(w) / pscale
    i0, j0 = y.astype(int), x.astype(int)
    fy, fx = (y - i0)[:, None], (x - j0)[None, :]
    r0, r1 = nodes[i0], nodes[i0 + 1]
    z = ((1 - fy) * ((1 - fx) * r0[:, j0] + fx * r0[:, j0 + 1])
         + fy * ((1 - fx) * r1[:, j0] + fx * r1[:, j0 + 1]))
    return z / np.sqrt(((1 - fy) ** 2 + fy ** 2) * ((1 - fx) ** 2 + fx ** 2))


def _reference_degrade(cov, fallback, threshold, within, between, factors, scale, inv_t, grown=None,
                       fields=None, pscale=1.0, miss_t=None, false_t=None, anchored=None, share=0.0):
    """Steps 2-5 of the module docstring in plain NumPy (float64), for the compiled kernel to match."""
    a = cov.astype(np.float64)
    small = np.isin(np.arange(NUM_CLASSES), SMALL_OBJECTS)
    keep = np.where(small[:, None, None], np.clip((a - threshold) / 0.1 + 0.5, 0.0, 1.0), 1.0)
    lost = (a * (1.0 - keep)).sum(axis=0)
    kept = a * keep
    surf = kept[~small].sum(axis=0)
    own = kept[~small] * (lost / np.maximum(surf, 1e-300))  # in proportion to the pixel's surface
    frame = lost * fallback[~small, None, None]  # or to the frame's
    kept[~small] += np.where(surf >= 1e-3, own, frame)
    h, w = cov.shape[1:]
    if fields is not None:  # step 3
        z_miss, z_false = (_unit_field(fields[k], h, w, pscale) for k in (0, 1))
        if share > 0:  # mixed with the ground-anchored fields where they are known
            z_miss, z_false = (np.where(np.isnan(anchored[k]), z,
                                        math.sqrt(1 - share) * z + math.sqrt(share) * anchored[k])
                               for k, z in ((0, z_miss), (1, z_false)))
        land = _IS_SURFACE
        hazard = kept[~land].sum(axis=0)
        claims = land[:, None, None] & (kept >= 0.01) & (z_false[None] < false_t[:, None, None])
        claim = (kept * claims).sum(axis=0)
        over = claim > 0
        new = kept.copy()
        new[~land] = np.where(over, 0.0, kept[~land])
        new += np.where(over & claims, hazard * kept / np.where(over, claim, 1.0), 0.0)
        if grown is not None:
            g = ~over & (grown > hazard) & (hazard < 1.0)
            kf = np.where(g, np.maximum(1.0 - grown, 0.0) / np.where(g, 1.0 - hazard, 1.0), 1.0)
            for c in np.nonzero(land)[0]:
                moved = new[c] * (1.0 - kf)
                new[c] -= moved
                new[_MISSED_AS[c]] += moved
        for c in np.nonzero(land)[0]:
            missed = z_miss < miss_t[c]
            new[_MISSED_AS[c]] += np.where(missed, new[c], 0.0)
            new[c] = np.where(missed, 0.0, new[c])
        kept = new
    q = np.maximum(np.tensordot(confusion_matrix(within, between).T, kept, axes=1), 1e-6) ** inv_t
    y, x = np.arange(h) / scale, np.arange(w) / scale
    i0, j0 = y.astype(int), x.astype(int)
    fy, fx = (y - i0)[:, None], (x - j0)[None, :]
    rows0, rows1 = factors[:, i0], factors[:, i0 + 1]
    noise = ((1 - fy) * ((1 - fx) * rows0[:, :, j0] + fx * rows0[:, :, j0 + 1])
             + fy * ((1 - fx) * rows1[:, :, j0] + fx * rows1[:, :, j0 + 1]))
    p = q * noise
    return p / p.sum(axis=0)


def _seen_hazards(cov, threshold):
    a = cov.astype(np.float64)
    small = np.isin(np.arange(NUM_CLASSES), SMALL_OBJECTS)
    keep = np.where(small[:, None, None], np.clip((a - threshold) / 0.1 + 0.5, 0.0, 1.0), 1.0)
    return (a * keep)[~_IS_SURFACE].sum(axis=0)


@pytest.mark.parametrize(("threshold", "within", "between", "scale", "inv_t", "radius", "pscale", "rates",
                          "share"),
                         [(0.5, 0.1, 0.02, 8.0, 1.0, 0, 5.0, (0.0, 0.0), 0.0),
                          (0.3, 0.2, 0.04, 5.5, 1 / 1.7, 2, 3.3, (0.3, 0.2), 0.0),
                          (0.3, 0.2, 0.04, 5.5, 1 / 1.7, 2, 3.3, (0.3, 0.2), 0.4),
                          (0.6, 0.0, 0.0, 1.0, 2.0, 1, 0.7, (0.6, 0.5), 1.0)])
def test_degrade_kernel_is_the_documented_steps(threshold, within, between, scale, inv_t, radius, pscale,
                                                rates, share):
    rng = np.random.default_rng(5)
    h, w = 37, 53
    cov = rng.random((NUM_CLASSES, h, w)) ** 4
    cov[SMALL_OBJECTS] *= rng.uniform(0.0, 8.0, (len(SMALL_OBJECTS), h, w))  # faint to dominant
    pure = rng.random((h, w)) < 0.1  # pixels with small objects only: the frame's surface takes it
    cov[:, pure] = 0.0
    cov[SMALL_OBJECTS[0], pure] = rng.uniform(0.0, 1.0, int(pure.sum()))
    cov[SMALL_OBJECTS[1], pure] = 0.2
    cov = (cov / cov.sum(axis=0)).astype(np.float32)
    fallback = rng.random(NUM_CLASSES)
    fallback[SMALL_OBJECTS] = 0.0
    fallback /= fallback.sum()
    gh, gw = math.ceil((h - 1) / scale) + 2, math.ceil((w - 1) / scale) + 2
    factors = np.exp(0.4 * rng.standard_normal((NUM_CLASSES, gh, gw)))
    ph, pw = math.ceil((h - 1) / pscale) + 2, math.ceil((w - 1) / pscale) + 2
    fields = rng.standard_normal((2, ph, pw))
    miss_t, false_t = np.full(NUM_CLASSES, -np.inf), np.full(NUM_CLASSES, -np.inf)
    miss_t[_IS_SURFACE] = [_quantile(rates[0] * f) for f in (1.0, 0.5, 1.5)]
    false_t[_IS_SURFACE] = [_quantile(rates[1] * f) for f in (0.5, 1.0, 1.5)]
    grown = np.empty((h, w) if radius else (1, 1), np.float32)
    if radius:
        _grown_hazards(cov, _IS_SMALL, _IS_SURFACE, threshold, radius, grown)
        want = ndimage.maximum_filter(_seen_hazards(cov, threshold), size=2 * radius + 1, mode="nearest")
        np.testing.assert_allclose(grown, want, rtol=1e-6, atol=1e-7)  # the seen hazards, grown
    anchored = rng.standard_normal((2, h, w))
    anchored[:, rng.random((h, w)) < 0.1] = np.nan  # pixels that saw nothing keep the frame's field
    out = np.empty_like(cov)
    _degrade_kernel(cov, _GROUP_OF, _GROUP_SIZE, _IS_SMALL, fallback, threshold, within, between,
                    factors, scale, inv_t, grown, radius > 0, fields, pscale, anchored, share > 0,
                    math.sqrt(1 - share), math.sqrt(share), miss_t, false_t, _MISSED_AS, out)
    want = _reference_degrade(cov, fallback, threshold, within, between, factors, scale, inv_t,
                              grown.astype(np.float64) if radius else None, fields, pscale, miss_t, false_t,
                              anchored, share)
    np.testing.assert_allclose(out, want, rtol=2e-6, atol=1e-7)


def test_a_share_miss_of_the_surface_is_missed_in_patches():
    # a clean sidewalk seen from 100 m by an oracle that only misses (no blur, noise or confusion)
    only = {**NO_RATES, "blur_px": [0.0] * 5, "noise": [0.0] * 5, "confusion_within": [0.0] * 5,
            "confusion_between": [0.0] * 5}
    cov = np.zeros((NUM_CLASSES, 256, 256), np.float32)
    cov[SIDEWALK] = 1.0
    k = Intrinsics(320.0, 320.0, 127.5, 127.5, 256, 256)  # 80 m across at 100 m: 20 x 20 patches
    for miss in (0.1, 0.4):
        cfg = OracleConfig(**{**only, "miss_sidewalk": [miss] * 6})
        oracle = OracleSegmenter(ConstantTruth(cov), cfg, seed=1)
        road = np.array([(oracle.segment(nadir(0.0, 0.0, 100.0, n, k=k))[ROAD] > 0.5).mean()
                         for n in range(20)])
        # THEN that share of the pixels is read as road (20 frames of 400 patches), in patches:
        # the road pixels' neighbours are mostly road too
        assert abs(road.mean() - miss) < 0.03, (miss, road.mean())
        p = oracle.segment(nadir(0.0, 0.0, 100.0, 0, k=k))[ROAD] > 0.5
        assert (p[:, 1:] & p[:, :-1]).sum() >= 0.8 * p[:, 1:].sum()
    # a plaza is missed by its own rate, grass as tree; a road is never a missed surface
    assert _MISSED_AS[label_id("plaza")] == ROAD and _MISSED_AS[label_id("grass")] == label_id("tree")
    assert _MISSED_AS[ROAD] == -1


def test_overlooked_hazards_read_as_the_surface_and_seen_ones_grow():
    # a sidewalk with a 0.5 m road stripe across it, seen from 25 m (2 px/0.1 m: the stripe is 6.4 px)
    only = {**NO_RATES, "noise": [0.0] * 5, "confusion_within": [0.0] * 5, "confusion_between": [0.0] * 5}
    cov = np.zeros((NUM_CLASSES, 64, 64), np.float32)
    cov[SIDEWALK] = 1.0
    cov[SIDEWALK, :, 30:36], cov[ROAD, :, 30:36] = 0.0, 1.0
    frame = nadir(0.0, 0.0, 25.0, 0)
    unfit = pixel_fitness(OracleSegmenter(ConstantTruth(cov), OracleConfig(**only)).segment(frame)) < 0.5
    grown = OracleConfig(**{**only, "spread_m": [0.25] * 6})  # 3.2 px: 3 px each side
    wide = pixel_fitness(OracleSegmenter(ConstantTruth(cov), grown).segment(frame)) < 0.5
    assert unfit.sum(axis=1).tolist() == [6] * 64
    assert wide.sum(axis=1).tolist() == [12] * 64
    # overlooked in one patch over the whole frame (95 % of frames): the stripe's blurred edges read as
    # sidewalk and it is not grown; its middle stays road
    over = OracleConfig(**{**only, "spread_m": [0.25] * 6, "false_sidewalk": [0.95] * 6, "patch_m": 100.0})
    oracle = OracleSegmenter(ConstantTruth(cov), over, seed=4)
    narrow = [pixel_fitness(oracle.segment(nadir(0.0, 0.0, 25.0, n))) < 0.5 for n in range(20)]
    overlooked = [m for m in narrow if m.sum() < unfit.sum()]
    assert len(overlooked) >= 16
    assert all(m.sum() in (unfit.sum(), wide.sum()) for m in narrow if m.sum() >= unfit.sum())
    assert all(m[:, 32:34].all() and m.sum(axis=1).max() <= 4 for m in overlooked)


def test_the_fitted_rates_are_set_per_rate_altitude():
    c = OracleConfig()
    o = OracleSegmenter(ConstantTruth(_mixed_cov()), c)
    assert c.rate_altitudes == sorted(c.rate_altitudes)
    r = o.surface_rates(c.rate_altitudes[2])
    assert r["miss_plaza"] == c.miss_plaza[2] and r["false_grass"] == c.false_grass[2]
    assert o.surface_rates(1000.0)["spread_m"] == c.spread_m[-1]
    with pytest.raises(ConfigError, match="oracle.miss_grass has 2 values but oracle.rate_altitudes has 6"):
        load_config(overrides={"oracle": {"miss_grass": [0.1, 0.2]}})
    with pytest.raises(ConfigError, match="out of range"):
        load_config(overrides={"oracle": {"false_plaza": [0.1, 0.1, 0.1, 0.1, 0.1, 0.99]}})
    with pytest.raises(ConfigError, match="out of range"):
        load_config(overrides={"oracle": {"spread_m": [0.1, 0.1, 0.1, 0.1, 0.1, -0.1]}})
    with pytest.raises(ConfigError, match="strictly increasing"):
        load_config(overrides={"oracle": {"rate_altitudes": [25.0, 40.0, 40.0, 80.0, 100.0, 120.0]}})


def test_p_does_not_depend_on_the_thread_count():
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread only")
    k = Intrinsics.from_hfov(640, 480, math.pi / 2)  # big enough for the threads to overlap
    oracle = OracleSegmenter(ConstantTruth(_mixed_cov(480, 640)), seed=3)
    frame = nadir(0.0, 0.0, 120.0, 7, k=k)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = oracle.segment(frame)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        many = oracle.segment(frame)
    finally:
        numba.set_num_threads(before)
    assert np.array_equal(one, many)


# ------------------------------------------------------------------------------- persistence


def test_ground_nodes_are_independent_standard_normals_of_the_seed():
    key = _field_key(3)
    z = np.array([[_node_normal(key, k, i, j) for i in range(-60, 60) for j in range(-60, 60)]
                  for k in (0, 1)])
    # 14,400 nodes per field: mean 0 +- 0.03, sd 1 +- 0.02, the 10 % quantile where it belongs,
    # neighbours and the two fields uncorrelated
    assert np.abs(z.mean(axis=1)).max() < 0.03 and np.abs(z.std(axis=1) - 1).max() < 0.02
    assert np.abs((z < _quantile(0.1)).mean(axis=1) - 0.1).max() < 0.01
    grid = z[0].reshape(120, 120)
    assert abs(np.corrcoef(grid[:, 1:].ravel(), grid[:, :-1].ravel())[0, 1]) < 0.03
    assert abs(np.corrcoef(z[0], z[1])[0, 1]) < 0.03
    assert _node_normal(key, 0, -5, 7) == _node_normal(_field_key(3), 0, -5, 7)
    assert _node_normal(key, 0, -5, 7) != _node_normal(_field_key(4), 0, -5, 7)


def _ground_xy(frame):
    """(H, W) world x and y (m) of a nadir frame's pixels."""
    from landsite.sensing.camera import back_project_image

    p = back_project_image(frame.depth, frame.t_world_camera, frame.intrinsics)
    return p[..., 0], p[..., 1]


def test_ground_fields_are_the_same_on_the_same_ground_in_every_frame():
    # GIVEN two frames from 60 and 100 m, 7 m apart, and one seeing nothing in a corner
    k = Intrinsics(320.0, 320.0, 63.5, 63.5, 128, 128)
    a, b = nadir(0.0, 0.0, 60.0, 0, k=k), nadir(7.0, -3.0, 100.0, 5, k=k)
    key = _field_key(9)
    depth = b.depth.copy()
    depth[:10, :10] = np.nan
    b = nadir(7.0, -3.0, 100.0, 5, k=k, depth=depth)
    fa, fb = _ground_fields(a, 4.0, key), _ground_fields(b, 4.0, key)
    # THEN each is the nodes' bilinear interpolation at its pixels' ground points, with unit variance
    for f, frame in ((fa, a), (fb, b)):
        x, y = _ground_xy(frame)
        gy, gx = y / 4.0, x / 4.0
        i0, j0 = (np.floor(np.nan_to_num(g)).astype(int) for g in (gy, gx))  # NaN stays in ty, tx
        ty, tx = gy - i0, gx - j0
        node = np.vectorize(lambda k_, i, j: _node_normal(key, k_, i, j))
        for field in (0, 1):
            want = ((1 - ty) * ((1 - tx) * node(field, i0, j0) + tx * node(field, i0, j0 + 1))
                    + ty * ((1 - tx) * node(field, i0 + 1, j0) + tx * node(field, i0 + 1, j0 + 1)))
            want /= np.sqrt(((1 - ty) ** 2 + ty ** 2) * ((1 - tx) ** 2 + tx ** 2))
            np.testing.assert_allclose(f[field], want, rtol=1e-12, atol=1e-12)
    assert np.isnan(fb[:, :10, :10]).all() and np.isfinite(fb[:, 10:]).all()


def test_persistent_misses_stay_on_the_ground_and_keep_their_rate():
    # a clean sidewalk, an oracle that only misses (20 %), frames 0-19 all over the same ground from
    # 100 m (80 x 80 m at 256 x 256 px: 400 patches a frame)
    only = {**NO_RATES, "blur_px": [0.0] * 5, "noise": [0.0] * 5, "confusion_within": [0.0] * 5,
            "confusion_between": [0.0] * 5, "miss_sidewalk": [0.2] * 6}
    cov = np.zeros((NUM_CLASSES, 256, 256), np.float32)
    cov[SIDEWALK] = 1.0
    k = Intrinsics(320.0, 320.0, 127.5, 127.5, 256, 256)
    agree = {}
    for share in (0.0, 0.5, 1.0):
        cfg = OracleConfig(**{**only, "persistence": [share] * 6})
        # THEN the missed share is the rate at every persistence (a Gaussian copula; one frame of
        # each of 20 seeds, whose ground fields differ) ...
        rate = np.mean([OracleSegmenter(ConstantTruth(cov), cfg, seed=s).segment(
            nadir(0.0, 0.0, 100.0, 0, k=k))[ROAD] > 0.5 for s in range(20)])
        assert abs(rate - 0.2) < 0.03, (share, rate)
        # ... and the chance that a pixel missed in one frame is missed in the next grows with it:
        # 0.2 when drawn anew, 1 when the patches stay on the ground
        oracle = OracleSegmenter(ConstantTruth(cov), cfg, seed=2)
        road = np.array([oracle.segment(nadir(0.0, 0.0, 100.0, n, k=k))[ROAD] > 0.5 for n in range(20)])
        agree[share] = (road[1:] & road[:-1]).sum() / road[:-1].sum()
    assert abs(agree[0.0] - 0.2) < 0.03 and agree[1.0] == 1.0
    assert agree[0.0] + 0.15 < agree[0.5] < agree[1.0] - 0.15
    # at persistence 1 a frame 10 m east sees the same misses on the ground it shares
    oracle = OracleSegmenter(ConstantTruth(cov), OracleConfig(**{**only, "persistence": [1.0] * 6}), seed=2)
    a, b = nadir(0.0, 0.0, 100.0, 0, k=k), nadir(10.0, 0.0, 100.0, 1, k=k)
    ma, mb = oracle.segment(a)[ROAD] > 0.5, oracle.segment(b)[ROAD] > 0.5
    (xa, ya), (xb, yb) = _ground_xy(a), _ground_xy(b)
    # (rows run south at 0.3125 m a pixel: frame b's row v sees what frame a's row v - 32 sees)
    assert np.allclose(xb[32:], xa[:-32]) and np.allclose(yb[32:], ya[:-32])
    assert np.array_equal(mb[32:], ma[:-32]) and ma[:-32].any() and not ma[:-32].all()
    with pytest.raises(ConfigError, match="oracle.persistence value 1.5 is out of range"):
        load_config(overrides={"oracle": {"persistence": [1.5] * 6}})
    with pytest.raises(ConfigError, match="oracle.persistence has 2 values"):
        load_config(overrides={"oracle": {"persistence": [0.5, 0.5]}})


# ------------------------------------------------------------------------------- fitted to BiSeNet


def test_the_targets_are_bisenet_s_measured_rates_at_the_mission_levels():
    from landsite.experiments.calibration_data import GROUPS as RATE_GROUPS
    from landsite.experiments.oracle_fit import TARGETS_FILE, at_target_levels, load_targets

    t = load_targets()
    cfg = load_config()
    # measured at every default level, and at the 120 m above them
    assert t.groups == tuple(RATE_GROUPS) and list(t.altitudes) == [120.0, *cfg.mission.levels]
    assert sorted(t.altitudes) == OracleConfig().rate_altitudes  # one fitted value per level
    assert at_target_levels(cfg, t).mission.flown_levels() == list(t.altitudes)
    assert t.safe.min() > 10000 and t.unsafe.min() > 3000  # 24 cities
    assert "bisenet" in TARGETS_FILE.read_text(encoding="utf-8")


@pytest.mark.slow
def test_the_oracle_s_trial_rates_are_bisenet_s_on_a_check_city():
    # GIVEN a calibration city the fit never saw, flown at the targets' levels with the default oracle
    from landsite.experiments.calibration_data import collect_city, trial_rates
    from landsite.experiments.oracle_fit import at_target_levels, load_targets

    t = load_targets()
    views, _ = collect_city(at_target_levels(load_config(), t), 50999, "oracle", region_m=240.0)
    r = trial_rates(views)
    # THEN per group and level, its hit and false-alarm rates are BiSeNet's within 4 sigma of the two
    # counts, plus 0.08 for the spread between cities: the fit matches the rates pooled over cities,
    # and one city's rates spread around them by more than 0.03 (BiSeNet's too; docs/segmentation.md)
    checked = 0
    for name, got, n, want, n_b in (("hit", r.hit, r.safe, t.hit, t.safe),
                                    ("false alarm", r.false_alarm, r.unsafe, t.false_alarm, t.unsafe)):
        for g, group in enumerate(r.groups):
            for lv, alt in enumerate(r.altitudes):
                if n[g, lv] < 100:
                    continue
                p = want[g, lv]
                sigma = math.sqrt(p * (1 - p) / n[g, lv] + p * (1 - p) / n_b[g, lv])
                assert abs(got[g, lv] - p) <= 4 * sigma + 0.08, (name, group, alt, got[g, lv], p, n[g, lv])
                checked += 1
    assert checked >= 18


def _response(miss, false, noise=0.0, seed=0):
    """A synthetic oracle: per (G, L) cell, hit = 0.8 (1 - miss) and false alarm / hit = 0.1 + 0.5
    false, with trial counts of 10^4 (and optional noise on the hit, as between iterations)."""
    from landsite.experiments.calibration_data import TrialRates

    rng = np.random.default_rng(seed)
    hit = np.clip(0.8 * (1 - miss) + noise * rng.standard_normal(miss.shape), 0.0, 1.0)
    fa = np.clip(hit * (0.1 + 0.5 * false), 0.0, 1.0)
    n = np.full(miss.shape, 10_000, np.int64)
    return TrialRates(("a", "b", "c"), (120.0, 100.0, 80.0, 55.0, 40.0, 25.0), n,
                      np.round(hit * n).astype(np.int64), n, np.round(fa * n).astype(np.int64))


def test_the_fit_recovers_known_rates_and_returns_its_best_iterate(monkeypatch):
    # GIVEN a synthetic response of the two rates, and targets drawn from known rates
    from landsite.experiments import oracle_fit

    rng = np.random.default_rng(4)
    true_miss, true_false = rng.uniform(0.02, 0.3, (3, 6)), rng.uniform(0.05, 0.6, (3, 6))
    targets = _response(true_miss, true_false)
    targets = type(targets)(tuple(oracle_fit.GROUPS), targets.altitudes, *(
        getattr(targets, k) for k in ("safe", "safe_successes", "unsafe", "unsafe_successes")))
    order = np.argsort(targets.altitudes)
    back = np.argsort(order)

    def rates_of(cfg):
        return tuple(np.array([np.asarray(getattr(cfg, f"{kind}_{g}"))[back] for g in oracle_fit.GROUPS])
                     for kind in ("miss", "false"))

    calls = []
    monkeypatch.setattr(oracle_fit, "measure",
                        lambda cities, cfg: calls.append(1) or _response(*rates_of(cfg), noise=0.0))
    cfg, r, history = oracle_fit.fit([], targets, iterations=30, start=(np.zeros((3, 6)), np.zeros((3, 6))),
                                     log=lambda *_: None)
    # THEN the fit stops within its tolerance, at the rates that made the targets
    assert history[-1] <= 0.004 and len(calls) == len(history)
    miss, false = rates_of(cfg)
    assert np.allclose(miss, true_miss, atol=0.01) and np.allclose(false, true_false, atol=0.03)
    # and when the measurements are noisy, what it returns is the best iterate measured, not the last
    seeds = iter(range(1000))
    monkeypatch.setattr(oracle_fit, "measure",
                        lambda cities, cfg: _response(*rates_of(cfg), noise=0.03, seed=next(seeds)))
    cfg, r, history = oracle_fit.fit([], targets, iterations=8, log=lambda *_: None)
    worst = np.nanmax(np.abs(np.stack([r.hit - targets.hit, r.false_alarm - targets.false_alarm])))
    assert worst == pytest.approx(min(history))


def test_the_fit_reads_its_configuration_file(tmp_path):
    from landsite.experiments import oracle_fit

    with pytest.raises(ConfigError, match="missing.toml"):
        oracle_fit.main(["--config", str(tmp_path / "missing.toml")])
    bad = tmp_path / "bad.toml"
    bad.write_text("[oracle]\npersistence = [2.0, 0, 0, 0, 0, 0]\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="oracle.persistence value 2.0 is out of range"):
        oracle_fit.main(["--config", str(bad)])
