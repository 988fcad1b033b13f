"""The ray-cast RGB-D camera (landsite.world.render) on hand-built worlds with known answers."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from landsite.config import RenderConfig
from landsite.errors import GeometryError, InputError
from landsite.labels import NUM_CLASSES, label_id
from landsite.sensing.camera import (
    BodyPose,
    Intrinsics,
    Mount,
    back_project,
    camera_to_world,
    project,
)
from landsite.world.cache import CacheRebuilt, content_digest
from landsite.world.render import Renderer, majority_label
from worlds import TEX, checkerboard, flat_city, fresh, paint

GREY = 120  # the colour of the flat worlds here
K90 = Intrinsics.from_hfov(640, 480, math.radians(90.0))
CLEAN = RenderConfig(noise_sigma=0.0, shot_noise=0.0, blur_sigma_px=0.0)
PLAZA, BUILDING, FURNITURE, SIDEWALK = (label_id(n) for n in ("plaza", "building", "street_furniture",
                                                              "sidewalk"))


def nadir(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    return camera_to_world(BodyPose(x, y, z, yaw=yaw))


@pytest.fixture(scope="module")
def plaza():
    """100 m x 60 m flat plaza."""
    return Renderer(flat_city(100.0, 60.0, grey=GREY), CLEAN)


@pytest.fixture(scope="module")
def tower_city():
    """120 m x 120 m plaza, a 20 m x 20 m x 12 m tower at the centre, a 0.25 m x 3 m bright pillar."""
    city = flat_city(120.0, 120.0, grey=60)
    paint(city, (50.0, 70.0, 50.0, 70.0), "building", 12.0, grey=90)
    paint(city, (30.0, 30.25, 80.0, 80.25), "street_furniture", 3.0, grey=250)
    return city


@pytest.fixture(scope="module")
def tower(tower_city):
    return Renderer(tower_city, CLEAN)


@pytest.fixture(scope="module")
def tower_ss2(tower_city):
    return Renderer(tower_city, RenderConfig(supersample=2))


# -- geometry -------------------------------------------------------------------------------------


@pytest.mark.parametrize(("hfov_deg", "alt"), [(90.0, 60.0), (90.0, 75.0), (60.0, 100.0)])
def test_footprint_width_from_hit_extents(plaza, hfov_deg, alt):
    # GIVEN a 100 m x 60 m plaza and a nadir camera above its centre whose footprint is wider
    k = Intrinsics.from_hfov(640, 480, math.radians(hfov_deg))
    depth = plaza.depth(nadir(50.0, 30.0, alt), k)
    # THEN the pixels that hit span the plaza at one pixel per 2 h tan(HFOV/2) / W metres
    gsd = 2.0 * alt * math.tan(math.radians(hfov_deg) / 2.0) / k.width
    across = np.isfinite(depth[k.height // 2]).sum()  # image x = -north for yaw 0: the 60 m side
    along = np.isfinite(depth[:, k.width // 2]).sum()  # image y = -east: the 100 m side
    assert abs(across - 60.0 / gsd) <= 1.0
    assert abs(along - min(100.0 / gsd, k.height)) <= 1.0


def test_nadir_depth_is_altitude_and_roof_depth_is_altitude_minus_height(tower):
    depth = tower.depth(nadir(60.0, 60.0, 50.0), K90)
    assert np.all(np.isfinite(depth))
    roof = np.isclose(depth, 38.0, rtol=0, atol=1e-4)
    ground = np.isclose(depth, 50.0, rtol=0, atol=1e-4)
    # roof pixels at the image centre, ground pixels at the corners, walls only in between
    assert roof[240, 320] and ground[0, 0] and ground[-1, -1]
    # the 20 m roof at 38 m: (20 * 320 / 38)^2 pixels, up to its one-pixel rim
    side = 20.0 * K90.fx / 38.0
    assert abs(roof.sum() - side**2) <= 4 * side + 4
    assert ((depth > 38.0 + 1e-4) & (depth < 50.0 - 1e-4)).sum() < 0.01 * depth.size


@pytest.mark.parametrize(
    ("pose", "mount"),
    [
        (BodyPose(31.3, 79.4, 20.0), Mount()),
        (BodyPose(29.1, 81.7, 22.0, yaw=math.radians(37.0)), Mount()),
        (BodyPose(24.0, 78.0, 18.0, yaw=math.radians(-20.0), pitch=math.radians(4.0)),
         Mount(pitch=math.radians(25.0), roll=math.radians(-8.0))),
    ],
)
def test_projected_world_point_lands_on_the_pixel_that_sees_it(tower, pose, mount):
    # GIVEN the top centre of the 0.25 m pillar, projected with the frame's intrinsics and pose
    t = camera_to_world(pose, mount)
    top = np.array([30.125, 80.125, 3.0])
    (u, v), z = project(top, t, K90)
    iu, iv = round(u), round(v)
    assert 0 <= iu < K90.width and 0 <= iv < K90.height
    # WHEN the renderer captures that pose
    rgb, depth = tower.render(t, K90, np.random.default_rng(0))
    cov = tower.coverage(t, K90)
    # THEN that pixel sees the pillar top: same depth, the pillar's class and colour
    p = back_project(iu, iv, depth[iv, iu], t, K90)
    assert abs(p[2] - 3.0) < 1e-4  # on the pillar's top face ...
    px = depth[iv, iu] / K90.fx  # ... within a pixel's footprint of the projected point
    assert np.hypot(p[0] - top[0], p[1] - top[1]) < px
    assert abs(depth[iv, iu] - z) < px
    assert cov[FURNITURE, iv, iu] > 0.99
    assert rgb[iv, iu].min() > 200 and np.median(rgb) < 100


def test_pose_outside_the_area_gives_nan_where_rays_miss(plaza):
    # half outside: the area ends at x = 100 m; yaw 0 puts east at the image top (v small)
    t = nadir(100.0, 30.0, 20.0)
    depth = plaza.depth(t, K90)
    cov = plaza.coverage(t, K90)
    rgb, _ = plaza.render(t, K90, np.random.default_rng(0))
    v = np.arange(K90.height)
    x = 100.0 - (v - K90.cy) / K90.fy * 20.0  # ground x seen by row v
    assert np.all(np.isnan(depth[x > 100.0 + 1e-9]))
    assert np.all(np.isfinite(depth[x < 100.0 - 1e-9]))
    miss = np.isnan(depth)
    assert np.all(cov[0][miss] == 1.0) and np.all(rgb[miss] == CLEAN.void_level)
    # fully outside, and looking above the horizon: nothing at all is hit
    assert np.all(np.isnan(plaza.depth(nadir(150.0, 30.0, 20.0), K90)))
    up = camera_to_world(BodyPose(50.0, 30.0, 10.0), Mount(pitch=math.radians(120.0)))
    d = plaza.depth(up, K90)
    assert np.isnan(d).mean() > 0.5 and np.all(d[np.isfinite(d)] > 0)


def test_camera_below_ground_or_inside_a_building_is_an_error(tower):
    with pytest.raises(GeometryError, match=r"\(60\.000, 60\.000, 11\.000\).*building"):
        tower.render(nadir(60.0, 60.0, 11.0), K90, np.random.default_rng(0))
    with pytest.raises(GeometryError, match=r"below the ground"):
        tower.coverage(nadir(10.0, 10.0, -0.5), K90)
    with pytest.raises(InputError, match="Generator"):
        tower.render(nadir(10.0, 10.0, 30.0), K90, 42)
    # just above the roof, and just above the ground outside the area, are fine
    assert np.isfinite(tower.depth(nadir(60.0, 60.0, 12.5), K90)).any()
    assert np.isnan(tower.depth(nadir(-5.0, -5.0, 0.1), K90)).all()


# -- small objects fade with altitude ------------------------------------------------------------


@pytest.mark.slow
def test_phone_booth_coverage_falls_smoothly_with_altitude():
    # GIVEN a 1 m x 1 m x 2.5 m phone booth on a sidewalk, the camera nearly above it
    city = flat_city(160.0, 160.0, label="sidewalk", grey=GREY)
    paint(city, (80.0, 81.0, 80.0, 81.0), "street_furniture", 2.5)
    renderer = Renderer(city, CLEAN)
    alts = np.arange(20.0, 151.0, 5.0)
    mass = []
    for alt in alts:
        cov = renderer.coverage(nadir(80.87, 80.21, alt, yaw=0.3), K90)
        mass.append(cov[FURNITURE].sum())
        if alt == 20.0:
            assert (majority_label(cov) == FURNITURE).sum() >= 100
    mass = np.array(mass)
    # THEN many pixels at 20 m, only a few at 150 m, and a monotone fall in between
    assert mass[0] >= 100 and mass[-1] < 5
    assert np.all(np.diff(mass) < 0)
    # no aliasing: the mass is the booth's roof area in pixels (+ a sliver of walls) at every altitude
    roof_px = (K90.fx / (alts - 2.5)) ** 2
    assert np.all((mass / roof_px > 0.95) & (mass / roof_px < 1.1)), mass / roof_px


def test_checkerboard_is_resolved_low_and_grey_high():
    # texel-sized black and white squares: resolved from 10 m, a smooth grey from far away
    city = checkerboard(200.0, TEX, odd="sidewalk", even="plaza", greys=(0, 255))
    renderer = Renderer(city, RenderConfig(noise_sigma=0.0, shot_noise=0.0, blur_sigma_px=0.0,
                                           sun_elevation_deg=90.0, ambient=0.0))
    k = Intrinsics.from_hfov(64, 48, math.radians(10.0))
    low, _ = renderer.render(nadir(100.1, 100.1, 10.0), k, np.random.default_rng(0))
    assert low.std() > 100  # 0.25 m texels at 2.7 cm per pixel
    for alt in (300.0, 1000.0):  # footprints of 3 and 11 texels: texels, then the pyramid
        rgb, _ = renderer.render(nadir(100.1, 100.1, alt), k, np.random.default_rng(0))
        cov = renderer.coverage(nadir(100.1, 100.1, alt), k)
        assert abs(rgb.mean() - 127.5) < 3 and rgb.std() < 12
        assert np.allclose(cov[SIDEWALK], 0.5, atol=0.1)


def test_facades_seen_from_the_side_are_building_and_lit_by_their_own_normal(tower):
    # looking horizontally at the tower's walls from 20 m (Mount roll 90 deg: optical axis forward)
    sun = tower.sun  # default sun: azimuth 135 deg (south-east), elevation 50 deg
    for heading, y, normal_y in ((90.0, 30.0, -1.0), (-90.0, 90.0, 1.0)):  # south wall, north wall
        t = camera_to_world(BodyPose(60.0, y, 6.0, yaw=math.radians(heading)), Mount(roll=math.pi / 2))
        rgb, depth = tower.render(t, K90, np.random.default_rng(0))
        cov = tower.coverage(t, K90)
        assert depth[240, 320] == pytest.approx(20.0, abs=1e-4)
        assert np.all(cov[BUILDING, 200:280, 280:360] == 1.0)
        ndl = max(0.0, normal_y * sun[1])
        light = CLEAN.ambient + (1.0 - CLEAN.ambient) * ndl / sun[2]
        assert rgb[240, 320, 0] == pytest.approx(90 * light, abs=1.0)
    assert sun[1] < 0.0  # the south wall is the sunlit one, the north wall keeps the ambient share


# -- lighting and caches --------------------------------------------------------------------------


def test_tower_shadow_has_the_length_the_sun_gives():
    # sun due south at 45 deg: a 12 m tower shades 12 m of ground to its north
    city = flat_city(60.0, 60.0, grey=200)
    paint(city, (20.0, 40.0, 10.0, 30.0), "building", 12.0, grey=200)
    cfg = RenderConfig(sun_azimuth_deg=180.0, sun_elevation_deg=45.0, ambient=0.3, exposure=1.0)
    r = Renderer(city, cfg)
    column = r.lit[:, 120]  # x = 30.125 m
    north = np.arange(city.grid.rows) * TEX + TEX / 2 - 30.0  # distance north of the wall (m)
    assert np.all(column[(north > 0.0) & (north < 12.0 - TEX)] == 0)
    assert np.all(column[north > 12.0 + TEX] == 1)
    assert np.all(column[north < -20.0] == 1) and np.all(column[(north > -20) & (north < 0)] == 1)
    # lit flat ground keeps its albedo, shadow keeps the ambient share
    assert np.all(r.shaded[200, 120] == 200) and np.all(r.shaded[125, 120] == 60)


def test_update_after_transients_move_matches_a_fresh_renderer(tower_city):
    city = fresh(tower_city)
    cfg = RenderConfig(sun_azimuth_deg=250.0, sun_elevation_deg=35.0)
    r = Renderer(city, cfg)
    # a 2 m vehicle leaves one place and a 20 m crane arrives beside the tower
    a = paint(city, (10.0, 14.5, 10.0, 12.0), "vehicle", 2.0, grey=30)
    r.update([a])
    city.height[a[0]:a[1], a[2]:a[3]] = 0.0
    city.label[a[0]:a[1], a[2]:a[3]] = PLAZA
    city.albedo[a[0]:a[1], a[2]:a[3]] = 60
    b = paint(city, (75.0, 76.0, 40.0, 41.0), "construction", 20.0, grey=200)
    r.update([a, b, (-5, 3, 470, 500)])
    anew = Renderer(city, cfg)
    assert np.array_equal(r.lit, anew.lit) and np.array_equal(r.shaded, anew.shaded)
    assert np.array_equal(r._pyr_rgb, anew._pyr_rgb) and np.array_equal(r._pyr_cov, anew._pyr_cov)
    t = nadir(60.0, 45.0, 60.0, yaw=0.4)
    assert np.array_equal(r.coverage(t, K90), anew.coverage(t, K90))
    with pytest.raises(InputError, match="r0 > r1"):
        r.update([(5, 2, 0, 1)])


def test_layer_cache_is_read_back_only_for_the_same_city_and_lighting(tower_city, tmp_path):
    cfg = RenderConfig(sun_azimuth_deg=250.0, sun_elevation_deg=35.0)
    made = Renderer(tower_city, cfg, cache_dir=tmp_path)
    files = list(tmp_path.glob("render-*.npz"))
    assert len(files) == 1
    # a cache file with the right key and digest is what a second renderer uses (its layers planted)
    with np.load(files[0]) as z:
        planted = {k: z[k] for k in z.files}
    planted["_lit"] = np.zeros_like(planted["_lit"])
    np.savez(files[0], **{**planted, "digest": np.array(content_digest(planted))})
    assert not Renderer(tower_city, cfg, cache_dir=tmp_path).lit.any()
    # the same planted layers under the old digest are noticed and computed again
    np.savez(files[0], **planted)
    with pytest.warns(CacheRebuilt, match="does not match its content digest"):
        rebuilt = Renderer(tower_city, cfg, cache_dir=tmp_path)
    assert np.array_equal(rebuilt.lit, made.lit)
    with np.load(files[0]) as z:
        assert np.array_equal(z["_lit"], made.lit)
    # other lighting or another city: other keys, computed afresh
    other_sun = Renderer(tower_city, RenderConfig(sun_elevation_deg=60.0), cache_dir=tmp_path)
    assert len(list(tmp_path.glob("render-*.npz"))) == 2 and other_sun.lit.any()
    city = fresh(tower_city)
    city.height[0, 0] += 1.0
    assert np.array_equal(Renderer(city, cfg, cache_dir=tmp_path).lit, Renderer(city, cfg).lit)
    # a corrupt file is recomputed and replaced, and so is an empty directory in its place
    files[0].write_bytes(b"not a zip")
    with pytest.warns(CacheRebuilt, match="is not a readable .npz archive"):
        again = Renderer(tower_city, cfg, cache_dir=tmp_path)
    files[0].unlink()
    files[0].mkdir()
    with pytest.warns(CacheRebuilt, match="empty directory"):
        again = Renderer(tower_city, cfg, cache_dir=tmp_path)
    assert np.array_equal(again.lit, made.lit) and np.array_equal(again._pyr_rgb, made._pyr_rgb)
    with np.load(files[0]) as z:
        assert np.array_equal(z["_shaded"], made.shaded)


# -- determinism and coverage ---------------------------------------------------------------------


def test_same_seed_same_image_other_seed_other_noise(tower_city):
    r = Renderer(tower_city, RenderConfig())
    t = nadir(40.0, 70.0, 35.0, yaw=0.2)
    rgb1, d1 = r.render(t, K90, np.random.default_rng(7))
    rgb2, d2 = r.render(t, K90, np.random.default_rng(7))
    rgb3, _ = r.render(t, K90, np.random.default_rng(8))
    assert np.array_equal(rgb1, rgb2) and np.array_equal(d1, d2, equal_nan=True)
    assert not np.array_equal(rgb1, rgb3)
    assert rgb1.dtype == np.uint8 and rgb1.shape == (480, 640, 3) and d1.dtype == np.float32
    # colour and truth from one cast are the two calls' arrays, with the same noise draws
    rgb4, d4, cov4 = r.render_with_coverage(t, K90, np.random.default_rng(7))
    assert np.array_equal(rgb4, rgb1) and np.array_equal(d4, d1, equal_nan=True)
    assert np.array_equal(cov4, r.coverage(t, K90))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(x=st.floats(-30.0, 150.0), y=st.floats(-30.0, 150.0), z=st.floats(13.0, 200.0),
       yaw=st.floats(-math.pi, math.pi), pitch=st.floats(-1.2, 1.2), roll=st.floats(-0.5, 0.5),
       ss=st.sampled_from([1, 2]))
def test_coverage_sums_to_one_and_is_void_exactly_where_rays_miss(tower, tower_ss2, x, y, z, yaw, pitch,
                                                                   roll, ss):
    r = tower if ss == 1 else tower_ss2
    k = Intrinsics.from_hfov(48, 36, math.radians(70.0))
    t = camera_to_world(BodyPose(x, y, z), Mount(yaw=yaw, pitch=pitch, roll=roll))
    cov = r.coverage(t, k)
    depth = r.depth(t, k)
    assert cov.shape == (NUM_CLASSES, 36, 48) and cov.dtype == np.float32
    assert np.allclose(cov.sum(axis=0), 1.0, atol=1e-5) and cov.min() >= 0.0
    hit = np.isfinite(depth)
    if ss == 1:  # one ray per pixel: void exactly where it misses
        assert np.all(cov[0][~hit] == 1.0) and np.all(cov[0][hit] < 1.0)
    assert np.all(depth[hit] > 0.0)
    pts = back_project(*np.meshgrid(np.arange(48), np.arange(36)), depth, t, k)[hit]
    assert np.all((pts[:, 2] > -1e-4) & (pts[:, 2] < 12.0 + 1e-4))
