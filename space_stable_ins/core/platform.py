"""The four-gimbal space-stable platform of Figure 1 (Sect. 3.1): kinematics, plant, loop check, monitor.

Gimbals, from the inside out (Sect. 3.1): stable element (SE), inner, middle,
outer.  Axes and angles (pick-offs):

    C_b^p = R_z(se) R_x(inner) R_y(middle) R_z(outer)          (R_a: rotation about a)

the SE axis is z_p (the polar axis, so the SE turns against the inner gimbal
at Earth rate), the inner axis x, the middle axis y, the outer axis the hull's
yaw axis z_b.  C_b^p is the matrix of Eq. (8).  With the inner angle at 0 the
SE, inner and middle axes are orthogonal.  Three gimbals (the outer locked)
lock when |inner| -> 90 deg (the SE and middle axes align, e.g. a turn from
north to east at the equator); the redundant outer gimbal is driven from the
inner-gimbal pick-off (Sect. 3.1), outer rate = k inner / sin(middle), so the
inner angle stays near 0 and the platform never locks, except near the poles
where the outer axis lines up with the SE axis (|sin middle| ~ cos L: the
outer loses authority there).

Plant (one step per IMU sample, :func:`plant_step`).  The SE is a rigid body
with inertia J (p-frame diagonal) held by three torquers on the SE, inner and
middle bearings; the gimbals are massless (their inertia is in J), the outer
gimbal is rate-servoed (gain, slew limit).  With the gimbal axes a_k in p and
their reciprocal basis b_k (columns of A^-T), bearing torques tau_k give the SE
the torque sum tau_k b_k, and the bearing rates are b_k . (hull rate - outer
rate a_out - SE rate).  So:
* torquers: tau_k = a_k . tau_cmd, clipped to +-torquer_limit (unclipped the SE
  receives exactly tau_cmd);
* bearing friction: viscous c_v per bearing (implicit in the SE rate) and
  Coulomb c_c sign(rate) of the hull-side bearing rate, linear within
  +-width (the SE's own residual rate is negligible beside the hull's; stiction
  is not modelled);
* disturbance: a constant torque plus mass unbalance (m r) x f^p;
* J d(omega_res)/dt = sum of the above; theta_res is the SE's rotation
  vector off its gyro reference, integrated from omega_res to second order
  (Bortz: d theta = (omega + theta x omega / 2) dt, the coning term).  Near gimbal lock
  the b_k grow without bound: the hull drags the SE through the friction.
The comagnetometers (comagnetometer.py) measure omega_res (rate mode) or
theta_res (angle mode); the configured instrument errors (errors.py) remain
the drift of the reference.  The indicated rate for the navigation computer is
the rate output, or in angle mode the rotation between consecutive measured
attitudes per dt (so composing the increments gives the measured attitude).

Loop check (:func:`check_loop`): margins of the discrete loop (servo.margins)
from bandwidth, gains and command delay; an unstable loop or one below the
minimum margins raises :class:`LoopStabilityError` with the computed margins.
Run time: :func:`status_code` / :func:`divergence_message` stop a run whose
residual, gimbal geometry, sensor range or torquers show that the loop has
diverged (:class:`PlatformDivergence`), before the mechanization sees it.
"""

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation

from . import comagnetometer as cm
from . import servo as sv
from . import units as u
from .transform import rotvec_into


class PlatformError(ValueError):
    """A platform configuration or run that cannot go on (message says why)."""


class LoopStabilityError(PlatformError):
    """The servo loop is unstable or has less than the minimum margins; ``margins`` holds them."""

    def __init__(self, message: str, margins: sv.LoopMargins | None) -> None:
        super().__init__(message)
        self.margins = margins


class PlatformDivergence(PlatformError):
    """The platform loop diverged at run time (``code``, ``t`` s)."""

    def __init__(self, message: str, code: int, t: float) -> None:
        super().__init__(message)
        self.code, self.t = code, t


# ---------------------------------------------------------------------------------------------
# kinematics (numpy, for the nodes, reports and tests)

