"""Platform servo: controllers that null the comagnetometer signal, the discrete loop, its margins.

Legacy controller (:class:`ServoController`, used with the single-inertia
``simulator.ServoPlant``).  Per stable-element axis, a PID on the residual
angle theta_res = int omega_ind dt:
    tau = -J (w_n^2 theta + 2 zeta w_n omega + w_i w_n^2 int theta)
w_n = 2 pi bandwidth.  The integral term takes out the steady bearing
friction torque of the hull's rotation (Earth rate).  The command computed
from sample k is applied at sample k + delay (transport delay of the graph,
see the README's flow-control section); with bandwidth 1 Hz and a 50 ms delay
the phase margin loss is 18 deg.

Four-gimbal platform (Sect. 3.1/3.2, :class:`PlatformController`, with
``platform.PlatformPlant``).  The same PID law per stable-element axis,
    tau = -J (Kp theta_hat + Kd omega_hat + Ki int theta_hat),
    Kp = w_n^2, Kd = 2 zeta w_n, Ki = integral_ratio w_n^3, w_n = 2 pi loop_hz,
fed by the comagnetometer in either measurement mode:
* rate mode: theta_hat = sum y dt (the servo integrates the rate output, so
  read-out errors accumulate), omega_hat = y;
* angle mode: theta_hat = y, omega_hat = backward difference of y through a
  first-order low pass at ``derivative_filter_hz`` (default 10 loop_hz, at most
  0.3 of the sample rate).
The commanded torque (p-frame) is resolved onto the gimbal torquers by the
plant.  :class:`AxisLoop` is the exact discrete open loop of that sampled
system per axis (plant as ``platform.plant_step`` integrates it, the Eq. (2)
sensor in zero-order hold, the controller above, the command delay) at the
nominal geometry (inner gimbal angle 0, gimbal axes orthogonal);
:func:`margins` gives gain/phase margins from its frequency response
(scipy.signal.freqz for the sensor block) and closed-loop stability from its poles;
:func:`design_loop_hz` picks the highest loop frequency that keeps the target
margins.  :class:`SampledLoop` is the same loop as a digital servo runs it on
the continuous platform: plant and sensor discretised exactly (zero-order hold,
scipy.signal.cont2discrete) and a computation delay in samples; the bandwidth
study designs with it.  :class:`LoopMargins` has the upper and the lower gain
margin (a loop with integrators is conditionally stable) and the delay margin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from .comagnetometer import MODE_ANGLE, Comagnetometer

if TYPE_CHECKING:
    from .platform import PlatformConfig


@dataclass
class ServoGains:
    inertia: float = 0.05         # kg m^2, must match the plant
    bandwidth_hz: float = 1.0
    zeta: float = 0.7
    integral_ratio: float = 0.1   # w_i / w_n

    def check(self) -> ServoGains:
        for name in ("inertia", "bandwidth_hz", "zeta"):
            if not getattr(self, name) > 0:
                raise ValueError(f"servo gain {name} must be > 0, got {getattr(self, name)!r}")
        if self.integral_ratio < 0:
            raise ValueError("servo gain integral_ratio must be >= 0")
        return self


class ServoController:
    """Discrete PID on the indicated residual rotation of the stable element."""

    def __init__(self, gains: ServoGains | None = None) -> None:
        self.g = (gains or ServoGains()).check()
        self.theta = np.zeros(3)
        self.integral = np.zeros(3)

    def update(self, omega_ind: np.ndarray, dt: float) -> np.ndarray:
        """One indicated-rate sample (rad/s) -> torque command (N m, p-frame axes)."""
        g = self.g
        w_n = 2.0 * np.pi * g.bandwidth_hz
        self.theta += np.asarray(omega_ind, float) * dt
        self.integral += self.theta * dt
        return -g.inertia * (w_n ** 2 * self.theta + 2.0 * g.zeta * w_n * np.asarray(omega_ind, float)
                             + g.integral_ratio * w_n ** 3 * self.integral)


# ---------------------------------------------------------------------------------------------
# four-gimbal platform servo


@dataclass(frozen=True)
class ServoDesign:
    """PID of the platform servo (see module docstring)."""

    loop_hz: float = 1.0
    zeta: float = 0.7
    integral_ratio: float = 0.1
    derivative_filter_hz: float = 0.0     # angle mode; 0 = min(10 loop_hz, 0.3 sample rate)

    def check(self) -> ServoDesign:
        for name in ("loop_hz", "zeta"):
            if not getattr(self, name) > 0:
                raise ValueError(f"servo {name} must be > 0, got {getattr(self, name)!r}")
        if not self.integral_ratio >= 0:
            raise ValueError(f"servo integral_ratio must be >= 0, got {self.integral_ratio!r}")
        if not self.derivative_filter_hz >= 0:
            raise ValueError(f"servo derivative_filter_hz must be >= 0, got {self.derivative_filter_hz!r}")
        return self

    def gains(self) -> tuple[float, float, float]:
        w = 2.0 * math.pi * self.loop_hz
        return w * w, 2.0 * self.zeta * w, self.integral_ratio * w ** 3

    def filter_coefficient(self, dt: float) -> float:
        f = self.derivative_filter_hz or min(10.0 * self.loop_hz, 0.3 / dt)
        return math.exp(-2.0 * math.pi * f * dt)


# controller parameter / state layout of controller_step
C_MODE, C_DT, C_J, C_KP, C_KD, C_KI, C_A = 0, 1, slice(2, 5), 5, 6, 7, 8
C_SIZE = 9
CS_TH, CS_INT, CS_W, CS_YP = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
CS_SIZE = 12


def controller_params(design: ServoDesign, mode_code: int, inertia: float | tuple | np.ndarray,
                      dt: float) -> np.ndarray:
    kp, kd, ki = design.gains()
    p = np.zeros(C_SIZE)
    p[C_MODE], p[C_DT] = mode_code, dt
    p[C_J] = np.asarray(inertia, float)
    p[C_KP], p[C_KD], p[C_KI] = kp, kd, ki
    p[C_A] = design.filter_coefficient(dt)
    return p


@njit(cache=True, nogil=True)
def controller_step(s: np.ndarray, p: np.ndarray, y: np.ndarray, tau_out: np.ndarray) -> None:
    """One sample: comagnetometer output y (rate or angle) -> torque command tau_out (N m, p-frame)."""
    dt = p[1]
    a = p[8]
    for i in range(3):
        if p[0] > 0.5:                      # angle mode
            s[6 + i] = a * s[6 + i] + (1.0 - a) * (y[i] - s[9 + i]) / dt
            s[9 + i] = y[i]
            s[i] = y[i]
        else:                               # rate mode
            s[i] += y[i] * dt
            s[6 + i] = y[i]
        s[3 + i] += s[i] * dt
        tau_out[i] = -p[2 + i] * (p[5] * s[i] + p[6] * s[6 + i] + p[7] * s[3 + i])


class PlatformController:
    """Per-sample platform servo for the gimbal_controller node (and the batch engine's kernel).

    ``PlatformController(config)`` with a ``platform.PlatformConfig``;
    ``update(signal)``: the comagnetometer output of one IMU sample (rad/s in
    rate mode, rad in angle mode, stable-element x, y, z) -> torque command
    (N m about stable-element x, y, z).  ``theta_hat`` is the controller's
    estimate of the stable element's angle off its reference.
    """

    def __init__(self, config: PlatformConfig) -> None:
        self.config = config
        self.dt = 1.0 / config.sample_rate_hz
        self.params = controller_params(config.servo, config.sensor.mode_code, config.plant.inertia, self.dt)
        self.state = np.zeros(CS_SIZE)
        self._tau = np.zeros(3)
        self._y = np.zeros(3)

    @property
    def theta_hat(self) -> np.ndarray:
        return self.state[CS_TH].copy()

    def update(self, signal: np.ndarray) -> np.ndarray:
        self._y[:] = signal
        controller_step(self.state, self.params, self._y, self._tau)
        return self._tau.copy()


# ---------------------------------------------------------------------------------------------
# the discrete open loop and its margins


class AxisLoop:
    """The sampled loop of one stable-element axis at the nominal geometry (inner gimbal angle 0).

    Per sample k: u_k = command computed ``delay`` samples earlier; plant
    (J + c dt) w_k+1 = J w_k + dt u_k, theta_k+1 = theta_k + dt w_k+1 (as
    platform.plant_step integrates it); sensor input w_k+1 (rate mode) or
    theta_k+1 (angle mode) through Eq. (2) in zero-order hold; controller as
    :func:`controller_step`.  :meth:`response` is the open loop L (broken at
    u, negative feedback: the closed loop is 1 + L = 0), evaluated block by
    block (accurate at low frequency, where the integrators sit);
    :meth:`closed_loop_matrix` is the one-sample map of the closed loop's state,
    whose eigenvalues are its poles.
    """

    def __init__(self, inertia: float, viscous: float, sensor: Comagnetometer, design: ServoDesign, dt: float,
                 delay_samples: int) -> None:
        self.J, self.c, self.sensor, self.design = float(inertia), float(viscous), sensor, design
        self.dt, self.d = float(dt), int(delay_samples)
        if self.d < 1:
            raise ValueError(f"command delay must be >= 1 sample, got {delay_samples!r}")
        self.angle = sensor.mode_code == MODE_ANGLE
        self.Ad, self.Bd = sensor.discrete(dt)
        self.kp, self.kd, self.ki = design.gains()
        self.a = design.filter_coefficient(dt)

    def response(self, f: float | np.ndarray) -> complex | np.ndarray:
        """L(exp(j 2 pi f dt)) for frequencies f (Hz)."""
        from scipy.signal import freqz
        dt, J = self.dt, self.J
        scalar = np.ndim(f) == 0
        theta = 2.0 * np.pi * np.atleast_1d(np.asarray(f, float)) * dt
        q = np.exp(-1j * theta)
        one_q = -np.expm1(-1j * theta)                    # 1 - q, accurate near q = 1
        plant = dt / (self.c * dt + J * one_q)            # u -> w
        if self.angle:
            plant = plant * dt / one_q                    # -> theta
        b, a = self.sensor.discrete_tf(dt)
        sens = freqz(b, a, worN=theta)[1]                 # scipy.signal: the Eq. (2) read-out, sampled
        ctrl = controller_response(self, q, one_q)
        h = ctrl * sens * plant * q ** self.d
        return h[0] if scalar else h

    def _step(self, x):
        """One sample of the linear closed loop on state x = [w, theta, x_s (2), th_hat, int, w_hat, y_prev,
        delay buffer (d)]."""
        dt, J = self.dt, self.J
        w, th, s0, s1, th_hat, integ, w_hat, y_prev = x[:8]
        buf = x[8:]
        u = buf[0]
        w = (J * w + dt * u) / (J + self.c * dt)
        th = th + dt * w
        s_in = th if self.angle else w
        if self.sensor.ideal:
            y = s_in
        else:
            s0, s1 = (self.Ad[0, 0] * s0 + self.Ad[0, 1] * s1 + self.Bd[0] * s_in,
                      self.Ad[1, 0] * s0 + self.Ad[1, 1] * s1 + self.Bd[1] * s_in)
            y = s0
        th_hat, integ, w_hat, y_prev, tau = controller_update(self, y, th_hat, integ, w_hat, y_prev)
        return np.concatenate([[w, th, s0, s1, th_hat, integ, w_hat, y_prev], buf[1:], [tau]])

    def closed_loop_matrix(self) -> np.ndarray:
        n = 8 + self.d
        return np.column_stack([self._step(e) for e in np.eye(n)])

    def max_pole_radius(self) -> float:
        """Largest |eigenvalue| of the closed loop.  States outside the loop are left out: in rate mode the
        true angle theta (the integral of the rate the loop nulls: an eigenvalue of exactly 1) and y_prev,
        with an ideal sensor its filter states."""
        unused = ([] if self.angle else [1, 7]) + ([2, 3] if self.sensor.ideal else [])
        A = self.closed_loop_matrix()
        A = np.delete(np.delete(A, unused, 0), unused, 1)
        return float(np.max(np.abs(np.linalg.eigvals(A))))


class SampledLoop:
    """The loop of one stable-element axis as a digital servo runs it on the real (continuous) platform.

    The continuous plant J dw/dt = u - c w (dtheta/dt = w) and the Eq. (2)
    sensor driven by w (rate mode) or theta (angle mode) are discretised
    exactly with a zero-order hold on the torque (scipy.signal.cont2discrete):
    x_k+1 = Ad x_k + Bd u_k, sensor output sampled y_k = C x_k.  The controller
    (:func:`controller_step`) turns y_k into tau_k; the torque held over
    sample k is u_k = tau_(k - delay): ``delay`` is the *computation* delay in
    samples.  0 means the command is out at the instant of the sample it was
    computed from, which no processor achieves; 1 (the usual digital servo:
    read at tick k, compute, write at tick k + 1) is the default of the
    bandwidth study.  The hold itself is in the model, not in ``delay``: this
    loop with delay d corresponds to :class:`AxisLoop` (the simulation's
    semi-implicit integration, sensor input held at its end-of-step value)
    with ``delay_samples`` = 1 + d, less the half sample of phase lead that
    that integration has.
    """

    def __init__(self, inertia: float, viscous: float, sensor: Comagnetometer, design: ServoDesign, dt: float,
                 delay_samples: int):
        self.J, self.c, self.sensor, self.design = float(inertia), float(viscous), sensor, design
        self.dt, self.d = float(dt), int(delay_samples)
        if self.d < 0 or self.d != delay_samples:
            raise ValueError(f"computation delay must be a whole number >= 0 of samples, got {delay_samples!r}")
        self.angle = sensor.mode_code == MODE_ANGLE
        self.kp, self.kd, self.ki = design.gains()
        self.a = design.filter_coefficient(dt)
        self.Ad, self.Bd, self.C = _sampled_plant(self.J, self.c, sensor, self.dt)

    def continuous(self) -> tuple:
        """(A, B, C) of plant + sensor (see :func:`plant_and_sensor`)."""
        return plant_and_sensor(self.J, self.c, self.sensor)

    def response(self, f: np.ndarray | float) -> np.ndarray | complex:
        """L(exp(j 2 pi f dt)) for frequencies f (Hz): controller x sampled plant and sensor x z^-delay."""
        scalar = np.ndim(f) == 0
        theta = 2.0 * np.pi * np.atleast_1d(np.asarray(f, float)) * self.dt
        q = np.exp(-1j * theta)
        one_q = -np.expm1(-1j * theta)                   # 1 - q, accurate near q = 1
        n = len(self.Bd)
        # C (z I - Ad)^-1 Bd with z I - Ad = (z - 1) I + (I - Ad): exact near the integrator's z = 1
        M = np.expm1(1j * theta)[:, None, None] * np.eye(n) + (np.eye(n) - self.Ad)
        plant = np.linalg.solve(M, np.broadcast_to(self.Bd.astype(complex), (len(theta), n))[..., None])[..., 0]
        h = controller_response(self, q, one_q) * (plant @ self.C) * q ** self.d
        return h[0] if scalar else h

    def closed_loop_matrix(self) -> np.ndarray:
        """One-sample map of the closed loop's state [x (plant, sensor), th_hat, int, w_hat, y_prev, delay
        buffer (delay)]."""
        n = len(self.Bd)
        size = n + 4 + self.d
        cols = []
        for e in np.eye(size):
            x, (th_hat, integ, w_hat, y_prev), buf = e[:n], e[n:n + 4], e[n + 4:]
            th_hat, integ, w_hat, y_prev, tau = controller_update(self, self.C @ x, th_hat, integ, w_hat, y_prev)
            u = buf[0] if self.d else tau
            cols.append(np.concatenate([self.Ad @ x + self.Bd * u, [th_hat, integ, w_hat, y_prev], buf[1:],
                                        [tau] if self.d else []]))
        return np.column_stack(cols)

    def max_pole_radius(self) -> float:
        """Largest |eigenvalue| of the closed loop (in rate mode y_prev, unused, is left out)."""
        A = self.closed_loop_matrix()
        if not self.angle:
            i = len(self.Bd) + 3
            A = np.delete(np.delete(A, i, 0), i, 1)
        return float(np.max(np.abs(np.linalg.eigvals(A))))


def plant_and_sensor(inertia: float, viscous: float, sensor: Comagnetometer) -> tuple:
    """Continuous (A, B, C) of one axis's plant + Eq. (2) sensor: input the torque u, output the sensor's;
    state [w, (theta,) x_s] (theta only in angle mode: in rate mode the loop never sees it)."""
    J, c = float(inertia), float(viscous)
    angle = sensor.mode_code == MODE_ANGLE
    n_p = 2 if angle else 1
    n = n_p + (0 if sensor.ideal else 2)
    A, B, C = np.zeros((n, n)), np.zeros((n, 1)), np.zeros((1, n))
    A[0, 0], B[0, 0] = -c / J, 1.0 / J
    if angle:
        A[1, 0] = 1.0
    s_in = n_p - 1                                       # w or theta drives the sensor
    if sensor.ideal:
        C[0, s_in] = 1.0
    else:
        w = sensor.omega_n
        A[n_p, n_p + 1] = 1.0
        A[n_p + 1, n_p], A[n_p + 1, n_p + 1], A[n_p + 1, s_in] = -w * w, -2.0 * sensor.zeta * w, w * w
        C[0, n_p] = 1.0
    return A, B, C


@lru_cache(maxsize=256)
def _sampled_plant(inertia, viscous, sensor, dt):
    """Zero-order-hold discretisation of :func:`plant_and_sensor` (cached: a loop design varies only the
    controller): (Ad, Bd (n,), C (n,))."""
    from scipy.signal import cont2discrete
    A, B, C = plant_and_sensor(inertia, viscous, sensor)
    Ad, Bd, Cd, _, _ = cont2discrete((A, B, C, np.zeros((1, 1))), dt, method="zoh")
    return Ad, Bd[:, 0], Cd[0]


def controller_update(loop: AxisLoop | SampledLoop, y: float, th_hat: float, integ: float, w_hat: float,
                      y_prev: float) -> tuple:
    """One sample of :func:`controller_step` (one axis, linear): (th_hat, int, w_hat, y_prev, tau)."""
    dt = loop.dt
    if loop.angle:
        w_hat = loop.a * w_hat + (1.0 - loop.a) * (y - y_prev) / dt
        y_prev = y
        th_hat = y
    else:
        th_hat = th_hat + y * dt
        w_hat = y
    integ = integ + th_hat * dt
    return th_hat, integ, w_hat, y_prev, -loop.J * (loop.kp * th_hat + loop.kd * w_hat + loop.ki * integ)


@dataclass(frozen=True)
class LoopMargins:
    """Stability margins of the discrete platform loop (one axis, the worst of three).

    Gain margins are read at the -180 deg (mod 360) phase crossings: the upper
    one is the smallest gain increase that brings a crossing with |L| < 1 to
    |L| = 1, the lower one (negative dB) the smallest decrease that brings a
    crossing with |L| > 1 down to it: a loop with integrators in it (rate mode:
    three) is only conditionally stable, and too little gain destabilises it
    as well.  The delay margin is the extra pure delay that uses up the phase
    margin at the gain crossover(s): min PM_i / (360 f_i)."""

    phase_margin_deg: float
    gain_margin_db: float          # upper gain margin (dB > 0; inf: no crossing with |L| < 1)
    crossover_hz: float            # gain crossover |L| = 1 (the one with the smallest phase margin)
    phase_crossover_hz: float      # where the upper gain margin is read
    stable: bool                   # closed-loop poles inside the unit circle
    max_pole_radius: float
    delay_s: float
    axis: int = 0
    lower_gain_margin_db: float = -math.inf    # dB < 0; -inf: no crossing with |L| > 1
    lower_phase_crossover_hz: float = math.nan
    delay_margin_s: float = math.nan
    delay_kind: str = "command"    # AxisLoop: command delay (hold included); SampledLoop: computation delay

    def describe(self) -> str:
        g, lo = self.gain_margin_db, self.lower_gain_margin_db
        gm = f"{g:.1f} dB at {self.phase_crossover_hz:.3g} Hz" if math.isfinite(g) else ("inf" if g > 0 else "n/a")
        if math.isfinite(lo):
            gm += f" (lower {lo:.1f} dB at {self.lower_phase_crossover_hz:.3g} Hz)"
        dm = f"{1e3 * self.delay_margin_s:.3g} ms" if math.isfinite(self.delay_margin_s) else "inf"
        return (f"phase margin {self.phase_margin_deg:.1f} deg at {self.crossover_hz:.3g} Hz, gain margin {gm}, "
                f"delay margin {dm}, closed loop {'stable' if self.stable else 'UNSTABLE'} (max pole radius "
                f"{self.max_pole_radius:.4f}), {self.delay_kind} delay {1e3 * self.delay_s:.3g} ms")


def controller_response(loop: AxisLoop | SampledLoop, q: np.ndarray, one_q: np.ndarray) -> np.ndarray:
    """The controller of :func:`controller_step` (times J: loop.J) as a function of q = z^-1, one_q = 1 - q."""
    dt, J = loop.dt, loop.J
    integ = dt / one_q
    if loop.angle:
        deriv = (1.0 - loop.a) * one_q / (dt * (1.0 - loop.a * q))
        return J * (loop.kp + loop.kd * deriv + loop.ki * integ)
    return J * (loop.kp * integ + loop.kd + loop.ki * integ * integ)


def unwrapped_phase(h: np.ndarray) -> np.ndarray:
    """Phase (deg) of a frequency response on an ascending grid, unwrapped from the low end, first value
    in (-360, 0]."""
    ph = np.degrees(np.unwrap(np.angle(h)))
    return ph - 360.0 * np.ceil(ph[0] / 360.0)


def frequency_grid(design: ServoDesign, dt: float, n: int) -> np.ndarray:
    return np.geomspace(min(1e-4, 1e-3 * design.loop_hz), 0.5 / dt * (1 - 1e-9), n)


def margins(inertia: float | tuple, viscous: float, sensor: Comagnetometer, design: ServoDesign, dt: float,
            delay_samples: int, n: int = 6000, model: type = AxisLoop) -> LoopMargins:
    """Margins of ``model`` (:class:`AxisLoop`, delay = command delay >= 1; :class:`SampledLoop`, delay =
    computation delay >= 0) per axis (``inertia`` scalar or (3,)); the worst axis is returned."""
    worst, seen = None, set()
    for axis, J in enumerate(np.atleast_1d(np.asarray(inertia, float))):
        if J in seen:                                  # same inertia, same loop
            continue
        seen.add(J)
        m = _margins_axis(model(J, viscous, sensor, design, dt, delay_samples), n, axis)
        if worst is None or (m.stable, m.phase_margin_deg) < (worst.stable, worst.phase_margin_deg):
            worst = m
    assert worst is not None            # inertia has one axis at least
    return worst


def _margins_axis(loop, n, axis):
    from scipy.optimize import brentq
    f = frequency_grid(loop.design, loop.dt, n)
    h = loop.response(f)
    ph = unwrapped_phase(h)

    def phase_at(x, i):
        d = np.degrees(np.angle(loop.response(x))) - ph[i]
        return ph[i] + (d + 180.0) % 360.0 - 180.0

    def log_mag(x):
        return math.log(abs(loop.response(x)))

    lm = np.log(np.abs(h))
    pm, f_gc, dm = math.inf, math.nan, math.inf
    for i in np.nonzero(np.diff(np.sign(lm)) != 0)[0]:
        x = brentq(log_mag, f[i], f[i + 1], xtol=1e-12 * f[i])
        p = 180.0 + phase_at(x, i)
        dm = min(dm, max(p, 0.0) / (360.0 * x))
        if p < pm:
            pm, f_gc = p, x
    # every -180 deg (mod 360) crossing: |L| < 1 limits the gain from above, |L| > 1 from below
    upper, lower = [], []
    shifted = (ph + 180.0) / 360.0
    for i in np.nonzero(np.floor(shifted[:-1]) != np.floor(shifted[1:]))[0]:
        target = 360.0 * max(np.floor(shifted[i]), np.floor(shifted[i + 1])) - 180.0
        x = brentq(lambda v, i=i, target=target: phase_at(v, i) - target, f[i], f[i + 1], xtol=1e-12 * f[i])
        g = -20.0 * math.log10(abs(loop.response(x)))
        (upper if g > 0 else lower).append((g, x))
    nyq = 0.5 / loop.dt
    h_nyq = loop.response(nyq)
    if h_nyq.real < 0 and abs(h_nyq.imag) <= 1e-9 * abs(h_nyq):           # L real and negative at Nyquist
        g = -20.0 * math.log10(abs(h_nyq))
        (upper if g > 0 else lower).append((g, nyq))
    gm, f_pc = min(upper) if upper else (math.inf, math.nan)
    gm_lo, f_pc_lo = max(lower) if lower else (-math.inf, math.nan)
    radius = loop.max_pole_radius()
    return LoopMargins(phase_margin_deg=float(pm), gain_margin_db=float(gm), crossover_hz=float(f_gc),
                       phase_crossover_hz=float(f_pc), stable=bool(radius < 1.0 - 1e-12),
                       max_pole_radius=radius, delay_s=loop.d * loop.dt, axis=axis,
                       lower_gain_margin_db=float(gm_lo), lower_phase_crossover_hz=float(f_pc_lo),
                       delay_margin_s=float(dm if math.isfinite(f_gc) else math.inf),
                       delay_kind="computation" if isinstance(loop, SampledLoop) else "command")


def design_loop_hz(inertia: float | tuple, viscous: float, sensor: Comagnetometer, design: ServoDesign, dt: float,
                   delay_samples: int, min_phase_margin_deg: float = 45.0, min_gain_margin_db: float = 10.0,
                   f_min: float = 0.01, model: type = AxisLoop,
                   min_lower_gain_margin_db: float | None = None) -> float | None:
    """Highest ``loop_hz`` (same zeta, integral ratio, filter rule) with the given margins; None if none.

    ``min_lower_gain_margin_db`` (dB > 0, None: not asked): the gain must also be allowed to fall by that
    much.  A log-spaced scan from ``f_min`` to a quarter of the sample rate, refined by bisection between
    the last acceptable and the first unacceptable value."""
    def ok(fl):
        m = margins(inertia, viscous, sensor, replace(design, loop_hz=fl), dt, delay_samples, n=2500, model=model)
        return (m.stable and m.phase_margin_deg >= min_phase_margin_deg and m.gain_margin_db >= min_gain_margin_db
                and (min_lower_gain_margin_db is None or m.lower_gain_margin_db <= -min_lower_gain_margin_db))
    grid = np.geomspace(f_min, 0.25 / dt, 60)
    good = None
    for i, fl in enumerate(grid):
        if ok(fl):
            good = i
        elif good is not None:
            break
    if good is None:
        return None
    lo = grid[good]
    if good == len(grid) - 1:
        return float(lo)
    hi = grid[good + 1]
    for _ in range(20):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return float(lo)


