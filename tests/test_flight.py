"""Flight: hand-computed time and energy, collisions with a tower, Gauss-Markov navigation error."""

from __future__ import annotations

import math

import numpy as np
import pytest

from landsite.config import load_config
from landsite.errors import ConfigError, GeometryError, InputError, SimulatorError
from landsite.world.flight import (
    FlightModel,
    Navigation,
    first_contact,
    gauss_markov_step,
    leg_duration,
    power,
    surface_under,
)
from worlds import plaza, tower


def exact(**flight):
    """Flight configuration with the navigation error off (and overrides)."""
    return load_config(overrides={"flight": {"navigation_noise": False, **flight}}).flight


def test_leg_time_energy_and_odometry_hand_computed():
    cfg = exact()  # 10 m/s, 3 m/s, P = 250 + 4 v + 0.05 v^3 + 60 max(vz, 0)
    f = FlightModel(plaza(), cfg, np.random.default_rng(0), [50.0, 50.0, 60.0])
    a = f.fly_to([80.0, 90.0, 60.0])  # 50 m level at 10 m/s: 5 s at 250 + 40 + 50 = 340 W
    assert (a.duration, a.distance, a.energy) == pytest.approx((5.0, 50.0, 1700.0))
    b = f.fly_to([80.0, 90.0, 90.0])  # 30 m climb at 3 m/s: 10 s at 250 + 180 W
    assert (b.duration, b.distance, b.energy) == pytest.approx((10.0, 30.0, 4300.0))
    c = f.fly_to([92.0, 90.0, 60.0])  # 12 m and 30 m down: vertical bound, 10 s at v_h = 1.2 m/s
    assert c.duration == pytest.approx(10.0)
    assert c.energy == pytest.approx(10.0 * (250.0 + 4.0 * 1.2 + 0.05 * 1.2 ** 3))
    assert c.distance == pytest.approx(math.hypot(12.0, 30.0))
    d = f.fly_to([92.0, 90.0, 60.0], yaw=math.pi / 2)  # turn on the spot: 1 s at 90 deg/s, hover power
    assert (d.duration, d.distance, d.energy) == pytest.approx((1.0, 0.0, 250.0))
    h = f.hover(2.0)
    assert (h.duration, h.energy) == pytest.approx((2.0, 500.0))
    assert f.time == pytest.approx(28.0)
    assert f.distance == pytest.approx(50.0 + 30.0 + math.hypot(12.0, 30.0))
    assert f.energy == pytest.approx(1700.0 + 4300.0 + c.energy + 250.0 + 500.0)
    land = f.descend()  # 60 m at 3 m/s at hover power
    assert (land.duration, land.energy) == pytest.approx((20.0, 5000.0))
    np.testing.assert_allclose(land.end, [92.0, 90.0, 0.0])
    assert f.landed
    with pytest.raises(SimulatorError, match="landed"):
        f.fly_to([10.0, 10.0, 10.0])


def test_yaw_wraps_the_short_way():
    cfg = exact()
    assert leg_duration([0.0, 0.0, 0.0], math.radians(350.0), cfg) == pytest.approx(10.0 / 90.0)
    assert power(np.array([0.0, 10.0]), np.array([-1.0, 1.0]), cfg) == pytest.approx([250.0, 400.0])


def test_segment_through_a_tower_is_a_collision():
    cfg = exact()  # drone radius 0.5 m: contact where x + 0.5 reaches the west wall at x = 40 m
    f = FlightModel(tower(), cfg, np.random.default_rng(0), [20.0, 45.0, 20.0])
    leg = f.fly_to([70.0, 45.0, 20.0])
    assert leg.collision and f.crashed
    assert leg.collision_at[0] == pytest.approx(39.5, abs=0.11)
    assert leg.collision_at[1:] == pytest.approx([45.0, 20.0])
    assert leg.duration == pytest.approx(leg.collision_at[0] / 10.0 - 2.0, abs=0.02)
    with pytest.raises(SimulatorError, match="crashed"):
        f.hover(1.0)