def C_bp_from_gimbals(se: float, inner: float, middle: float, outer: float) -> np.ndarray:
    """C_b^p = R_z(se) R_x(inner) R_y(middle) R_z(outer) (Eq. 8's matrix from the four pick-offs)."""
    return (Rotation.from_euler("ZXY", [se, inner, middle]) * Rotation.from_euler("Z", outer)).as_matrix()


def gimbals_from_C_bp(C_bp: np.ndarray, outer: float) -> tuple[float, float, float]:
    """(se, inner, middle) for a given outer angle; inner in [-90, 90] deg (ZXY decomposition)."""
    c, s = math.cos(outer), math.sin(outer)
    M = np.asarray(C_bp, float) @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    inner = math.asin(max(-1.0, min(1.0, M[2, 1])))
    return math.atan2(-M[0, 1], M[1, 1]), inner, math.atan2(-M[2, 0], M[2, 2])


def outer_for_zero_inner(C_bp: np.ndarray) -> float:
    """Outer angle that puts the inner gimbal at 0 for this C_b^p (the outer servo's target)."""
    c = np.asarray(C_bp, float)[2]
    return math.atan2(-c[1], c[0])


def gimbal_axes(se: float, inner: float, middle: float, outer: float) -> np.ndarray:
    """Axes (3, 4) in the p-frame, columns SE, inner, middle, outer."""
    Rz, Rx, Ry = (Rotation.from_euler(a, v) for a, v in (("Z", se), ("X", inner), ("Y", middle)))
    ez, ex, ey = np.eye(3)[2], np.eye(3)[0], np.eye(3)[1]
    return np.column_stack([ez, Rz.apply(ex), (Rz * Rx).apply(ey), (Rz * Rx * Ry).apply(ez)])


def lock_metric(se: float, inner: float, middle: float, outer: float = 0.0) -> float:
    """|det [a_se a_inner a_middle]| = |cos inner|: 1 orthogonal, 0 gimbal lock of the torquing axes."""
    return abs(np.linalg.det(gimbal_axes(se, inner, middle, outer)[:, :3]))


# ---------------------------------------------------------------------------------------------
# configuration

