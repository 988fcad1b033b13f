"""Flight of the drone over the city: kinematics, energy, collisions against the true DSM, navigation error.

Kinematics. A leg flies the commanded displacement in a straight line at constant velocity; its
duration is the largest of the horizontal time (horizontal distance / ``max_horizontal_speed``), the
vertical time (|dz| / ``max_vertical_speed``) and the yaw time (|dyaw| / ``max_yaw_rate_deg``).

Power and energy. P = P_hover + c1 v_h + c3 v_h^3 + c_climb max(v_z, 0) (W) at the leg's horizontal
speed v_h and vertical speed v_z (m/s); the energy of a leg is P times its duration (J).

Navigation error. What navigation believes is the commanded position; the controller holds it there,
so the true position is ``commanded - b`` where ``b`` is a first-order Gauss-Markov GNSS bias
(stationary standard deviation sigma, correlation time tau), advanced over each interval dt with the
exact discretisation ``b <- e^{-dt/tau} b + sigma sqrt(1 - e^{-2 dt/tau}) w``, w ~ N(0, 1). The true
attitude is level with the commanded yaw; the navigation's attitude estimate adds a white error of
``attitude_sigma_deg`` per axis, drawn per capture. Frames carry the navigation pose; the renderer
uses the true one.

Collisions. The true path of every leg (and of every hover, as the bias drifts) is sampled at steps of
at most half a texel; the drone, a disk of ``drone_radius``, collides where its z is at or below the
highest texel whose square comes within that radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from landsite.config import FlightConfig
from landsite.errors import GeometryError, InputError, SimulatorError
from landsite.sensing.camera import BodyPose
from landsite.validate import finite_number, finite_vector
from landsite.world.city import City


def wrap_angle(a):
    """Angle(s) (rad) wrapped into [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi


# --------------------------------------------------------------------------------------------
# Kinematics and power
# --------------------------------------------------------------------------------------------


def leg_duration(displacement, dyaw: float, cfg: FlightConfig) -> float:
    """Duration (s) of a straight leg of ``displacement`` (3,) m with a yaw change ``dyaw`` (rad).

    The largest of the horizontal, vertical and yaw times at the speed limits.

    >>> leg_duration([30.0, 40.0, 6.0], 0.0, FlightConfig())  # 50 m at 10 m/s vs 6 m at 3 m/s
    5.0
    """
    d = finite_vector("displacement", displacement, 3)
    th = math.hypot(d[0], d[1]) / cfg.max_horizontal_speed
    tv = abs(d[2]) / cfg.max_vertical_speed
    ty = abs(float(wrap_angle(dyaw))) / math.radians(cfg.max_yaw_rate_deg)
    return max(th, tv, ty)


def power(horizontal_speed, vertical_speed, cfg: FlightConfig):
    """Electrical power (W) at horizontal speed v_h >= 0 and vertical speed v_z (m/s, + up); vectorised.

    P = P_hover + c1 v_h + c3 v_h^3 + c_climb max(v_z, 0).
    """
    vh = np.asarray(horizontal_speed, dtype=np.float64)
    vz = np.asarray(vertical_speed, dtype=np.float64)
    p = (cfg.hover_power + cfg.forward_power_linear * vh + cfg.forward_power_cubic * vh ** 3
         + cfg.climb_power * np.maximum(vz, 0.0))
    return float(p) if p.ndim == 0 else p


# --------------------------------------------------------------------------------------------
# Gauss-Markov bias
# --------------------------------------------------------------------------------------------


def gauss_markov_step(b, dt: float, sigma, tau: float, w):
    """One exact step of a first-order Gauss-Markov process.

    ``b' = e^{-dt/tau} b + sigma sqrt(1 - e^{-2 dt/tau}) w``: the stationary law N(0, sigma^2) is kept
    and corr(b(t), b(t + dt)) = e^{-dt/tau}, whatever the step dt (s) >= 0.

    Parameters
    ----------
    b : array, current state (m)
    dt : float, step (s), >= 0
    sigma : float or array, stationary standard deviation (m), broadcast against ``b``
    tau : float, correlation time (s), > 0
    w : array like ``b``, standard normal draws
    """
    if not dt >= 0 or not math.isfinite(dt):
        raise InputError(f"Gauss-Markov step dt must be finite and >= 0 s, got {dt!r}")
    if not tau > 0:
        raise InputError(f"Gauss-Markov correlation time must be > 0 s, got {tau!r}")
    phi = math.exp(-dt / tau)
    q = math.sqrt(-math.expm1(-2.0 * dt / tau))
    return phi * np.asarray(b) + np.asarray(sigma) * q * np.asarray(w)


class Navigation:
    """The navigation error: a 3-axis Gauss-Markov position bias and a per-capture attitude error.

    Parameters
    ----------
    cfg : FlightConfig
    rng : numpy.random.Generator
        The only source of randomness of the navigation error.
    """

    def __init__(self, cfg: FlightConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.enabled = bool(cfg.navigation_noise)
        self.sigma = np.array([cfg.gnss_sigma, cfg.gnss_sigma, cfg.gnss_sigma_vertical])
        if self.enabled:
            self.bias = self.sigma * rng.standard_normal(3)  # stationary start
        else:
            self.bias = np.zeros(3)

    def advance(self, dt: float) -> np.ndarray:
        """Advance the bias by ``dt`` s; return the new bias (3,) m (navigation - true)."""
        if self.enabled and dt > 0:
            self.bias = gauss_markov_step(self.bias, dt, self.sigma, self.cfg.gnss_tau,
                                          self.rng.standard_normal(3))
        return self.bias.copy()

    def attitude_error(self) -> np.ndarray:
        """A fresh attitude estimate error (yaw, pitch, roll) in rad (zeros when disabled)."""
        if not self.enabled or self.cfg.attitude_sigma_deg == 0:
            return np.zeros(3)
        return math.radians(self.cfg.attitude_sigma_deg) * self.rng.standard_normal(3)


# --------------------------------------------------------------------------------------------
# Collisions against the true DSM
# --------------------------------------------------------------------------------------------


def check_envelope(p, bounds, cfg: FlightConfig, what: str) -> np.ndarray:
    """``p`` (3,) m as float64 if it lies in the flight envelope: over the area ``bounds``
    (x_min, y_min, x_max, y_max) m and at an altitude in (0, ``cfg.max_altitude``] m; else
    :class:`GeometryError` naming the point and the allowed range.

    >>> from landsite.config import FlightConfig
    >>> try:
    ...     check_envelope([50.0, 20.0, 1e9], (0.0, 0.0, 100.0, 100.0), FlightConfig(), "camera")
    ... except GeometryError as exc:
    ...     print(exc)
    camera (50, 20, 1e+09) m is outside the flight envelope: the altitude must be in (0, 500] m
    """
    p = finite_vector(what, p, 3)
    x_min, y_min, x_max, y_max = (float(b) for b in bounds)
    where = f"{what} ({p[0]:.6g}, {p[1]:.6g}, {p[2]:.6g}) m is outside the flight envelope"
    if not (x_min <= p[0] <= x_max and y_min <= p[1] <= y_max):
        raise GeometryError(f"{where}: x must be in [{x_min:g}, {x_max:g}] m and y in [{y_min:g}, "
                            f"{y_max:g}] m (the city area)")
    if not 0.0 < p[2] <= cfg.max_altitude:
        below = " (at or below the ground)" if p[2] <= 0.0 else ""
        raise GeometryError(f"{where}{below}: the altitude must be in (0, {cfg.max_altitude:g}] m")
    return p


def surface_under(city: City, x, y, radius: float) -> np.ndarray:
    """Highest surface (m) within ``radius`` m of each point (x, y); vectorised over points.

    A texel counts when its square comes within ``radius`` of the point. Outside the city area the
    ground (0 m) is assumed.

    Parameters
    ----------
    x, y : (n,) arrays (m)
    radius : float (m), >= 0

    Returns
    -------
    (n,) float64 heights (m)
    """
    x = np.atleast_1d(np.asarray(x, dtype=np.float64))
    y = np.atleast_1d(np.asarray(y, dtype=np.float64))
    g, tex = city.grid, city.texel
    m = math.ceil(radius / tex) + 1
    off = np.arange(-m, m + 1)
    ci = np.floor((y - g.y0) / tex).astype(np.int64)
    cj = np.floor((x - g.x0) / tex).astype(np.int64)
    ii = ci[:, None, None] + off[None, :, None]
    jj = cj[:, None, None] + off[None, None, :]
    gy = np.maximum(np.abs(g.y0 + (ii + 0.5) * tex - y[:, None, None]) - 0.5 * tex, 0.0)
    gx = np.maximum(np.abs(g.x0 + (jj + 0.5) * tex - x[:, None, None]) - 0.5 * tex, 0.0)
    near = gx * gx + gy * gy <= radius * radius
    inside = (ii >= 0) & (ii < g.rows) & (jj >= 0) & (jj < g.cols)
    h = np.where(inside, city.height[np.clip(ii, 0, g.rows - 1), np.clip(jj, 0, g.cols - 1)], 0.0)
    return np.where(near, h, 0.0).reshape(len(x), -1).max(axis=1)


def first_contact(city: City, p0, p1, radius: float, step: float) -> float | None:
    """Fraction in [0, 1] of the straight path p0 -> p1 (m) at its first contact with the DSM, or None.

    The path is sampled every ``step`` m (at most half a texel), both ends included; contact is where
    the drone's z is at or below :func:`surface_under` its position.
    """
    p0 = finite_vector("p0", p0, 3)
    p1 = finite_vector("p1", p1, 3)
    step = min(step, 0.5 * city.texel)
    top = float(city.height.max(initial=0.0))
    if min(p0[2], p1[2]) > top:
        return None
    n = max(math.ceil(np.linalg.norm(p1 - p0) / step), 1)
    s = np.linspace(0.0, 1.0, n + 1)
    pts = p0[None, :] + s[:, None] * (p1 - p0)[None, :]
    low = pts[:, 2] <= top
    if not low.any():
        return None
    idx = np.flatnonzero(low)
    hit = pts[idx, 2] <= surface_under(city, pts[idx, 0], pts[idx, 1], radius)
    if not hit.any():
        return None
    return float(s[idx[np.argmax(hit)]])


# --------------------------------------------------------------------------------------------
# The flight model
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Leg:
    """One flown interval (a leg, a hover or the landing descent), measured on the TRUE path.

    Attributes
    ----------
    duration : float, s
    distance : float, true path length (m)
    energy : float, J
    start, end : (3,) float64, true positions (m) at the start and the end (contact point if any)
    collision_at : (3,) float64 true point of first contact with the DSM, or None
    """

    duration: float
    distance: float
    energy: float
    start: np.ndarray
    end: np.ndarray
    collision_at: np.ndarray | None = None

    @property
    def collision(self) -> bool:
        """The leg ended against the DSM."""
        return self.collision_at is not None


class FlightModel:
    """The drone's state: clock, commanded (navigation) pose, true pose, odometry, navigation error.

    Parameters
    ----------
    city : City
        The true world; collisions are checked against ``city.height`` as it is at each call.
    cfg : FlightConfig
    rng : numpy.random.Generator
        Source of the navigation error.
    start : (3,) float, m
        Commanded start position; must be above the ground and the surface under the drone.
    yaw : float, rad
    """

    def __init__(self, city: City, cfg: FlightConfig, rng: np.random.Generator, start,
                 yaw: float = 0.0) -> None:
        self.city = city
        self.cfg = cfg
        self.nav = Navigation(cfg, rng)
        self.commanded = finite_vector("start position", start, 3)
        self.yaw = float(wrap_angle(finite_number("start yaw", yaw)))
        self.time = 0.0
        self.distance = 0.0
        self.energy = 0.0
        self.crashed = False
        self.landed = False
        self._bias_times = [0.0]
        self._biases = [self.nav.bias.copy()]
        self.check_free(self.true_position, "start position")

    # -- state ---------------------------------------------------------------------------------

    @property
    def true_position(self) -> np.ndarray:
        """(3,) true position (m): commanded minus the navigation bias."""
        return self.commanded - self.nav.bias

    @property
    def done(self) -> bool:
        """The flight is over (landed or crashed)."""
        return self.crashed or self.landed

    def bias_at(self, t: float) -> np.ndarray:
        """(3,) navigation bias (m, navigation - true) in effect at mission time ``t`` (s): the bias
        after the last leg that ended at or before ``t``."""
        t = finite_number("bias time (s)", t)
        if not 0.0 <= t <= self.time + 1e-9:
            raise InputError(f"bias time {t:g} s is outside the mission so far [0, {self.time:g}] s")
        k = int(np.searchsorted(self._bias_times, t + 1e-9, side="right")) - 1
        return self._biases[k].copy()

    def _log_bias(self) -> None:
        self._bias_times.append(self.time)
        self._biases.append(self.nav.bias.copy())

    def true_pose(self) -> BodyPose:
        """True body pose: true position, commanded yaw, level."""
        x, y, z = self.true_position
        return BodyPose(x, y, z, self.yaw, 0.0, 0.0)

    def nav_pose(self) -> BodyPose:
        """The navigation's belief: commanded position, true attitude plus a fresh attitude error."""
        e = self.nav.attitude_error()
        x, y, z = self.commanded
        return BodyPose(x, y, z, float(wrap_angle(self.yaw + e[0])), float(e[1]), float(e[2]))

    def check_free(self, p, what: str) -> None:
        """Raise :class:`GeometryError` if the true point ``p`` (m) is outside the flight envelope
        (:func:`check_envelope`) or inside the DSM."""
        p = check_envelope(p, self.city.grid.bounds, self.cfg, what)
        h = float(surface_under(self.city, p[0], p[1], self.cfg.drone_radius)[0])
        if p[2] <= h:
            raise GeometryError(f"{what} ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m is inside an object "
                                f"{h:.2f} m tall (building, tree or other)")

    def _require_flying(self) -> None:
        if self.crashed:
            raise SimulatorError("the drone has crashed; reset the simulator")
        if self.landed:
            raise SimulatorError("the drone has landed; reset the simulator")

    # -- motion --------------------------------------------------------------------------------

    def _advance(self, target, yaw: float, duration: float, vh: float, vz: float) -> Leg:
        """Move the commanded pose to ``target``/``yaw`` over ``duration`` s; check the true path."""
        p0 = self.true_position
        self.nav.advance(duration)
        p1 = target - self.nav.bias
        frac = first_contact(self.city, p0, p1, self.cfg.drone_radius, self.cfg.collision_step)
        hit = None
        if frac is not None:
            hit = p0 + frac * (p1 - p0)
            duration *= frac
            p1 = hit
            self.crashed = True
        duration = float(duration)
        dist = float(np.linalg.norm(p1 - p0))
        energy = float(power(vh, vz, self.cfg) * duration)
        self.commanded = p1 + self.nav.bias if hit is not None else np.array(target, dtype=np.float64)
        self.yaw = float(wrap_angle(yaw))
        self.time += duration
        self.distance += dist
        self.energy += energy
        self._log_bias()
        return Leg(duration, dist, energy, p0, p1.copy(), None if hit is None else hit.copy())

    def fly_to(self, target, yaw: float | None = None) -> Leg:
        """Fly straight to the commanded ``target`` (3,) m, turning to ``yaw`` rad (None keeps it).

        A target at or below the ground raises :class:`GeometryError`; a path into the DSM ends in a
        collision (``Leg.collision_at``) and the model is then ``crashed``.
        """
        self._require_flying()
        target = check_envelope(target, self.city.grid.bounds, self.cfg, "fly_to target")
        yaw = self.yaw if yaw is None else finite_number("yaw", yaw)
        d = target - self.commanded
        dyaw = float(wrap_angle(yaw - self.yaw))
        duration = leg_duration(d, dyaw, self.cfg)
        vh = math.hypot(d[0], d[1]) / duration if duration > 0 else 0.0
        vz = d[2] / duration if duration > 0 else 0.0
        return self._advance(target, yaw, duration, vh, vz)

    def hover(self, dt: float) -> Leg:
        """Hold the commanded pose for ``dt`` s (the true position drifts with the bias)."""
        self._require_flying()
        dt = finite_number("hover time", dt)
        if dt < 0:
            raise InputError(f"hover time must be >= 0 s, got {dt!r}")
        return self._advance(self.commanded.copy(), self.yaw, dt, 0.0, 0.0)

    def descend(self) -> Leg:
        """Descend vertically from the commanded position until the drone touches the surface.

        The true path runs from the true position down towards the ground at the true horizontal
        position at touchdown time (the bias drifts during the descent); the first contact with the
        DSM (``surface_under`` the drone's disk) is the touchdown point, ``Leg.end``. The model is then
        ``landed``.
        """
        self._require_flying()
        p0 = self.true_position
        h0 = float(surface_under(self.city, p0[0], p0[1], self.cfg.drone_radius)[0])
        t_guess = max(p0[2] - h0, 0.0) / self.cfg.max_vertical_speed
        self.nav.advance(t_guess)
        end = self.commanded - self.nav.bias
        end[2] = 0.0
        frac = first_contact(self.city, p0, end, self.cfg.drone_radius, self.cfg.collision_step)
        frac = 1.0 if frac is None else frac
        touch = p0 + frac * (end - p0)
        touch[2] = max(float(surface_under(self.city, touch[0], touch[1], self.cfg.drone_radius)[0]), 0.0)
        duration = float(max(p0[2] - touch[2], 0.0) / self.cfg.max_vertical_speed)
        dist = float(np.linalg.norm(touch - p0))
        energy = float(power(0.0, -self.cfg.max_vertical_speed, self.cfg) * duration)
        self.commanded = touch + self.nav.bias
        self.time += duration
        self.distance += dist
        self.energy += energy
        self.landed = True
        self._log_bias()
        return Leg(duration, dist, energy, p0, touch.copy(), None)
