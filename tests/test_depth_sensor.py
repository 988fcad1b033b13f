"""The embedded camera's depth sensor (landsite.world.depth_sensor) on analytic images, and in the
embedded simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from landsite.config import DepthConfig, load_config
from landsite.errors import ConfigError, InputError
from landsite.sim.embedded import EmbeddedSimulator
from landsite.world.depth_sensor import DepthSensor, texture

STEREO = DepthConfig(model="stereo")


def textured(h=120, w=160, seed=0) -> np.ndarray:
    """An image with plenty of texture everywhere (grey levels 0-255 at random)."""
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def sensor(**kw) -> DepthSensor:
    return DepthSensor(STEREO.model_copy(update=kw), seed=3)


def test_exact_depth_is_returned_as_cast_and_draws_nothing():
    z = np.full((12, 16), 40.0, np.float32)
    out = DepthSensor(DepthConfig(), seed=3).measure(z, textured(12, 16), None, 0)
    assert out is z or np.array_equal(out, z)


@pytest.mark.parametrize("z", [25.0, 55.0, 120.0])
def test_the_range_error_grows_with_the_square_of_the_range(z):
    s = sensor(water_dropout=0.0, low_texture_dropout=0.0, flying_pixels=0.0)
    out = s.measure(np.full((200, 200), z, np.float32), textured(200, 200), None, 7)
    err = out.astype(np.float64) - z
    want = 1.0 * (z / 100.0) ** 2  # sigma_at_100m_m = 1
    assert abs(err.mean()) < 4 * want / 200 and err.std() == pytest.approx(want, rel=0.03)


def test_the_same_frame_gives_the_same_depth_and_another_frame_another():
    s = sensor()
    z, rgb = np.full((50, 60), 80.0, np.float32), textured(50, 60)
    a, b, c = s.measure(z, rgb, None, 4), s.measure(z, rgb, None, 4), s.measure(z, rgb, None, 5)
    assert np.array_equal(a, b, equal_nan=True) and not np.array_equal(a, c, equal_nan=True)
    assert not np.array_equal(a, DepthSensor(STEREO, seed=4).measure(z, rgb, None, 4), equal_nan=True)


def test_water_low_texture_and_far_pixels_give_no_return():
    z = np.full((60, 80), 50.0, np.float32)
    rgb = textured(60, 80)
    rgb[:, 40:] = 128  # a flat grey half: no texture (its sd is 0)
    water = np.zeros(z.shape, bool)
    water[:20] = True
    z[50:] = 250.0  # beyond the 200 m range
    z[45:50, :10] = np.nan  # no hit at all stays no return
    out = sensor(low_texture_dropout=1.0, flying_pixels=0.0).measure(z, rgb, water, 0)
    lost = np.isnan(out)
    assert lost[:20].all() and lost[50:].all() and lost[45:50, :10].all()
    assert lost[20:45, 42:].all()  # the flat half, two pixels in from its texture edge
    assert not lost[20:45, :38].any()  # textured, dry, in range: every pixel returns
    # half the low-texture pixels with the default dropout
    half = np.isnan(sensor(flying_pixels=0.0).measure(np.full((100, 100), 50.0, np.float32),
                                                       np.full((100, 100, 3), 90, np.uint8), None, 0))
    assert half.mean() == pytest.approx(0.5, abs=0.03)
    assert texture(np.full((9, 9, 3), 7, np.uint8)).max() == 0.0
    assert texture(textured(30, 30))[5:-5, 5:-5].min() > 20  # sd of the mean of 3 uniforms: 42


def test_flying_pixels_fall_between_the_two_sides_of_a_depth_step_and_only_there():
    # GIVEN a roof at 30 m beside the ground at 50 m (a step between columns 39 and 40)
    z = np.full((80, 80), 50.0, np.float32)
    z[:, :40] = 30.0
    out = sensor(sigma_at_100m_m=0.0, low_texture_dropout=0.0, flying_pixels=1.0).measure(
        z, textured(80, 80), None, 1)
    moved = out != z
    # THEN only the two columns beside the step move, each to a depth between 30 and 50 m
    assert set(np.flatnonzero(moved.any(axis=0)).tolist()) == {39, 40}
    assert np.all((out[:, 39:41] >= 30.0) & (out[:, 39:41] <= 50.0))
    assert 35.0 < out[:, 39:41].mean() < 45.0  # uniform between the sides
    # a step under edge_jump_m makes none
    gentle = z.copy()
    gentle[:, :40] = 49.5
    calm = sensor(sigma_at_100m_m=0.0, low_texture_dropout=0.0, flying_pixels=1.0).measure(
        gentle, textured(80, 80), None, 1)
    assert np.array_equal(calm, gentle)


def test_bad_inputs_are_named():
    with pytest.raises(InputError, match=r"depth \(4, 4\) and rgb \(4, 5, 3\)"):
        sensor().measure(np.ones((4, 4), np.float32), np.zeros((4, 5, 3), np.uint8), None, 0)
    with pytest.raises(InputError, match=r"the water mask \(3, 3\)"):
        sensor().measure(np.ones((4, 4), np.float32), np.zeros((4, 4, 3), np.uint8), np.zeros((3, 3), bool),
                         0)
    with pytest.raises(ConfigError, match="depth.model"):
        load_config(overrides={"depth": {"model": "lidar"}})
    with pytest.raises(ConfigError, match="water_dropout"):
        load_config(overrides={"depth": {"water_dropout": 1.5}})


def test_the_embedded_camera_reports_the_sensor_depth_and_the_same_image():
    exact_cfg = load_config(overrides={"city": {"size_m": 200.0}})
    stereo_cfg = load_config(overrides={"city": {"size_m": 200.0}, "depth": {"model": "stereo"}})
    frames = []
    for cfg in (exact_cfg, stereo_cfg):
        sim = EmbeddedSimulator(cfg, 5)
        sim.place([100.0, 100.0, 100.0], math.pi / 2)
        frames.append(sim.capture())
    exact, stereo = frames
    assert np.array_equal(exact.rgb, stereo.rgb)  # the same image: only the depth differs
    both = np.isfinite(exact.depth) & np.isfinite(stereo.depth)
    err = (stereo.depth - exact.depth)[both]
    assert 0.02 < np.isnan(stereo.depth).mean() < 0.9 and np.isnan(exact.depth).mean() < 0.02
    assert 0.5 < np.median(np.abs(err)) < 1.5  # about 0.67 sd of 1 m at 100 m (and more further out)
    # replayed from its seed, the same frame has the same depth
    again = EmbeddedSimulator(stereo_cfg, 5)
    again.place([100.0, 100.0, 100.0], math.pi / 2)
    assert np.array_equal(again.capture().depth, stereo.depth, equal_nan=True)