@dataclass(frozen=True)
class GimbalPlant:
    """Mechanics of the platform, SI (see module docstring)."""

    gimbals: int = 4                          # 4: outer gimbal servoed; 3: outer locked at its start angle
    inertia: tuple = (0.1, 0.1, 0.1)          # kg m^2 about x_p, y_p, z_p
    viscous_friction: float = 0.005           # N m s/rad per bearing
    coulomb_friction: float = 0.02            # N m per bearing
    coulomb_width: float = 1e-5               # rad/s, Coulomb friction linear within +-width
    torquer_limit: float = 2.0                # N m per torquer
    unbalance: tuple = (0.0, 0.0, 0.0)        # kg m, m r_cg in the p-frame
    disturbance: tuple = (0.0, 0.0, 0.0)      # N m, constant, p-frame
    outer_gain: float = 2.0                   # 1/s, outer servo: rate = gain inner / sin(middle)
    outer_rate_limit: float = 0.5             # rad/s

    def check(self) -> "GimbalPlant":
        if self.gimbals not in (3, 4):
            raise ValueError(f"gimbals must be 3 or 4, got {self.gimbals!r}")
        if len(self.inertia) != 3 or not all(j > 0 for j in self.inertia):
            raise ValueError(f"inertia must be 3 values > 0, got {self.inertia!r}")
        for name in ("viscous_friction", "coulomb_friction"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("coulomb_width", "torquer_limit", "outer_gain", "outer_rate_limit"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        return self


@dataclass(frozen=True)
class MonitorLimits:
    """Run-time divergence detection (``enabled=False``: only non-finite values stop a run)."""

    max_angle: float = 1.0 * u.DEG            # |theta_res| or |theta_hat| above this: diverged
    min_lock_metric: float = math.cos(math.radians(85.0))   # |cos inner| below this: gimbal lock
    max_saturated_s: float = 0.0              # comagnetometer at its range longer than this
    max_torquer_saturated_s: float = 1.0      # a torquer at its limit longer than this
    enabled: bool = True


@dataclass(frozen=True)
class PlatformConfig:
    """Everything the four-gimbal platform model needs; the scenario's ``platform:`` section."""

    plant: GimbalPlant = field(default_factory=GimbalPlant)
    sensor: cm.Comagnetometer = field(default_factory=cm.Comagnetometer)
    servo: sv.ServoDesign = field(default_factory=sv.ServoDesign)
    sample_rate_hz: float = 200.0             # servo rate = IMU rate
    command_delay_samples: int = 1            # batch engine (the graph's is the simulator's parameter)
    min_phase_margin_deg: float = 30.0
    min_gain_margin_db: float = 6.0
    monitor: MonitorLimits = field(default_factory=MonitorLimits)
    settle_s: float = 60.0                    # isolation statistics start after this

    @property
    def dt(self) -> float:
        return 1.0 / self.sample_rate_hz

    @classmethod
    def legacy(cls, gains: sv.ServoGains, plant: Any, sample_rate_hz: float) -> "PlatformConfig":
        """The single-inertia ServoPlant + ServoController loop (ideal sensor) as a config, for check_loop."""
        J = float(plant.inertia)
        return cls(plant=GimbalPlant(inertia=(J, J, J), viscous_friction=float(plant.friction),
                                     coulomb_friction=0.0),
                   sensor=cm.Comagnetometer(mode="rate", bandwidth_hz=math.inf, range=math.inf),
                   servo=sv.ServoDesign(loop_hz=gains.bandwidth_hz, zeta=gains.zeta,
                                           integral_ratio=gains.integral_ratio),
                   sample_rate_hz=float(sample_rate_hz))


def replace_servo(config: PlatformConfig, **changes: Any) -> PlatformConfig:
    """A copy of ``config`` with servo design fields changed (e.g. ``loop_hz``)."""
    return replace(config, servo=replace(config.servo, **changes))


def replace_sensor(config: PlatformConfig, **changes: Any) -> PlatformConfig:
    """A copy of ``config`` with comagnetometer fields changed (e.g. ``bandwidth_hz``, ``mode``)."""
    return replace(config, sensor=replace(config.sensor, **changes))


def loop_margins(config: PlatformConfig, command_delay_s: float | None = None) -> sv.LoopMargins:
    """:class:`servo.LoopMargins` of the configured loop (worst axis) for a command delay (s)."""
    d = config.command_delay_samples if command_delay_s is None else delay_samples(config, command_delay_s)
    return sv.margins(config.plant.inertia, config.plant.viscous_friction, config.sensor, config.servo,
                         config.dt, d)


def delay_samples(config: PlatformConfig, command_delay_s: float) -> int:
    d = command_delay_s * config.sample_rate_hz
    if abs(d - round(d)) > 1e-6 or round(d) < 1:
        raise PlatformError(f"command delay {command_delay_s!r} s is not a whole number >= 1 of samples "
                            f"at {config.sample_rate_hz:g} Hz")
    return round(d)


def check_loop(config: PlatformConfig, command_delay_s: float | None) -> sv.LoopMargins:
    """Margins of the loop for this command delay; raises :class:`LoopStabilityError` if unusable.

    Unusable: closed loop unstable, phase margin < ``min_phase_margin_deg`` or
    gain margin < ``min_gain_margin_db``.  The message gives the computed
    margins and the configuration they come from."""
    m = loop_margins(config, command_delay_s)
    problems = []
    if not m.stable:
        problems.append("closed loop unstable")
    if not m.phase_margin_deg >= config.min_phase_margin_deg:
        problems.append(f"phase margin {m.phase_margin_deg:.1f} deg < {config.min_phase_margin_deg:g} deg")
    if m.gain_margin_db < config.min_gain_margin_db:      # nan: no phase crossover, no gain limit
        problems.append(f"gain margin {m.gain_margin_db:.1f} dB < {config.min_gain_margin_db:g} dB")
    if problems:
        raise LoopStabilityError(
            f"platform servo loop refused ({'; '.join(problems)}): {m.describe()}; {describe(config)}", m)
    return m


def describe(config: PlatformConfig) -> str:
    s = config.sensor
    bw = "ideal" if s.ideal else f"{s.bandwidth_hz:g} Hz"
    return (f"comagnetometer {s.mode} mode, bandwidth {bw}, servo loop {config.servo.loop_hz:.4g} Hz "
            f"(zeta {config.servo.zeta:g}, integral ratio {config.servo.integral_ratio:g}), "
            f"{config.sample_rate_hz:g} Hz servo rate, {config.plant.gimbals} gimbals")


# ---------------------------------------------------------------------------------------------
# the plant, one step per sample (numba; shared by simulator.PlatformSensorSimulatorCore and batch)

# state layout (indices 23 and 25 unused)
PS_W, PS_TH, PS_OUT, PS_OUTR, PS_SX, PS_Y = slice(0, 3), slice(3, 6), 6, 7, slice(8, 14), slice(14, 17)
PS_YPREV, PS_GR, PS_INNER, PS_LOCK, PS_AUTH = slice(17, 20), slice(20, 23), 24, 26, 27
PS_NSAT, PS_TSAT, PS_RUNSAT, PS_RUNTSAT, PS_WIND = 28, 29, 30, 31, slice(32, 35)
PS_SIZE = 35
# parameter layout
PP_SENSOR = 17
PP_SIZE = PP_SENSOR + cm.S_SIZE
# monitor limits layout
LIM_ANGLE, LIM_LOCK, LIM_SAT, LIM_TSAT, LIM_ON = 0, 1, 2, 3, 4

STATUS_OK, STATUS_ANGLE, STATUS_LOCK, STATUS_SATURATED, STATUS_TORQUER, STATUS_NONFINITE, STATUS_ESTIMATE = range(7)


def plant_params(config: PlatformConfig) -> np.ndarray:
    p, dt = config.plant, config.dt
    out = np.zeros(PP_SIZE)
    out[0:3] = p.inertia
    out[3], out[4], out[5], out[6] = p.viscous_friction, p.coulomb_friction, p.coulomb_width, p.torquer_limit
    out[7:10] = p.unbalance
    out[10:13] = p.disturbance
    out[14], out[15], out[16] = p.outer_gain, p.outer_rate_limit, p.gimbals
    out[PP_SENSOR:] = config.sensor.params(dt)
    return out


def monitor_limits(config: PlatformConfig) -> np.ndarray:
    m = config.monitor
    return np.array([m.max_angle, m.min_lock_metric, round(m.max_saturated_s * config.sample_rate_hz),
                     round(m.max_torquer_saturated_s * config.sample_rate_hz), float(m.enabled)])


def initial_state(config: PlatformConfig, C_bp: np.ndarray) -> np.ndarray:
    """Plant state at rest, the outer gimbal where the inner is at 0 (also the locked angle of 3 gimbals)."""
    s = np.zeros(PS_SIZE)
    s[PS_OUT] = outer_for_zero_inner(C_bp)
    s[PS_INNER] = gimbals_from_C_bp(C_bp, s[PS_OUT])[1]
    s[PS_LOCK] = 1.0
    return s


@njit(cache=True, nogil=True)
def _solve3(M, r, x):
    """x[0:3] = M^-1 r (Cramer's rule)."""
    c0 = M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1]
    c1 = M[1, 2] * M[2, 0] - M[1, 0] * M[2, 2]
    c2 = M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]
    d = 1.0 / (M[0, 0] * c0 + M[0, 1] * c1 + M[0, 2] * c2)
    x0 = (r[0] * c0 + M[0, 1] * (M[1, 2] * r[2] - r[1] * M[2, 2]) + M[0, 2] * (r[1] * M[2, 1] - M[1, 1] * r[2])) * d
    x1 = (M[0, 0] * (r[1] * M[2, 2] - M[1, 2] * r[2]) + r[0] * c1 + M[0, 2] * (M[1, 0] * r[2] - r[1] * M[2, 0])) * d
    x2 = (M[0, 0] * (M[1, 1] * r[2] - r[1] * M[2, 1]) + M[0, 1] * (r[1] * M[2, 0] - M[1, 0] * r[2]) + r[0] * c2) * d
    x[0], x[1], x[2] = x0, x1, x2


