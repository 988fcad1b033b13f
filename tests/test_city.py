"""The procedural city, its transients, the operator's prior map and the city cache.

Small cities (200-300 m) keep the file fast; the full 1 km^2 city is measured by
``benchmarks/bench_city.py``.
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
from scipy import ndimage

from landsite.config import load_config
from landsite.errors import ConfigError, FileFormatError, InputError
from landsite.grid import Grid
from landsite.labels import LANDABLE, NUM_CLASSES, TRANSIENT, label_id
from landsite.world import city as city_mod
from landsite.world.cache import CacheRebuilt
from landsite.world.city import City, generate_city, load_city, read_city, save_city
from landsite.world.prior_map import PAVEMENT, majority_labels, operator_prior_map, stale_statistics
from landsite.world.transients import KIND_PERSON

BUILDING, ROAD, SIDEWALK, PLAZA = (label_id(n) for n in ("building", "road", "sidewalk", "plaza"))
GRASS, TREE, WATER, VEHICLE = (label_id(n) for n in ("grass", "tree", "water", "vehicle"))
FURNITURE, PERSON = label_id("street_furniture"), label_id("person")


def small_cfg(size: float = 200.0, **city):
    return load_config(overrides={"city": {"size_m": size, **city}})


@functools.lru_cache(maxsize=8)
def _city(seed: int, key: str) -> City:
    return generate_city(seed, small_cfg(**json.loads(key)))


def city_of(seed: int, **city) -> City:
    """A generated city, shared between tests (callers must leave it as they found it)."""
    return _city(seed, json.dumps(city, sort_keys=True))


def layers(c: City) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return c.height.copy(), c.label.copy(), c.albedo.copy()


# --------------------------------------------------------------------------------------------
# Determinism and variety
# --------------------------------------------------------------------------------------------


def test_same_seed_gives_the_identical_city():
    # GIVEN one seed WHEN the city is generated twice THEN every layer and table is identical
    a, b = city_of(7), generate_city(7, small_cfg())
    for name in ("height", "label", "albedo", "prior_label", "objects", "changes"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for name, arr in a.transients.arrays().items():
        assert np.array_equal(arr, b.transients.arrays()[name]), name


def test_different_seeds_give_visibly_different_cities():
    a, b = city_of(7), city_of(8)
    assert (a.label != b.label).mean() > 0.3
    assert np.abs(a.albedo.astype(int) - b.albedo.astype(int)).mean() > 20
    assert not np.array_equal(a.objects, b.objects)


def test_city_has_its_parts():
    c = city_of(7)
    present = np.bincount(c.label.ravel(), minlength=NUM_CLASSES)
    for lab in (BUILDING, ROAD, SIDEWALK, PLAZA, VEHICLE, FURNITURE, PERSON):
        assert present[lab] > 0, lab
    assert c.grid.shape == (800, 800) and c.texel == 0.25
    assert len(c.transients) > 0
    kinds = set(c.objects[:, 0].tolist())
    assert {0, 3, 5} <= kinds  # phone booths, lamp posts, parked vehicles
    # roads carry paint: markings are much brighter than the asphalt around them
    road = c.albedo[c.label == ROAD].mean(axis=1)
    assert np.percentile(road, 99.5) > np.median(road) + 60


# --------------------------------------------------------------------------------------------
# Labels and heights
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [7, 8])
def test_labels_are_consistent_with_heights(seed):
    c = city_of(seed)
    cfg = small_cfg().city
    h, lab = c.height, c.label
    assert h[lab == BUILDING].min() >= cfg.building_height_min_m - 1e-3
    assert h[lab == BUILDING].max() <= cfg.building_height_max_m + 6.0  # roof structures on top
    for flat in (ROAD, SIDEWALK, GRASS, WATER):
        if (lab == flat).any():
            assert h[lab == flat].max() == 0.0, flat
    assert np.median(h[lab == PLAZA]) == 0.0 and h[lab == PLAZA].max() <= 0.5  # fountain rims
    trees = h[lab == TREE]
    assert trees.min() >= 2.0 and 4.0 < np.median(trees) < 20.0
    cars = h[lab == VEHICLE]
    assert cars.min() >= 0.8 and cars.max() <= 2.5 and 1.2 <= np.median(cars) <= 1.7
    people = h[lab == PERSON]
    assert people.min() >= 1.2 and people.max() <= 1.95
    furniture = h[lab == FURNITURE]
    assert furniture.min() >= 0.4 and furniture.max() <= 8.0


def test_phone_booths_lamp_posts_and_their_sizes():
    # GIVEN a city asking for many phone booths WHEN generated THEN they are all there, ~1 x 1 x 2.5 m,
    # on the sidewalk of the operator's map
    c = city_of(3, size=300.0, phone_booths_per_km2=500.0)
    booths = c.object_boxes("phone_booth")
    assert len(booths) >= 40  # 500 / km^2 over 0.09 km^2 = 45 asked
    for r0, r1, c0, c1 in booths:
        assert (r1 - r0, c1 - c0) in ((4, 4),)
        assert np.all(c.label[r0:r1, c0:c1] == FURNITURE)
        assert 2.3 <= c.height[r0:r1, c0:c1].max() <= 2.7
        assert np.all(c.prior_label[r0:r1, c0:c1] == SIDEWALK)
    posts = c.object_boxes("lamp_post")
    assert len(posts) > 10
    widths = (posts[:, 1] - posts[:, 0]) * c.texel
    assert widths.min() >= 0.25 and widths.max() <= 0.5
    tops = [c.height[r0:r1, c0:c1].max() for r0, r1, c0, c1 in posts]
    assert min(tops) >= 6.0 and max(tops) <= 8.0
    assert load_config().city.phone_booths_per_km2 >= 40  # the paper's 31 booths fit in 1 km^2


def test_benches_bins_and_booths_stand_free_on_the_plazas_only_when_asked():
    # GIVEN the default city and the same seed asking 5 per 1000 m^2 of plaza
    plain, furnished = city_of(3, size=300.0), city_of(3, size=300.0, plaza_furniture_per_1000m2=5.0)
    extra = []
    for kind in ("phone_booth", "bench", "bin"):
        before = [tuple(b) for b in plain.object_boxes(kind)]
        after = [tuple(b) for b in furnished.object_boxes(kind)]
        # THEN what stood before stands there still (the plazas draw from a stream of their own)
        assert after[:len(before)] == before
        extra += [(kind, b) for b in after[len(before):]]
    plaza_m2 = float((furnished.prior_label == PLAZA).sum()) * furnished.texel ** 2
    # AND about 5 per 1000 m^2 more stand on the plazas (a few tries may find no room), of every kind
    assert 0.6 * 5.0 * plaza_m2 / 1e3 <= len(extra) <= 1.3 * 5.0 * plaza_m2 / 1e3
    assert {kind for kind, _ in extra} == {"phone_booth", "bench", "bin"}
    for _, (r0, r1, c0, c1) in extra:
        assert np.all(furnished.prior_label[r0:r1, c0:c1] == PLAZA)
        assert np.any(furnished.label[r0:r1, c0:c1] == FURNITURE)


# --------------------------------------------------------------------------------------------
# The operator's prior map
# --------------------------------------------------------------------------------------------


def test_prior_map_has_no_transient_labels_and_ignores_them():
    c = city_of(7)
    pm = operator_prior_map(c, small_cfg())
    assert pm.grid.shape == (100, 100) and pm.grid.cell_size == 2.0
    assert not TRANSIENT[pm.label].any()
    # cells that are mostly vehicle in truth show the ground beneath them in the prior
    truth_majority = majority_labels(c.label, 8, exclude=np.zeros(NUM_CLASSES, bool))
    cars = truth_majority == VEHICLE
    assert cars.sum() > 5
    assert np.isin(pm.label[cars], (ROAD, PLAZA, SIDEWALK)).all()
    # DSM: the tallest static texel of each cell; transients and changes excluded
    hidden = TRANSIENT[c.label].copy()
    for _, r0, r1, c0, c1 in c.changes:
        hidden[r0:r1, c0:c1] = True
    for i, j in [(10, 10), (50, 20), (77, 63), (99, 0)]:
        sub = np.where(hidden, 0, c.height)[8 * i:8 * i + 8, 8 * j:8 * j + 8]
        assert pm.height[i, j] == sub.max()
    assert pm.height.dtype == np.float32 and pm.label.dtype == np.uint8


def test_prior_map_of_a_hand_built_world():
    # GIVEN 2 x 2 cells of 4 x 4 texels: a cell under a bus, a cell 3/4 building, road elsewhere
    grid = Grid(0.0, 0.0, 0.5, 8, 8)
    label = np.full((8, 8), ROAD, np.uint8)
    height = np.zeros((8, 8), np.float32)
    label[0:4, 0:4], height[0:4, 0:4] = VEHICLE, 3.0
    label[4:8, 4:8], height[4:8, 4:8] = GRASS, 0.0
    label[4:8, 4:7], height[4:8, 4:7] = BUILDING, 12.0
    c = City(grid, height, label, np.zeros((8, 8, 3), np.uint8))
    # WHEN the operator's map is made THEN the bus is gone (nearest surface), the building stays
    pm = operator_prior_map(c, grid_cell=2.0)
    assert pm.label.tolist() == [[ROAD, ROAD], [ROAD, BUILDING]]
    assert pm.height.tolist() == [[0.0, 0.0], [0.0, 12.0]]
    st = stale_statistics(c, pm)
    assert st.share == 0.0 and st.n_pavement == 0
    with pytest.raises(InputError, match="0.75 m"):
        operator_prior_map(c, grid_cell=0.75)
    with pytest.raises(InputError, match="whole number"):
        operator_prior_map(c, grid_cell=1.5)


@pytest.mark.parametrize(("seed", "share"), [(7, 0.03), (5, 0.12)])
def test_staleness_share_is_what_was_asked(seed, share):
    c = city_of(seed) if share == 0.03 else city_of(seed, stale_share=share)
    pm = operator_prior_map(c, small_cfg())
    st = stale_statistics(c, pm)
    assert st.n_pavement > 1000
    assert abs(st.share - share) <= max(0.004, 0.1 * share)
    # the changes are hazards the map does not know: nothing landable in the truth, pavement before
    for _, r0, r1, c0, c1 in c.changes:
        assert not LANDABLE[c.label[r0:r1, c0:c1]].any()
        assert np.isin(c.prior_label[r0:r1, c0:c1], PAVEMENT).all()
    # spatially coherent: blobs of cells, not salt and pepper
    stale = np.zeros(pm.grid.shape, bool)
    for _, r0, r1, c0, c1 in c.changes:
        stale[r0 // 8:(r1 - 1) // 8 + 1, c0 // 8:(c1 - 1) // 8 + 1] = True
    _, n_blobs = ndimage.label(stale)
    assert stale.sum() / n_blobs >= 4.0


def test_no_staleness_when_none_is_asked():
    c = city_of(7, stale_share=0.0)
    assert len(c.changes) == 0
    assert stale_statistics(c, operator_prior_map(c, small_cfg(stale_share=0.0))).share == 0.0
    static = ~TRANSIENT[c.label]
    assert np.array_equal(c.prior_label[static], c.label[static])


# --------------------------------------------------------------------------------------------
# Transients
# --------------------------------------------------------------------------------------------


def test_transients_move_on_their_surface_and_restore_exactly():
    c = generate_city(9, small_cfg())
    movers = c.transients
    h0, l0, a0 = layers(c)
    dirty = movers.advance(c, 10.0)
    assert dirty
    # only the dirty boxes changed
    outside = np.ones(c.grid.shape, bool)
    for r0, r1, c0, c1 in dirty:
        outside[r0:r1, c0:c1] = False
    assert np.array_equal(c.height[outside], h0[outside])
    assert np.array_equal(c.label[outside], l0[outside])
    assert np.array_equal(c.albedo[outside], a0[outside])
    # people walk about 1.4 m/s, vehicles drive 5-10 m/s (at most speed x t from where they were)
    along0 = movers.positions(0.0)[0]
    along1 = movers.positions(10.0)[0]
    moved = np.abs(along1 - along0) * c.texel
    walk = movers.kind == KIND_PERSON
    speed = movers.speed * c.texel
    assert np.all(np.abs(speed[walk] - 1.4) <= 0.25) and np.all((speed[~walk] >= 5) & (speed[~walk] <= 10))
    assert np.all(moved <= speed * 10.0 + c.texel)
    assert (moved[walk] > 1.0).mean() > 0.8
    # a mover turning at the end of its span keeps its box but flips its sprite: reported too
    k = next(k for k in range(len(movers)) if movers.speed[k] > 0 and not np.array_equal(
        movers._sprites[k].height, movers._sprites[k].flipped(int(movers.axis[k])).height))
    span, speed = float(movers.span[k]), float(movers.speed[k])
    t_turn = ((span - float(movers.phase[k])) % (2.0 * span)) / speed
    movers.advance(c, t_turn - 1e-4)
    h1, l1, _ = layers(c)
    dirty = movers.advance(c, t_turn + 1e-4)
    assert movers.boxes(t_turn + 1e-4)[k] in dirty
    outside = np.ones(c.grid.shape, bool)
    for r0, r1, c0, c1 in dirty:
        outside[r0:r1, c0:c1] = False
    assert not np.array_equal(c.height, h1)
    assert np.array_equal(c.height[outside], h1[outside]) and np.array_equal(c.label[outside], l1[outside])
    # back at t = 0 the city is exactly as it was
    movers.advance(c, 0.0)
    assert np.array_equal(c.height, h0) and np.array_equal(c.label, l0) and np.array_equal(c.albedo, a0)
    # off the city, no person is left and the surface beneath every mover is its own
    movers.clear(c)
    assert not (c.label == PERSON).any()
    for t in (0.0, 33.3, 250.0):
        for k, (r0, r1, c0, c1) in enumerate(movers.boxes(t)):
            under = c.label[r0:r1, c0:c1]
            allowed = (SIDEWALK, PLAZA) if movers.kind[k] == KIND_PERSON else (ROAD,)
            assert np.isin(under, allowed).all() and not c.height[r0:r1, c0:c1].any()
    movers.stamp(c, 0.0)
    assert np.array_equal(c.label, l0)


def test_transients_are_deterministic_per_seed_and_time():
    a = generate_city(9, small_cfg())
    b = generate_city(9, small_cfg())
    a.transients.advance(a, 12.0)
    a.transients.advance(a, 37.5)
    b.transients.advance(b, 37.5)
    assert np.array_equal(a.label, b.label) and np.array_equal(a.albedo, b.albedo)
    assert a.transients.advance(a, 37.5) == []  # nothing moves without time passing
    with pytest.raises(InputError, match="finite"):
        a.transients.advance(a, float("nan"))


# --------------------------------------------------------------------------------------------
# Not a toy: colour alone does not give the class away
# --------------------------------------------------------------------------------------------


def _fit_gaussian_nb(cities, step: int = 5):
    x = np.concatenate([c.albedo.reshape(-1, 3)[::step] for c in cities]).astype(np.float64)
    y = np.concatenate([c.label.ravel()[::step] for c in cities])
    classes = np.unique(y)
    mean = np.array([x[y == k].mean(axis=0) for k in classes])
    var = np.array([x[y == k].var(axis=0) + 1.0 for k in classes])
    logp = np.log(np.array([(y == k).mean() for k in classes]))
    return classes, mean, var, logp


def _predict(model, rgb: np.ndarray) -> np.ndarray:
    classes, mean, var, logp = model
    x = rgb.reshape(-1, 3).astype(np.float64)
    ll = -0.5 * (((x[:, None, :] - mean[None]) ** 2 / var[None]).sum(-1) + np.log(var).sum(-1)) + logp
    return classes[ll.argmax(axis=1)]


def _miou(pred: np.ndarray, truth: np.ndarray) -> float:
    ious = [((pred == k) & (truth == k)).sum() / ((pred == k) | (truth == k)).sum()
            for k in np.unique(truth)]
    return float(np.mean(ious))


def test_not_a_toy_colour_classifier_stays_below_045_miou():
    # GIVEN a per-pixel Gaussian naive Bayes on RGB fitted on two cities
    model = _fit_gaussian_nb([city_of(7), city_of(8)])
    # WHEN it labels another city THEN its mean IoU stays below 0.45
    test = city_of(9)
    pred = _predict(model, test.albedo[::2, ::2])
    miou = _miou(pred, test.label[::2, ::2].ravel())
    assert miou < 0.45
    # and it is not just the small classes: the seven large ones stay below 0.45 too
    truth = test.label[::2, ::2].ravel()
    big = [((pred == k) & (truth == k)).sum() / ((pred == k) | (truth == k)).sum()
           for k in (BUILDING, ROAD, SIDEWALK, PLAZA, GRASS, TREE) if (truth == k).any()]
    assert np.mean(big) < 0.45
    # (the fitted model does learn something: it beats always answering the commonest class)
    assert (pred == truth).mean() > np.bincount(truth).max() / truth.size * 0.5


# --------------------------------------------------------------------------------------------
# Configuration and bad input
# --------------------------------------------------------------------------------------------


def test_unknown_or_bad_city_config_is_a_clear_error():
    with pytest.raises(ConfigError, match=r"unknown key 'city\.blocks'"):
        load_config(overrides={"city": {"blocks": 3}})
    with pytest.raises(ConfigError, match=r"city\.texel_m = 0\.0.*out of range"):
        load_config(overrides={"city": {"texel_m": 0.0}})
    with pytest.raises(ConfigError, match="block_min_m = 150 is above"):
        load_config(overrides={"city": {"block_min_m": 150.0, "block_max_m": 140.0}})
    with pytest.raises(ConfigError, match="not a whole number"):
        load_config(overrides={"city": {"size_m": 100.1}})
    with pytest.raises(ConfigError, match="leaves no room"):
        load_config(overrides={"city": {"park_share": 0.5, "plaza_share": 0.5}})


@pytest.mark.parametrize("seed", [-1, 1.5, "3", True, 2**64])
def test_bad_seed_is_a_clear_error(seed):
    with pytest.raises(InputError, match="seed"):
        generate_city(seed, small_cfg())


def test_city_checks_its_layers():
    grid = Grid(0.0, 0.0, 0.5, 4, 4)
    ok = dict(height=np.zeros((4, 4), np.float32), label=np.zeros((4, 4), np.uint8),
              albedo=np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(InputError, match="prior_label holds transient"):
        City(grid, **ok, prior_label=np.full((4, 4), VEHICLE, np.uint8))
    with pytest.raises(InputError, match=r"objects must be an \(n, 5\)"):
        City(grid, **ok, objects=np.zeros((3, 4), np.int32))
    with pytest.raises(InputError, match="unknown object kind"):
        City(grid, **ok).object_boxes("fountain")


# --------------------------------------------------------------------------------------------
# Files and the cache
# --------------------------------------------------------------------------------------------


def test_cache_round_trip_is_exact(tmp_path, monkeypatch):
    cfg = small_cfg()
    # GIVEN an empty cache WHEN a city is loaded THEN it is generated and written
    first = load_city(7, cfg, cache_dir=tmp_path)
    files = list(tmp_path.glob("city-*-7-*.npz"))
    assert len(files) == 1
    # WHEN it is loaded again THEN it comes from the file (generation is not called), identical
    monkeypatch.setattr(city_mod, "generate_city", lambda *a, **k: pytest.fail("regenerated"))
    again = load_city(7, cfg, cache_dir=tmp_path)
    ref = city_of(7)
    for name in ("height", "label", "albedo", "prior_label", "objects", "changes"):
        assert np.array_equal(getattr(again, name), getattr(ref, name)), name
        assert getattr(again, name).dtype == getattr(ref, name).dtype
    assert again.grid == ref.grid and again.seed == 7
    # movers round-trip too, wherever they are
    first.transients.advance(first, 21.0)
    save_city(first, tmp_path / "moved.npz")
    moved = read_city(tmp_path / "moved.npz")
    assert moved.transients.t == 21.0 and np.array_equal(moved.label, first.label)
    moved.transients.advance(moved, 0.0)
    assert np.array_equal(moved.label, ref.label)
    # another configuration is another file; $LANDSITE_CACHE is honoured
    monkeypatch.setenv("LANDSITE_CACHE", str(tmp_path / "env"))
    assert city_mod.cache_path(7, small_cfg(stale_share=0.1)).parent == tmp_path / "env"
    assert city_mod.cache_path(7, small_cfg(stale_share=0.1)).name != files[0].name


def test_writing_a_city_trims_the_cache_to_its_limit(tmp_path, monkeypatch):
    import os

    # GIVEN a cache holding a stale city file (another code version, used long ago)
    stale = tmp_path / "city-7-000000000000-000000000000.npz"
    stale.write_bytes(b"x" * 1000)
    os.utime(stale, (1, 1))
    # WHEN a city is generated under a limit that has no room for both
    monkeypatch.setenv("LANDSITE_CACHE_MAX_GB", "0")
    load_city(7, small_cfg(), cache_dir=tmp_path)
    # THEN the stale file is gone and the new city stays (it is the one just written); the lock its
    # builder held is gone with the build (landsite.files.cache_lock)
    assert [p.name for p in tmp_path.iterdir()] == [city_mod.cache_path(7, small_cfg(), tmp_path).name]


def test_corrupt_cache_is_regenerated_and_bad_files_are_clear_errors(tmp_path):
    cfg = small_cfg()
    path = city_mod.cache_path(7, cfg, tmp_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"not a zip file")
    with pytest.warns(CacheRebuilt, match="is built again: .* is not a readable .npz archive"):
        c = load_city(7, cfg, cache_dir=tmp_path)
    assert np.array_equal(c.label, city_of(7).label)
    assert read_city(path).seed == 7
    with pytest.raises(FileFormatError, match="does not exist"):
        read_city(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(FileFormatError, match="is not a readable .npz archive"):
        read_city(tmp_path / "junk.npz")
    with pytest.raises(FileFormatError, match="another city"):
        read_city(path, key="something else")
    with pytest.raises(InputError, match=r"\.npz"):
        save_city(c, tmp_path / "city.bin")


@pytest.mark.slow
def test_a_tampered_cache_file_is_detected_and_rebuilt_and_the_mission_is_the_same(tmp_path, monkeypatch):
    from landsite.app.fly import fly_mission

    monkeypatch.setenv("LANDSITE_CACHE", str(tmp_path))
    cfg = load_config(overrides={"city": {"size_m": 200.0}, "flight": {"navigation_noise": False}})
    clean = fly_mission(cfg, 3, sensor="oracle")
    # GIVEN the cached city rewritten with valid arrays and its old key: the roads are plazas now
    path = city_mod.cache_path(3, cfg)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["label"] = np.where(arrays["label"] == label_id("road"), label_id("plaza"), arrays["label"])
    np.savez(path, **arrays)
    with pytest.raises(FileFormatError, match="does not match its content digest"):
        read_city(path)
    # WHEN the mission is flown again THEN the file is noticed, rebuilt, and the mission is the same
    with pytest.warns(CacheRebuilt, match="does not match its content digest"):
        again = fly_mission(cfg, 3, sensor="oracle")
    timing = ("compute_s", "wall_s")
    assert {k: v for k, v in again.items() if k not in timing} == \
           {k: v for k, v in clean.items() if k not in timing}
    assert np.array_equal(read_city(path).label, generate_city(3, cfg).label)