def test_segments_that_miss_the_tower():
    cfg = exact()
    above = FlightModel(tower(), cfg, np.random.default_rng(0), [20.0, 45.0, 30.01])
    assert not above.fly_to([70.0, 45.0, 30.01]).collision  # 1 cm over the roof
    level = FlightModel(tower(), cfg, np.random.default_rng(0), [20.0, 45.0, 30.0])
    assert level.fly_to([70.0, 45.0, 30.0]).collision  # at roof height: contact
    beside = FlightModel(tower(), cfg, np.random.default_rng(0), [20.0, 39.4, 20.0])
    assert not beside.fly_to([70.0, 39.4, 20.0]).collision  # rotor tips 0.1 m from the south wall
    grazing = FlightModel(tower(), cfg, np.random.default_rng(0), [20.0, 39.6, 20.0])
    assert grazing.fly_to([70.0, 39.6, 20.0]).collision
    # a diagonal climb that clips the roof corner, and the same climb started further away
    assert first_contact(tower(), [30.0, 30.0, 5.0], [45.0, 45.0, 40.0], 0.5, 0.1) is not None
    assert first_contact(tower(), [20.0, 20.0, 31.0], [60.0, 60.0, 31.0], 0.5, 0.1) is None
    assert surface_under(tower(), [39.6, 39.4, 120.0], [45.0, 45.0, 45.0], 0.5) == pytest.approx(
        [30.0, 0.0, 0.0])


def test_gauss_markov_stationary_sigma_and_correlation():
    sigma, tau, n = 1.0, 300.0, 20000
    rng = np.random.default_rng(7)
    b0 = sigma * rng.standard_normal(n)
    b = b0.copy()
    for _ in range(30):  # tau in 30 uneven steps; exact discretisation makes the split irrelevant
        b = gauss_markov_step(b, tau / 30.0, sigma, tau, rng.standard_normal(n))
    assert np.std(b) == pytest.approx(sigma, rel=0.03)
    assert np.corrcoef(b0, b)[0, 1] == pytest.approx(math.exp(-1.0), abs=0.02)
    one = gauss_markov_step(b0, tau, sigma, tau, rng.standard_normal(n))
    assert np.corrcoef(b0, one)[0, 1] == pytest.approx(math.exp(-1.0), abs=0.02)
    assert np.std(one) == pytest.approx(sigma, rel=0.03)
    assert np.array_equal(gauss_markov_step(b0, 0.0, sigma, tau, rng.standard_normal(n)), b0)
    with pytest.raises(InputError, match="dt"):
        gauss_markov_step(b0, -1.0, sigma, tau, b0)


def test_navigation_starts_stationary_and_is_seeded():
    cfg = load_config().flight
    biases = np.array([Navigation(cfg, np.random.default_rng(s)).bias for s in range(3000)])
    np.testing.assert_allclose(biases.std(axis=0), [1.0, 1.0, 0.5], rtol=0.06)
    a, b = Navigation(cfg, np.random.default_rng(3)), Navigation(cfg, np.random.default_rng(3))
    assert np.array_equal(a.advance(12.0), b.advance(12.0))
    err = np.array([Navigation(cfg, np.random.default_rng(s)).attitude_error() for s in range(3000)])
    np.testing.assert_allclose(np.degrees(err.std(axis=0)), 0.3, rtol=0.06)
    assert not Navigation(exact(), np.random.default_rng(0)).bias.any()