@njit(cache=True, nogil=True)
def _relative_rotvec(ax, ay, az, bvec, Ra, Rb, M, out):
    """out = rotation vector of exp([a])^T exp([b]) (scratch 3x3 arrays Ra, Rb, M)."""
    rotvec_into(ax, ay, az, Ra)
    rotvec_into(bvec[0], bvec[1], bvec[2], Rb)
    for i in range(3):
        for j in range(3):
            M[i, j] = Ra[0, i] * Rb[0, j] + Ra[1, i] * Rb[1, j] + Ra[2, i] * Rb[2, j]
    vx, vy, vz = 0.5 * (M[2, 1] - M[1, 2]), 0.5 * (M[0, 2] - M[2, 0]), 0.5 * (M[1, 0] - M[0, 1])
    sn = math.sqrt(vx * vx + vy * vy + vz * vz)
    k = math.asin(min(sn, 1.0)) / sn if sn > 1e-12 else 1.0
    out[0], out[1], out[2] = k * vx, k * vy, k * vz


def workspace() -> tuple[np.ndarray, np.ndarray]:
    """Scratch arrays for :func:`plant_step` (allocate once per run, not per sample)."""
    return np.empty((4, 3, 3)), np.empty((8, 3))


@njit(cache=True, nogil=True)
def plant_step(s: np.ndarray, p: np.ndarray, C_pi: np.ndarray, C_bi: np.ndarray, w_ib_b: np.ndarray,
               tau_cmd: np.ndarray, f_p: np.ndarray, noise: np.ndarray, dt: float, wm: np.ndarray,
               wv: np.ndarray) -> None:
    """Advance the platform one sample (see module docstring); updates state ``s`` in place.

    C_pi: true SE attitude (start of the sample); C_bi, w_ib_b: hull attitude
    C_b^i and inertial rate (body frame) at mid-sample; tau_cmd: torque
    command (p-frame) applied over the sample; f_p: specific force (p-frame);
    noise: read-out noise of the sample (3); wm, wv: :func:`workspace`.  The
    comagnetometer output is in s[PS_Y], the indicated rate for the navigation
    computer in s[PS_WIND].
    """
    Cb, a, b, Mx = wm[0], wm[1], wm[2], wm[3]
    w_ib, m0, m1, uu, T, rhs, sens_in, y = wv[0], wv[1], wv[2], wv[3], wv[4], wv[5], wv[6], wv[7]
    # C_b^p = C_i^p C_b^i
    for i in range(3):
        for j in range(3):
            Cb[i, j] = C_pi[0, i] * C_bi[0, j] + C_pi[1, i] * C_bi[1, j] + C_pi[2, i] * C_bi[2, j]
    for i in range(3):
        w_ib[i] = Cb[i, 0] * w_ib_b[0] + Cb[i, 1] * w_ib_b[1] + Cb[i, 2] * w_ib_b[2]
    # gimbal geometry: M = C_b^p R_z(outer)^T = R_z(se) R_x(inner) R_y(middle)
    co, so = math.cos(s[6]), math.sin(s[6])
    for i in range(3):
        m0[i] = co * Cb[i, 0] - so * Cb[i, 1]
        m1[i] = so * Cb[i, 0] + co * Cb[i, 1]
    si = max(-1.0, min(1.0, m1[2]))
    ci = math.sqrt(max(1.0 - si * si, 0.0))
    inner = math.asin(si)
    inv_ci = 1.0 / max(ci, 1e-9)
    # rows of a: a_se, a_in, a_mid
    a[0, 0], a[0, 1], a[0, 2] = 0.0, 0.0, 1.0
    a[1, 0], a[1, 1], a[1, 2] = m1[1] * inv_ci, -m1[0] * inv_ci, 0.0
    a[2, 0], a[2, 1], a[2, 2] = m1[0], m1[1], m1[2]
    sm = -m0[2] * inv_ci                                 # sin(middle)
    # outer gimbal rate servo on the inner pick-off
    out_rate = 0.0
    if p[16] > 3.5:
        g = sm if abs(sm) > 0.1 else math.copysign(0.1, sm)
        out_rate = max(-p[15], min(p[15], p[14] * inner / g))
    # reciprocal basis b_k = (a_{k+1} x a_{k+2}) / det
    for k in range(3):
        i1, i2 = (k + 1) % 3, (k + 2) % 3
        b[k, 0] = a[i1, 1] * a[i2, 2] - a[i1, 2] * a[i2, 1]
        b[k, 1] = a[i1, 2] * a[i2, 0] - a[i1, 0] * a[i2, 2]
        b[k, 2] = a[i1, 0] * a[i2, 1] - a[i1, 1] * a[i2, 0]
    det = a[0, 0] * b[0, 0] + a[0, 1] * b[0, 1] + a[0, 2] * b[0, 2]
    if abs(det) < 1e-12:
        det = math.copysign(1e-12, det) if det != 0.0 else 1e-12
    inv_det = 1.0 / det
    for k in range(3):
        for j in range(3):
            b[k, j] *= inv_det
    # hull-side bearing motion: u = omega_ib^p - a_out outer_rate (a_out = hull z axis = Cb[:, 2])
    for i in range(3):
        uu[i] = w_ib[i] - Cb[i, 2] * out_rate
    # torques: motors (resolved, clipped), Coulomb, disturbance
    T[0], T[1], T[2] = 0.0, 0.0, 0.0
    n_tsat = 0
    lim = p[6]
    for k in range(3):
        tk = a[k, 0] * tau_cmd[0] + a[k, 1] * tau_cmd[1] + a[k, 2] * tau_cmd[2]
        if tk > lim or tk < -lim:
            n_tsat += 1
    if n_tsat == 0:
        T[0], T[1], T[2] = tau_cmd[0], tau_cmd[1], tau_cmd[2]
    else:
        for k in range(3):
            tk = a[k, 0] * tau_cmd[0] + a[k, 1] * tau_cmd[1] + a[k, 2] * tau_cmd[2]
            tk = max(-lim, min(lim, tk))
            for j in range(3):
                T[j] += tk * b[k, j]
    cc, inv_cw, cv = p[4], 1.0 / p[5], p[3]
    if cc > 0.0:
        for k in range(3):
            rk = (b[k, 0] * uu[0] + b[k, 1] * uu[1] + b[k, 2] * uu[2]) * inv_cw
            fk = cc * max(-1.0, min(1.0, rk))                # sign(rate), linear within +-width
            for j in range(3):
                T[j] += fk * b[k, j]
    # disturbance: constant + mass unbalance, -(m r) x f^p
    T[0] += p[10] - (p[8] * f_p[2] - p[9] * f_p[1])
    T[1] += p[11] - (p[9] * f_p[0] - p[7] * f_p[2])
    T[2] += p[12] - (p[7] * f_p[1] - p[8] * f_p[0])
    # viscous friction D (u - w), D = c_v sum b_k b_k^T; (J + dt D) w_new = J w + dt (T + D u)
    for i in range(3):
        for j in range(3):
            Mx[i, j] = dt * cv * (b[0, i] * b[0, j] + b[1, i] * b[1, j] + b[2, i] * b[2, j])
    for i in range(3):
        rhs[i] = p[i] * s[i] + dt * T[i] + Mx[i, 0] * uu[0] + Mx[i, 1] * uu[1] + Mx[i, 2] * uu[2]
        Mx[i, i] += p[i]
    _solve3(Mx, rhs, s)
    # theta_res: the rotation vector of the SE off its reference (Bortz, to second order: the coning term)
    c0 = s[4] * s[2] - s[5] * s[1]
    c1 = s[5] * s[0] - s[3] * s[2]
    c2 = s[3] * s[1] - s[4] * s[0]
    s[3] += dt * (s[0] + 0.5 * c0)
    s[4] += dt * (s[1] + 0.5 * c1)
    s[5] += dt * (s[2] + 0.5 * c2)
    # gimbal outputs: outer angle and rate, inner pick-off, bearing rates, geometry metrics
    s[6] += dt * out_rate
    s[7] = out_rate
    s[24] = inner
    for k in range(3):
        s[20 + k] = (b[k, 0] * (uu[0] - s[0]) + b[k, 1] * (uu[1] - s[1]) + b[k, 2] * (uu[2] - s[2]))
    s[26] = ci
    s[27] = abs(sm)
    # comagnetometer
    ps = p[17:]
    angle_mode = ps[0] > 0.5
    for i in range(3):
        sens_in[i] = s[3 + i] if angle_mode else s[i]
    n_sat = cm.sensor_step(ps, s[8:14], sens_in, noise, y)
    if angle_mode:
        # indicated rate: the rotation from the previous measured attitude to this one, per dt (composing
        # these increments gives the measured attitude exactly, not a sum of angle differences)
        _relative_rotvec(s[14], s[15], s[16], y, Cb, a, b, rhs)
        for i in range(3):
            s[32 + i] = rhs[i] / dt
    for i in range(3):
        if not angle_mode:
            s[32 + i] = y[i]
        s[17 + i] = s[14 + i]
        s[14 + i] = y[i]
    s[28] = n_sat
    s[29] = n_tsat
    s[30] = s[30] + 1.0 if n_sat > 0 else 0.0
    s[31] = s[31] + 1.0 if n_tsat > 0 else 0.0


