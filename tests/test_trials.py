"""Pixel fitness and per-cell pixel counts (landsite.sensing.trials) on flat worlds of known geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from landsite.errors import GeometryError, InputError
from landsite.grid import Grid
from landsite.labels import NUM_CLASSES, WEIGHTS, label_id
from landsite.sensing.camera import (
    BodyPose,
    Frame,
    Intrinsics,
    back_project_image,
    camera_to_world,
    pixel_rays,
)
from landsite.sensing.ground import frame_ground
from landsite.sensing.trials import (
    CellCounts,
    check_probabilities,
    count_cells,
    expected_pixels,
    pixel_cells,
    pixel_fitness,
    pixel_heights,
    sensed_heights,
    trial_outcome,
    view_outcomes,
)

K640 = Intrinsics.from_hfov(640, 480, math.pi / 2)  # fx = 320 px: GSD = h / 320
GRID = Grid(0.0, 0.0, 2.0, 500, 500)
SIDEWALK, FURNITURE, ROAD = label_id("sidewalk"), label_id("street_furniture"), label_id("road")


def flat_frame(pose: BodyPose, k: Intrinsics = K640, frame_id: int = 0) -> Frame:
    """A capture of the flat ground z = 0 from ``pose`` (planar depth exact, NaN above the horizon)."""
    t = camera_to_world(pose)
    dz = pixel_rays(k) @ t[2, :3]  # world z of each ray per unit planar depth
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(dz < 0, -t[2, 3] / dz, np.nan).astype(np.float32)
    return Frame(np.zeros((k.height, k.width, 3), np.uint8), depth, t, k, 0.0, pose.z, pose,
                 frame_id=frame_id)


def one_hot(label: np.ndarray) -> np.ndarray:
    """(H, W) label ids -> (C, H, W) float32 one-hot class probabilities."""
    return (np.arange(NUM_CLASSES)[:, None, None] == label[None]).astype(np.float32)


def uniform(frame: Frame, label: int = SIDEWALK) -> np.ndarray:
    return one_hot(np.full(frame.shape, label))


def reference_counts(frame: Frame, p: np.ndarray, grid: Grid, min_points: int = 1) -> CellCounts:
    """The plain NumPy statement: back_project_image + world_to_flat + np.bincount, and per cell the
    ``min_points``-th highest point (np.maximum.at for 1; a sort by cell and height otherwise)."""
    ids = pixel_cells(frame, grid).ravel()
    fit = pixel_fitness(p).ravel() > 0.5
    ok = ids >= 0
    n_pc = np.bincount(ids[ok], minlength=grid.size)
    n_p = np.bincount(ids[ok], weights=fit[ok], minlength=grid.size).astype(np.int64)
    hc, hz = (a.ravel() for a in pixel_heights(frame, grid))
    hc, hz = hc[hc >= 0], hz[hc >= 0]
    n_z = np.bincount(hc, minlength=grid.size)
    z = np.full(grid.size, -np.inf)
    if min_points == 1:
        np.maximum.at(z, hc, hz)
    else:
        order = np.lexsort((-hz, hc))
        c, h = hc[order], hz[order]
        first = np.searchsorted(c, c)  # index of each point's cell's first (highest) point
        pick = np.arange(c.size) - first == min_points - 1
        z[c[pick]] = h[pick]
    z = np.where(n_z >= min_points, z, np.nan)
    cells = np.flatnonzero(n_pc)
    return CellCounts(cells, n_pc[cells], n_p[cells], frame.frame_id, z[cells].astype(np.float32),
                      n_z[cells].astype(np.int32))


# ------------------------------------------------------------------------------- geometry


def test_nadir_counts_match_s_over_gsd_squared():
    # GIVEN a nadir frame at 50 m (GSD 0.15625 m, s / GSD = 12.8 px) over flat ground
    frame = flat_frame(BodyPose(501.0, 499.0, 50.0))
    counts = count_cells(frame, uniform(frame), GRID)
    # THEN every pixel lands in a cell, and interior cells hold 12-13 x 12-13 pixels
    assert counts.n_pc.sum() == 640 * 480
    expected = expected_pixels(frame, 2.0)
    assert expected == pytest.approx(12.8 ** 2)
    i, j = np.divmod(counts.cells, GRID.cols)
    interior = (i > i.min()) & (i < i.max()) & (j > j.min()) & (j < j.max())
    assert set(np.unique(counts.n_pc[interior])) <= {144, 156, 169}
    assert counts.n_pc[interior].mean() == pytest.approx(expected, rel=0.02)
    # the footprint is 2 h tan(45 deg) = 100 m wide (along y for yaw 0) and 75 m long
    assert (j.max() - j.min() + 1) * 2.0 == pytest.approx(75.0, abs=4.0)
    assert (i.max() - i.min() + 1) * 2.0 == pytest.approx(100.0, abs=4.0)
    assert np.array_equal(counts.cells, np.sort(counts.cells))
    assert view_outcomes(counts, 0.99).all()  # all sidewalk (w = 0.8 > 0.5)


def test_cell_counts_at_20_m_are_exact_when_pixels_tile_the_cell():
    # GSD 1/16 m: 32 x 32 px per cell; the 40 m (along y) x 30 m footprint is cell-aligned
    frame = flat_frame(BodyPose(101.0, 100.0, 20.0))
    counts = count_cells(frame, uniform(frame), GRID)
    assert len(counts) == 20 * 15
    assert np.all(counts.n_pc == 32 * 32)


@settings(max_examples=25, deadline=None)
@given(x=st.floats(-20.0, 120.0), y=st.floats(-20.0, 120.0), h=st.floats(5.0, 80.0),
       yaw=st.floats(-math.pi, math.pi), pitch=st.floats(-0.4, 0.4), roll=st.floats(-0.4, 0.4),
       seed=st.integers(0, 2**16), rank=st.integers(1, 4))
def test_compiled_counts_equal_the_numpy_reference(x, y, h, yaw, pitch, roll, seed, rank):
    # GIVEN any pose (tilted, partly or wholly outside the grid) and random class probabilities
    k = Intrinsics.from_hfov(64, 48, math.radians(70.0))
    flat = flat_frame(BodyPose(x, y, h, yaw, pitch, roll), k)
    rng = np.random.default_rng(seed)
    # ... over a bumpy world: each pixel's surface a random share of the way up to the camera
    depth = (flat.depth * rng.uniform(0.6, 1.0, flat.shape)).astype(np.float32)
    frame = Frame(flat.rgb, depth, flat.t_world_camera, k, 0.0, h, flat.pose)
    p = rng.random((NUM_CLASSES, 48, 64), dtype=np.float32) ** 4
    p /= p.sum(axis=0)
    grid = Grid(0.0, 0.0, 2.0, 50, 50)
    got, want = count_cells(frame, p, grid, min_points=rank), reference_counts(frame, p, grid, rank)
    assert np.array_equal(got.cells, want.cells)
    assert np.array_equal(got.n_pc, want.n_pc)
    assert np.array_equal(got.n_p, want.n_p)
    np.testing.assert_allclose(got.surface_z, want.surface_z, rtol=0, atol=1e-4)
    assert np.array_equal(got.n_surface, want.n_surface)


def test_sensed_heights_are_the_highest_point_of_each_cell():
    # GIVEN a nadir frame at 50 m over flat ground with a 30 m roof under part of the image
    flat = flat_frame(BodyPose(101.0, 101.0, 50.0))
    depth = flat.depth.copy()
    depth[200:280, 300:340] = 20.0  # the roof: 30 m up (GSD there 20 / 320 m)
    depth[10, 10] = 45.0            # a lone 5 m point
    frame = Frame(flat.rgb, depth, flat.t_world_camera, K640, 0.0, 50.0, flat.pose)
    counts = count_cells(frame, uniform(frame), GRID)
    z = dict(zip(counts.cells.tolist(), counts.surface_z.tolist(), strict=True))
    hc, _ = pixel_heights(frame, GRID)
    roof = set(hc[200:280, 300:340].ravel().tolist())
    assert roof and all(z[c] == pytest.approx(30.0, abs=1e-4) for c in roof)
    lone = int(hc[10, 10])
    assert z[lone] == pytest.approx(5.0, abs=1e-4)
    others = [c for c in z if c not in roof and c != lone]
    assert np.allclose([z[c] for c in others], 0.0, atol=1e-4)
    cells, heights = sensed_heights(counts)
    assert np.array_equal(cells, counts.cells[np.isfinite(counts.surface_z)]) and heights.max() == 30.0
    # with min_points = 2 a lone point cannot raise its cell: the second highest there is the ground
    two = count_cells(frame, uniform(frame), GRID, min_points=2)
    z2 = dict(zip(two.cells.tolist(), two.surface_z.tolist(), strict=True))
    assert z2[lone] == pytest.approx(0.0, abs=1e-4) and all(z2[c] == pytest.approx(30.0, abs=1e-4)
                                                           for c in roof if z2[c] == z2[c])
    with pytest.raises(InputError, match="min_points"):
        count_cells(frame, uniform(frame), GRID, min_points=0)


def test_sensed_heights_stand_on_the_ground_the_frame_sees_not_on_the_navigation_altitude():
    # GIVEN the roof frame, but the navigation 1.2 m too high and tilted 0.4 deg about x
    flat = flat_frame(BodyPose(101.0, 101.0, 50.0))
    depth = flat.depth.copy()
    depth[200:280, 300:340] = 20.0
    nav = BodyPose(101.0, 101.0, 51.2, roll=math.radians(0.4))
    frame = Frame(flat.rgb, depth, camera_to_world(nav), K640, 0.0, 51.2, nav)
    counts = count_cells(frame, uniform(frame), GRID)
    hc, hz = pixel_heights(frame, GRID)
    roof = set(hc[200:280, 300:340].ravel().tolist())
    z = dict(zip(counts.cells.tolist(), counts.surface_z.tolist(), strict=True))
    # THEN the ground cells are at 0 and the roof at 30 m, as with exact navigation
    assert frame_ground(frame).source == "plane" and frame_ground(frame).z == pytest.approx(1.2, abs=0.01)
    assert all(z[c] == pytest.approx(30.0, abs=0.05) for c in roof)
    assert np.allclose([v for c, v in z.items() if c not in roof and v == v], 0.0, atol=0.01)
    assert np.nanmax(np.abs(hz[300:, :])) < 0.01  # the NumPy statement agrees


def test_a_wall_on_a_cell_edge_is_the_wall_cell_s_height_not_the_street_s():
    # GIVEN a 30 m block filling x >= 110 m (a cell edge), seen from (101, 101, 50): the camera sees
    # the street, the block's west wall and its roof; the depth is exact (float32)
    frame = flat_frame(BodyPose(101.0, 101.0, 50.0))
    t = frame.t_world_camera
    ray = pixel_rays(K640) @ t[:3, :3].T  # world direction per unit planar depth
    with np.errstate(divide="ignore", invalid="ignore"):
        t_roof = (30.0 - 50.0) / ray[..., 2]
        t_wall = (110.0 - 101.0) / ray[..., 0]
        x_roof = 101.0 + t_roof * ray[..., 0]
        z_wall = 50.0 + t_wall * ray[..., 2]
    depth = frame.depth.astype(np.float64)
    wall = (ray[..., 0] > 0) & (x_roof < 110.0) & (z_wall >= 0.0) & (z_wall <= 30.0)
    roof = (ray[..., 0] > 0) & (x_roof >= 110.0)
    depth[wall], depth[roof] = t_wall[wall], t_roof[roof]
    assert wall.sum() > 1000 and roof.sum() > 1000
    block = Frame(frame.rgb, depth.astype(np.float32), t, K640, 0.0, 50.0, frame.pose)
    counts = count_cells(block, uniform(block), GRID)
    j = counts.cells % GRID.cols
    seen = np.isfinite(counts.surface_z)
    # THEN the street cells west of the wall (x < 110 m: j <= 54) keep the ground; the block's roof
    # cells are 30 m, and its edge cells (j = 55) the highest point of the wall seen in them
    assert np.allclose(counts.surface_z[seen & (j <= 54)], 0.0, atol=1e-3)
    assert np.allclose(counts.surface_z[seen & (j >= 56)], 30.0, atol=1e-3)
    edge = counts.surface_z[seen & (j == 55)]
    assert edge.min() > 0.0 and edge.max() == pytest.approx(30.0, abs=1e-3)
    # although the wall's points, back-projected, fall on the street side of the edge as often as not
    pts = back_project_image(block.depth, t, K640)
    assert np.count_nonzero(GRID.world_to_flat(pts[wall][:, 0], pts[wall][:, 1]) % GRID.cols == 54) > 100


def test_one_trial_rule():
    assert trial_outcome([99, 100, 0], [100, 100, 0], 0.99).tolist() == [False, True, False]
    assert trial_outcome(np.array([5]), np.array([5]), 0.0).tolist() == [True]


def test_pixel_cells_follow_back_projection():
    frame = flat_frame(BodyPose(50.0, 60.0, 30.0, yaw=0.7, pitch=0.1))
    ids = pixel_cells(frame, GRID)
    pts = back_project_image(frame.depth, frame.t_world_camera, frame.intrinsics)
    assert np.allclose(pts[..., 2], 0.0, atol=1e-4)  # the helper's depth is the flat ground's
    i, j = divmod(int(ids[100, 200]), GRID.cols)
    assert i == math.floor(pts[100, 200, 1] / 2.0) and j == math.floor(pts[100, 200, 0] / 2.0)


# ------------------------------------------------------------------------------- outcomes


def _labels_by_world(frame: Frame, fn) -> np.ndarray:
    """One-hot P from a function of the world point (x, y) under each pixel (a test segmenter)."""
    pts = back_project_image(frame.depth, frame.t_world_camera, frame.intrinsics)
    return one_hot(fn(pts[..., 0], pts[..., 1]))


def test_half_covered_cell_fails_and_clean_cell_succeeds():
    # GIVEN a nadir frame at 20 m; cell (50, 50) covers x, y in [100, 102): an obstacle over its
    # western half
    frame = flat_frame(BodyPose(101.0, 101.0, 20.0))
    p = _labels_by_world(frame, lambda x, y: np.where((x >= 100) & (x < 101) & (y >= 100) & (y < 102),
                                                      FURNITURE, SIDEWALK))
    counts = count_cells(frame, p, GRID)
    out = dict(zip(counts.cells.tolist(), view_outcomes(counts, 0.99).tolist(), strict=True))
    k = dict(zip(counts.cells.tolist(), range(len(counts)), strict=True))
    half, clean = 50 * 500 + 50, 50 * 500 + 52
    assert counts.n_pc[k[half]] == 1024 and counts.n_p[k[half]] == 512
    assert out[half] is False
    assert out[clean] is True
    assert sum(not v for v in out.values()) == 1


def test_rho_boundary_counts_bad_pixels():
    # 2 bad pixels of 1024 (0.2 %) still pass rho = 0.99; 11 (1.07 %) fail
    frame = flat_frame(BodyPose(101.0, 101.0, 20.0))
    ids = pixel_cells(frame, GRID)
    label = np.full(frame.shape, SIDEWALK)
    a, b = np.argwhere(ids == 50 * 500 + 50), np.argwhere(ids == 50 * 500 + 52)
    label[tuple(a[:2].T)] = ROAD
    label[tuple(b[:11].T)] = ROAD
    counts = count_cells(frame, one_hot(label), GRID)
    out = dict(zip(counts.cells.tolist(), view_outcomes(counts, 0.99).tolist(), strict=True))
    assert out[50 * 500 + 50] is True and out[50 * 500 + 52] is False


def test_fitness_is_the_weighted_sum_and_threshold_is_strict():
    p = np.zeros((NUM_CLASSES, 2, 2), np.float32)
    p[label_id("grass"), 0, 0] = 0.5  # 0.5 * 0.6 + 0.5 * 0.8
    p[label_id("plaza"), 0, 0] = 0.5
    p[label_id("road"), 0, 1] = 1.0
    p[label_id("sidewalk"), 1, :] = 0.625
    p[label_id("building"), 1, :] = 0.375  # 0.625 * 0.8 = 0.5 exactly: not fit (p > 0.5 is strict)
    fit = pixel_fitness(p)
    assert fit[0, 0] == pytest.approx(0.7) and fit[0, 1] == pytest.approx(0.2)
    assert fit[1, 0] == 0.5
    assert np.allclose(fit, np.tensordot(WEIGHTS, p, axes=1))


# ------------------------------------------------------------------------------- bad inputs


def test_nan_depth_pixels_are_dropped():
    frame = flat_frame(BodyPose(101.0, 101.0, 20.0))
    depth = frame.depth.copy()
    depth[:, :320] = np.nan  # half the image saw nothing
    depth[0, 400] = np.inf
    holed = Frame(frame.rgb, depth, frame.t_world_camera, frame.intrinsics, 0.0, 20.0, frame.pose)
    counts = count_cells(holed, uniform(holed), GRID)
    assert counts.n_pc.sum() == 480 * 320 - 1
    assert np.array_equal(counts.n_pc, reference_counts(holed, uniform(holed), GRID).n_pc)
    all_nan = Frame(frame.rgb, np.full(frame.shape, np.nan, np.float32), frame.t_world_camera,
                    frame.intrinsics, 0.0, 20.0, frame.pose)
    assert len(count_cells(all_nan, uniform(all_nan), GRID)) == 0


def test_pose_outside_the_grid_gives_no_cells():
    far = flat_frame(BodyPose(-500.0, 2000.0, 50.0))
    counts = count_cells(far, uniform(far), GRID)
    assert len(counts) == 0 and counts.cells.dtype == np.int64
    edge = flat_frame(BodyPose(0.0, 250.0, 50.0))  # straddles the west edge: half the pixels drop
    counts = count_cells(edge, uniform(edge), GRID)
    assert counts.n_pc.sum() == 640 * 480 // 2
    assert (counts.cells % GRID.cols).min() == 0


def test_probabilities_must_match_the_frame():
    frame = flat_frame(BodyPose(101.0, 101.0, 20.0))
    p = uniform(frame)
    with pytest.raises(InputError, match="float32"):
        count_cells(frame, p.astype(np.float64), GRID)
    with pytest.raises(InputError, match=r"shape \(12, 480, 639\)"):
        count_cells(frame, p[:, :, :639], GRID)
    with pytest.raises(InputError, match="12 classes"):
        count_cells(frame, p[:11], GRID)
    with pytest.raises(InputError, match="NumPy array"):
        count_cells(frame, p.tolist(), GRID)


@pytest.mark.parametrize(("value", "why"), [(0.9, "sum to 0.9"), (np.nan, "hold NaN or inf"),
                                            (-0.2, "hold a negative")])
def test_probabilities_must_be_a_distribution(value, why):
    frame = flat_frame(BodyPose(101.0, 101.0, 20.0))
    p = uniform(frame)
    p[SIDEWALK, 17, 33] = value
    if value < 0:
        p[ROAD, 17, 33] = 1.2
    for fn in (lambda: count_cells(frame, p, GRID), lambda: check_probabilities(p, frame)):
        with pytest.raises(InputError, match=rf"pixel \(row 17, column 33\) {why}"):
            fn()
    p[SIDEWALK, 17, 33] = 1.0 - 5e-4  # within the tolerance
    p[ROAD, 17, 33] = 0.0
    assert len(count_cells(frame, p, GRID)) > 0
    assert check_probabilities(p, frame) is not None


def test_frame_itself_rejects_mismatched_rgb_and_depth():
    frame = flat_frame(BodyPose(101.0, 101.0, 20.0))
    with pytest.raises(InputError, match="Frame.depth"):
        Frame(frame.rgb, frame.depth[:-1], frame.t_world_camera, K640, 0.0, 20.0, frame.pose)
    with pytest.raises(InputError, match="Frame.rgb"):
        Frame(frame.rgb.astype(np.float32), frame.depth, frame.t_world_camera, K640, 0.0, 20.0,
              frame.pose)


def test_bad_parameters_are_named():
    frame = flat_frame(BodyPose(101.0, 101.0, 20.0))
    p = uniform(frame)
    with pytest.raises(InputError, match="threshold"):
        count_cells(frame, p, GRID, threshold=1.0)
    with pytest.raises(InputError, match="weights"):
        count_cells(frame, p, GRID, weights=np.full(NUM_CLASSES, 2.0))
    with pytest.raises(InputError, match="rho"):
        view_outcomes(count_cells(frame, p, GRID), 1.0)
    low = Frame(frame.rgb, frame.depth, frame.t_world_camera, K640, 0.0, -1.0, frame.pose)
    with pytest.raises(GeometryError, match="altitude"):
        expected_pixels(low, 2.0)