def test_noisy_landing_lands_within_the_stated_error():
    cfg = load_config().flight  # sigma 1 m per horizontal axis
    city = plaza()
    errors = []
    for seed in range(300):
        f = FlightModel(city, cfg, np.random.default_rng(seed), [50.0, 50.0, 40.0])
        bias = f.nav.bias.copy()
        leg = f.descend()
        err = leg.end[:2] - [50.0, 50.0]
        errors.append(math.hypot(*err))
        # the touchdown is where the bias puts the drone; 13 s of drift moves it by well under 1 m
        assert np.linalg.norm(err + bias[:2]) < 1.5
    errors = np.array(errors)
    assert errors.max() < 4.0 * cfg.gnss_sigma  # Rayleigh: Pr(r > 4 sigma) = e^-8 per landing
    assert np.sqrt(np.mean(errors ** 2)) == pytest.approx(math.sqrt(2.0) * cfg.gnss_sigma, rel=0.12)
    assert np.mean(errors > 3.0 * cfg.gnss_sigma) < 0.03  # e^-4.5 = 1.1 %


def test_noisy_frames_believe_the_commanded_pose():
    cfg = load_config().flight
    f = FlightModel(plaza(), cfg, np.random.default_rng(1), [30.0, 30.0, 50.0], yaw=0.3)
    nav, true = f.nav_pose(), f.true_pose()
    assert (nav.x, nav.y, nav.z) == (30.0, 30.0, 50.0)
    np.testing.assert_allclose(true.position, [30.0, 30.0, 50.0] - f.nav.bias)
    assert (true.yaw, true.pitch, true.roll) == pytest.approx((0.3, 0.0, 0.0))
    assert 0 < abs(nav.pitch) < math.radians(2.0) and nav.yaw != 0.3


def test_the_bias_of_any_past_moment_is_kept():
    cfg = load_config().flight
    f = FlightModel(plaza(), cfg, np.random.default_rng(2), [30.0, 30.0, 50.0])
    start = f.nav.bias.copy()
    f.fly_to([60.0, 30.0, 50.0])  # 3 s
    after_leg, t_leg = f.nav.bias.copy(), f.time
    f.hover(10.0)
    np.testing.assert_array_equal(f.bias_at(0.0), start)
    np.testing.assert_array_equal(f.bias_at(t_leg), after_leg)  # a leg's end: its bias
    np.testing.assert_array_equal(f.bias_at(t_leg + 5.0), after_leg)  # during the hover: still
    np.testing.assert_array_equal(f.bias_at(f.time), f.nav.bias)
    assert not np.array_equal(start, after_leg)
    with pytest.raises(InputError, match="outside the mission so far"):
        f.bias_at(f.time + 1.0)


def test_bad_inputs():
    cfg = exact()
    with pytest.raises(GeometryError, match="inside an object"):
        FlightModel(tower(), cfg, np.random.default_rng(0), [45.0, 45.0, 20.0])
    with pytest.raises(GeometryError, match="at or below the ground"):
        FlightModel(plaza(), cfg, np.random.default_rng(0), [45.0, 45.0, -2.0])
    f = FlightModel(plaza(), cfg, np.random.default_rng(0), [45.0, 45.0, 20.0])
    with pytest.raises(GeometryError, match="at or below the ground"):
        f.fly_to([45.0, 45.0, 0.0])
    with pytest.raises(InputError, match="finite"):
        f.fly_to([45.0, float("nan"), 10.0])
    with pytest.raises(InputError, match="3 numbers"):
        f.fly_to([45.0, 10.0])
    with pytest.raises(InputError, match="hover time"):
        f.hover(-1.0)
    # outside the flight envelope: beyond the area, above the ceiling; the message gives the range
    with pytest.raises(GeometryError, match=r"x must be in \[0, 100\] m and y in \[0, 100\] m"):
        f.fly_to([1e6, 45.0, 20.0])
    with pytest.raises(GeometryError, match=r"altitude must be in \(0, 500\] m"):
        f.fly_to([45.0, 45.0, 1e9])
    assert f.fly_to([100.0, 0.0, 500.0]).distance > 0  # the edges belong to the envelope
    with pytest.raises(ConfigError, match="max_horizontal_speed"):
        load_config(overrides={"flight": {"max_horizontal_speed": 0.0}})
    with pytest.raises(ConfigError, match="unknown key 'flight.speed'"):
        load_config(overrides={"flight": {"speed": 3.0}})