@njit(cache=True, nogil=True)
def status_code(s: np.ndarray, lim: np.ndarray, theta_hat: np.ndarray) -> int:
    """Run-time divergence detector on one sample's state: STATUS_* code (0 = fine)."""
    for i in range(35):
        if not math.isfinite(s[i]):
            return 5
    if not math.isfinite(theta_hat[0] + theta_hat[1] + theta_hat[2]):
        return 5
    if lim[4] < 0.5:
        return 0
    if s[3] * s[3] + s[4] * s[4] + s[5] * s[5] > lim[0] * lim[0]:
        return 1
    if s[26] < lim[1]:
        return 2
    if s[30] > lim[2]:
        return 3
    if s[31] > lim[3]:
        return 4
    if theta_hat[0] * theta_hat[0] + theta_hat[1] * theta_hat[1] + theta_hat[2] * theta_hat[2] > lim[0] * lim[0]:
        return 6
    return 0


def divergence_message(code: int, t: float, s: np.ndarray, config: PlatformConfig,
                       theta_hat: np.ndarray | None = None) -> str:
    """One line naming why the platform run was stopped (for :class:`PlatformDivergence`)."""
    th = np.linalg.norm(s[PS_TH]) / u.ARCSEC
    y = s[PS_Y]
    what = {
        STATUS_ANGLE: f"stable-element residual |theta| = {th:.0f} arcsec > {config.monitor.max_angle / u.ARCSEC:.0f}",
        STATUS_LOCK: (f"gimbal lock: inner gimbal at {math.degrees(s[PS_INNER]):.2f} deg "
                      f"(|cos| = {s[PS_LOCK]:.3g} < {config.monitor.min_lock_metric:.3g})"),
        STATUS_SATURATED: (f"comagnetometer saturated ({config.sensor.mode} mode, range "
                           f"{_range_text(config.sensor)}, output {np.degrees(y).round(3).tolist()} deg"
                           f"{'/s' if config.sensor.mode == 'rate' else ''}) for {int(s[PS_RUNSAT])} samples: "
                           "the servo has lost its reference"),
        STATUS_TORQUER: f"gimbal torquers at their {config.plant.torquer_limit:g} N m limit for "
                        f"{int(s[PS_RUNTSAT])} samples",
        STATUS_NONFINITE: "non-finite platform state",
        STATUS_ESTIMATE: (f"servo angle estimate |theta_hat| = "
                          f"{np.linalg.norm(theta_hat if theta_hat is not None else 0.0) / u.ARCSEC:.0f} arcsec "
                          f"> {config.monitor.max_angle / u.ARCSEC:.0f}"),
    }.get(int(code), f"status {code}")
    return f"platform loop diverged at t = {t:.3f} s: {what} ({describe(config)}); run stopped"


def _range_text(sensor):
    if sensor.mode == "rate":
        return f"+-{sensor.range / u.DEG:g} deg/s"
    return f"+-{sensor.range / u.DEG:g} deg"


class PlatformPlant:
    """The platform plant stepped per IMU sample (a thin Python wrapper of :func:`plant_step`).

    ``step(C_pi, C_bi, w_ib_b, tau_cmd, f_p, noise)`` advances one sample and
    raises :class:`PlatformDivergence` when :func:`status_code` says so.
    Properties give what the nodes publish: ``signal`` (comagnetometer output,
    rad/s or rad), ``omega_ind`` (indicated rate), ``outer`` (outer gimbal
    angle, rad; the other pick-offs follow from C_b^p: :func:`gimbals_from_C_bp`),
    ``gimbal_rates`` (inner, middle, SE, outer, rad/s), ``residual`` (true
    theta_res, rad), ``lock_metric``.
    """

    def __init__(self, config: PlatformConfig, C_bp0: np.ndarray) -> None:
        self.config = config
        self.dt = config.dt
        self.params = plant_params(config)
        self.limits = monitor_limits(config)
        self.state = initial_state(config, C_bp0)
        self._tau = np.zeros(3)
        self._noise = np.zeros(3)
        self._zero = np.zeros(3)
        self._wm, self._wv = workspace()

    def step(self, C_pi: np.ndarray, C_bi: np.ndarray, w_ib_b: np.ndarray, tau_cmd: np.ndarray | None,
             f_p: np.ndarray, noise: np.ndarray | None = None, t_end: float = 0.0) -> None:
        self._tau[:] = 0.0 if tau_cmd is None else tau_cmd
        self._noise[:] = 0.0 if noise is None else noise
        plant_step(self.state, self.params, C_pi, C_bi, w_ib_b, self._tau, np.asarray(f_p, float),
                   self._noise, self.dt, self._wm, self._wv)
        code = status_code(self.state, self.limits, self._zero)
        if code:
            raise PlatformDivergence(divergence_message(code, t_end, self.state, self.config), code, t_end)

    @property
    def omega_res(self) -> np.ndarray:
        return self.state[PS_W].copy()

    @property
    def residual(self) -> np.ndarray:
        return self.state[PS_TH].copy()

    @property
    def signal(self) -> np.ndarray:
        return self.state[PS_Y].copy()

    @property
    def omega_ind(self) -> np.ndarray:
        return self.state[PS_WIND].copy()

    @property
    def outer(self) -> float:
        return float(self.state[PS_OUT])

    @property
    def gimbal_rates(self) -> np.ndarray:
        r_se, r_in, r_mid = self.state[PS_GR]
        return np.array([r_in, r_mid, r_se, self.state[PS_OUTR]])

    @property
    def lock_metric(self) -> float:
        return float(self.state[PS_LOCK])

    @property
    def saturated(self) -> bool:
        return bool(self.state[PS_NSAT] > 0)


class ControllerMonitor:
    """Divergence check on what the gimbal_controller sees (its angle estimate, the sensor's range)."""

    def __init__(self, config: PlatformConfig) -> None:
        self.config = config
        self.max_angle = config.monitor.max_angle
        self.max_run = round(config.monitor.max_saturated_s * config.sample_rate_hz)
        self.enabled = config.monitor.enabled
        self.run = 0

    def check(self, signal: np.ndarray, theta_hat: np.ndarray, t: float) -> None:
        signal = np.asarray(signal, float)
        if not (np.all(np.isfinite(signal)) and np.all(np.isfinite(theta_hat))):
            raise PlatformDivergence(f"platform loop diverged at t = {t:.3f} s: non-finite servo signal; "
                                     "run stopped", STATUS_NONFINITE, t)
        if not self.enabled:
            return
        self.run = self.run + 1 if np.any(np.abs(signal) >= self.config.sensor.range) else 0
        if self.run > self.max_run:
            s = np.zeros(PS_SIZE)
            s[PS_Y] = signal
            s[PS_RUNSAT] = self.run
            raise PlatformDivergence(divergence_message(STATUS_SATURATED, t, s, self.config),
                                     STATUS_SATURATED, t)
        if np.linalg.norm(theta_hat) > self.max_angle:
            raise PlatformDivergence(divergence_message(STATUS_ESTIMATE, t, np.zeros(PS_SIZE), self.config,
                                                        theta_hat), STATUS_ESTIMATE, t)
