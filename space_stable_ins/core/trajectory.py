"""Vehicle truth: position, velocity, acceleration in the e-frame and attitude.

A vehicle either lies still or steams at constant course and speed at constant
depth.  The track keeps the latitude and longitude rates of the start point
constant (a rhumb line up to the small change of the radii along it), so
r^e(t), v^e(t), a^e(t) are closed-form.  Sea-state attitude motion
(sinusoidal roll, pitch, yaw about the course) moves the hull, not the
stable element: it only reaches the gimbal angles C_b^p and Eq. (8).

Per-axis sea-state periods (``roll_period`` etc., default ``wave_period``)
and manoeuvres extend this: a :class:`Manoeuvre` is a turn (heading change
at a constant turn rate) or a speed change (constant acceleration) starting
at a given time.  Then course and speed are piecewise linear in time and the
north/east displacement N(t), E(t) is closed form per piece
(:func:`course_state`); L = L0 + N / (R_M(L0) + h0), lambda = lambda0 +
E / ((R_N(L0) + h0) cos L0), the same fixed-radius rhumb-line rule as
without manoeuvres.  Without manoeuvres the original formulas are used
unchanged.  :func:`hull_state` gives the hull attitude C_b^i and inertial
rate omega_ib^b (numba) for the four-gimbal platform plant; :func:`hull_sample`
evaluates it on a grid of ``HULL_RATE_HZ`` and interpolates linearly to the
samples in between (the sea state has periods of seconds: the interpolation
error is ~ (2 pi f / HULL_RATE_HZ)^2 / 8, 5e-6 of the motion at 0.1 Hz).
"""

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation

from . import earth

HULL_RATE_HZ = 100.0
# phases (rad) of the sea-state motion: roll sin(w t), pitch sin(w t + 1), yaw sin(w t + 2)
PHASE_ROLL, PHASE_PITCH, PHASE_YAW = 0.0, 1.0, 2.0


@dataclass(frozen=True)
class Manoeuvre:
    """A turn (``kind='turn'``: ``change`` rad of heading, + to starboard, at ``rate`` rad/s) or a
    speed change (``kind='speed'``: ``change`` m/s, at ``rate`` m/s^2), starting at ``t_start`` s."""

    kind: str
    t_start: float
    change: float
    rate: float

    @property
    def t_end(self) -> float:
        return self.t_start + abs(self.change) / self.rate


def build_segments(course: float, speed: float, manoeuvres: tuple) -> np.ndarray:
    """Pieces of constant turn rate and acceleration: (n, 7) [t_a, psi_a, r, v_a, a, N_a, E_a].

    Turns must not overlap turns and speed changes must not overlap speed
    changes (ValueError naming the pair); a turn and a speed change may overlap."""
    events = sorted(manoeuvres, key=lambda m: m.t_start)
    for kind in ("turn", "speed"):
        own = [m for m in events if m.kind == kind]
        for m0, m1 in itertools.pairwise(own):
            if m1.t_start < m0.t_end - 1e-9:
                raise ValueError(f"{kind} at {m1.t_start:g} s starts before the {kind} at {m0.t_start:g} s "
                                 f"ends ({m0.t_end:g} s)")
    cuts = sorted({0.0} | {m.t_start for m in events} | {m.t_end for m in events})
    segs: list = []
    psi, v, N, E = float(course), float(speed), 0.0, 0.0
    for t_a in cuts:
        if segs:
            psi, _, v, _, N, E = _course_py(segs[-1], t_a - segs[-1][0])
        r = sum(math.copysign(m.rate, m.change) for m in events
                if m.kind == "turn" and m.t_start <= t_a < m.t_end - 1e-12)
        a = sum(math.copysign(m.rate, m.change) for m in events
                if m.kind == "speed" and m.t_start <= t_a < m.t_end - 1e-12)
        segs.append([t_a, psi, r, v, a, N, E])
    return np.array(segs, float)


def _course_py(seg, tau):
    return course_piece(seg[1], seg[2], seg[3], seg[4], seg[5], seg[6], tau)


@njit(cache=True)
def course_piece(psi_a: float, r: float, v_a: float, a: float, N_a: float, E_a: float,
                 tau: float) -> tuple[float, float, float, float, float, float]:
    """(psi, r, v, a, N, E) at time tau into a piece of turn rate r and acceleration a (closed form)."""
    psi = psi_a + r * tau
    v = v_a + a * tau
    if r == 0.0:
        d = v_a * tau + 0.5 * a * tau * tau
        return psi, r, v, a, N_a + math.cos(psi_a) * d, E_a + math.sin(psi_a) * d
    sp, cp, sa, ca = math.sin(psi), math.cos(psi), math.sin(psi_a), math.cos(psi_a)
    dN = (v * sp - v_a * sa) / r + a * (cp - ca) / (r * r)
    dE = (v_a * ca - v * cp) / r + a * (sp - sa) / (r * r)
    return psi, r, v, a, N_a + dN, E_a + dE


@njit(cache=True)
def course_state(seg: np.ndarray, t: float) -> tuple[float, float, float, float, float, float]:
    """Course, turn rate, speed, acceleration, north and east displacement at time t (m, rad, s)."""
    i = seg.shape[0] - 1
    while i > 0 and seg[i, 0] > t:
        i -= 1
    return course_piece(seg[i, 1], seg[i, 2], seg[i, 3], seg[i, 4], seg[i, 5], seg[i, 6], t - seg[i, 0])


@njit(cache=True)
def course_arrays(seg: np.ndarray, t: np.ndarray) -> np.ndarray:
    """:func:`course_state` for an array of times: (n, 6) columns psi, r, v, a, N, E."""
    out = np.empty((t.shape[0], 6))
    for k in range(t.shape[0]):
        out[k, 0], out[k, 1], out[k, 2], out[k, 3], out[k, 4], out[k, 5] = course_state(seg, t[k])
    return out


@dataclass
class Trajectory:
    L0: float                  # rad
    lam0: float                # rad
    h0: float = 0.0            # m above the ellipsoid (negative: depth)
    speed: float = 0.0         # m/s over ground
    course: float = 0.0        # rad from north
    roll_amp: float = 0.0      # rad
    pitch_amp: float = 0.0     # rad
    yaw_amp: float = 0.0       # rad
    wave_period: float = 10.0  # s
    roll_period: float | None = None  # s, default wave_period
    pitch_period: float | None = None
    yaw_period: float | None = None
    manoeuvres: tuple = ()     # Manoeuvre items

    def __post_init__(self) -> None:
        R_M, R_N = earth.radii(self.L0)
        self.L_dot = self.speed * np.cos(self.course) / (R_M + self.h0)
        self.lam_dot = self.speed * np.sin(self.course) / ((R_N + self.h0) * np.cos(self.L0))
        self._kN = 1.0 / (R_M + self.h0)
        self._kE = 1.0 / ((R_N + self.h0) * np.cos(self.L0))
        for axis in ("roll", "pitch", "yaw"):
            if getattr(self, f"{axis}_period") is None:
                setattr(self, f"{axis}_period", self.wave_period)
        self.manoeuvres = tuple(self.manoeuvres)
        self.segments = build_segments(self.course, self.speed, self.manoeuvres)

    @property
    def stationary(self) -> bool:
        return self.speed == 0.0 and not self.manoeuvres

    @property
    def breakpoints(self) -> np.ndarray:
        """Times (s) where course or speed rate changes (manoeuvre starts and ends)."""
        return self.segments[1:, 0]

    def _course(self, t):
        t = np.atleast_1d(np.asarray(t, float))
        return course_arrays(self.segments, t.reshape(-1)).reshape((*t.shape, 6))

    def geodetic(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        if self.manoeuvres:
            c = self._course(t).reshape((*t.shape, 6))
            return self.L0 + c[..., 4] * self._kN, self.lam0 + c[..., 5] * self._kE, self.h0 + 0.0 * t
        return self.L0 + self.L_dot * t, self.lam0 + self.lam_dot * t, self.h0 + 0.0 * t

    def rates(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """L_dot, L_ddot, lambda_dot, lambda_ddot at times t (with manoeuvres; else constants, zeros)."""
        t = np.asarray(t, float)
        if not self.manoeuvres:
            z = 0.0 * t
            return self.L_dot + z, z, self.lam_dot + z, z
        c = self._course(t).reshape((*t.shape, 6))
        psi, r, v, a = c[..., 0], c[..., 1], c[..., 2], c[..., 3]
        cp, sp = np.cos(psi), np.sin(psi)
        return (v * cp * self._kN, (a * cp - v * r * sp) * self._kN,
                v * sp * self._kE, (a * sp + v * r * cp) * self._kE)

    def r_e(self, t: float | np.ndarray) -> np.ndarray:
        L, lam, h = self.geodetic(t)
        return earth.geodetic_to_ecef(L, lam, h)

    def kinematics(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """r^e, v^e, a^e at times ``t`` (..., 3) each, by the chain rule on r(L(t), lambda(t))."""
        L, lam, h = self.geodetic(t)
        s, c = np.sin(L), np.cos(L)
        W2 = 1.0 - earth.E2 * s * s
        N = earth.A / np.sqrt(W2)
        N1 = earth.A * earth.E2 * s * c * W2 ** -1.5
        N2 = earth.A * earth.E2 * ((c * c - s * s) * W2 ** -1.5 + 3.0 * earth.E2 * s * s * c * c * W2 ** -2.5)
        P, Q = (N + h) * c, (N * (1.0 - earth.E2) + h) * s
        P1 = N1 * c - (N + h) * s
        P2 = N2 * c - 2.0 * N1 * s - (N + h) * c
        Q1 = N1 * (1.0 - earth.E2) * s + (N * (1.0 - earth.E2) + h) * c
        Q2 = N2 * (1.0 - earth.E2) * s + 2.0 * N1 * (1.0 - earth.E2) * c - (N * (1.0 - earth.E2) + h) * s
        cl, sl = np.cos(lam), np.sin(lam)
        r = np.stack([P * cl, P * sl, Q], -1)
        if self.manoeuvres:
            Ld, Ldd, ld, ldd = self.rates(t)
            v = np.stack([P1 * Ld * cl - P * sl * ld, P1 * Ld * sl + P * cl * ld, Q1 * Ld], -1)
            a = np.stack([P2 * Ld ** 2 * cl - 2 * P1 * Ld * ld * sl - P * ld ** 2 * cl + P1 * Ldd * cl - P * ldd * sl,
                          P2 * Ld ** 2 * sl + 2 * P1 * Ld * ld * cl - P * ld ** 2 * sl + P1 * Ldd * sl + P * ldd * cl,
                          Q2 * Ld ** 2 + Q1 * Ldd], -1)
            return r, v, a
        Ld, ld = self.L_dot, self.lam_dot
        v = np.stack([P1 * Ld * cl - P * sl * ld, P1 * Ld * sl + P * cl * ld, Q1 * Ld], -1)
        a = np.stack([P2 * Ld ** 2 * cl - 2 * P1 * Ld * ld * sl - P * ld ** 2 * cl,
                      P2 * Ld ** 2 * sl + 2 * P1 * Ld * ld * cl - P * ld ** 2 * sl,
                      Q2 * Ld ** 2 + 0.0 * lam], -1)
        return r, v, a

    def v_n(self, t: float | np.ndarray) -> np.ndarray:
        """Velocity in NED (..., 3)."""
        L, lam, _ = self.geodetic(t)
        _, v, _ = self.kinematics(t)
        return np.einsum("...ij,...j->...i", earth.C_en(L, lam), v)

    def specific_force_e(self, t: float | np.ndarray) -> np.ndarray:
        """True specific force f^e = a^e + 2 omega_ie^e x v^e - g^e (Eq. 5 solved for C_p^e f^p)."""
        r, v, a = self.kinematics(t)
        g = earth.gravity_e_array(r)
        return a + 2.0 * np.cross(earth.omega_ie_e, v) - g

    def euler_nb(self, t: float | np.ndarray) -> np.ndarray:
        """Vehicle roll, pitch, heading (rad), (..., 3)."""
        t = np.asarray(t, float)
        wr, wp, wy = (2.0 * np.pi / getattr(self, f"{a}_period") for a in ("roll", "pitch", "yaw"))
        course = self._course(t).reshape((*t.shape, 6))[..., 0] if self.manoeuvres else self.course
        return np.stack([self.roll_amp * np.sin(wr * t + PHASE_ROLL),
                         self.pitch_amp * np.sin(wp * t + PHASE_PITCH),
                         course + self.yaw_amp * np.sin(wy * t + PHASE_YAW)], -1)

    def hull_params(self) -> np.ndarray:
        """Parameter vector of :func:`hull_state`."""
        w = [2.0 * math.pi / getattr(self, f"{a}_period") for a in ("roll", "pitch", "yaw")]
        return np.array([self.L0, self.lam0, self._kN, self._kE, self.roll_amp, w[0], self.pitch_amp, w[1],
                         self.yaw_amp, w[2]])

    def C_bn(self, t: float | np.ndarray) -> np.ndarray:
        """C_b^n: body (forward-right-down) to NED, (..., 3, 3)."""
        e = self.euler_nb(t)
        return Rotation.from_euler("ZYX", e[..., ::-1].reshape(-1, 3)).as_matrix().reshape((*e.shape[:-1], 3, 3))


# Gauss-Legendre nodes on [0, 1] for integrating the specific force of a moving vehicle.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(4)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W


def integrated_specific_force_i(traj: Trajectory, t0: float | np.ndarray, T: float) -> np.ndarray:
    """Integral of the true specific force in the i-frame over [t0, t0 + T], shape (n, 3).

    The i-frame coincides with the e-frame at t = 0 (Sect. 4.1 (a)), so
    f^i = C_e^i(t) f^e.  At rest f^e is constant and the integral is closed
    form; a moving vehicle uses 4-point Gauss-Legendre quadrature.
    """
    t0 = np.asarray(t0, float)
    w = earth.OMEGA_IE
    if traj.manoeuvres:
        return _piecewise_specific_force_i(traj, t0, T)
    if traj.stationary:
        f_e = traj.specific_force_e(np.zeros(1))[0]
        tm = t0 + 0.5 * T
        half = np.sin(0.5 * w * T) / w
        S = 2.0 * np.cos(w * tm) * half       # integral of cos(w t)
        Cs = 2.0 * np.sin(w * tm) * half      # integral of sin(w t)
        return np.stack([S * f_e[0] - Cs * f_e[1], Cs * f_e[0] + S * f_e[1],
                         np.full_like(tm, T * f_e[2])], -1)
    out = np.zeros((*t0.shape, 3))
    for x, wt in zip(_GL_X, _GL_W, strict=True):
        t = t0 + x * T
        f_e = traj.specific_force_e(t)
        f_i = np.einsum("...ji,...j->...i", earth.C_ie(t), f_e)   # C_e^i = (C_i^e)^T
        out += wt * T * f_i
    return out


def _gauss_specific_force_i(traj, t0, T):
    out = np.zeros((*np.shape(t0), 3))
    for x, wt in zip(_GL_X, _GL_W, strict=True):
        t = t0 + x * T
        f_e = traj.specific_force_e(t)
        out += wt * T * np.einsum("...ji,...j->...i", earth.C_ie(t), f_e)
    return out


def _piecewise_specific_force_i(traj, t0, T):
    """Gauss-Legendre per interval, split at the manoeuvre breakpoints (the acceleration jumps there).

    ``t0`` must be ascending (as the callers' time grids are)."""
    t0 = np.asarray(t0, float)
    flat = t0.reshape(-1)
    out = _gauss_specific_force_i(traj, flat, T)
    bps = traj.breakpoints
    if len(bps):
        i0 = np.searchsorted(flat, bps - T, side="right")
        i1 = np.searchsorted(flat, bps, side="left")
        hit = np.unique(np.concatenate([np.arange(a, b) for a, b in zip(i0, i1, strict=True)] or [np.zeros(0, int)]))
        for k in hit.astype(int):
            a, b = flat[k], flat[k] + T
            cuts = np.concatenate([[a], bps[(bps > a) & (bps < b)], [b]])
            out[k] = sum(_gauss_specific_force_i(traj, np.array([lo]), hi - lo)[0]
                         for lo, hi in itertools.pairwise(cuts))
    return out.reshape((*t0.shape, 3))


@njit(cache=True, nogil=True)
def hull_state(t: float, hp: np.ndarray, seg: np.ndarray, C_bi: np.ndarray, w_b: np.ndarray,
               work: np.ndarray) -> None:
    """Hull attitude C_b^i (into ``C_bi``) and inertial rate omega_ib^b (into ``w_b``) at time t.

    C_b^i = C_e^i(t) C_n^e(L, lambda) C_b^n(roll, pitch, heading) as in
    simulator.SensorSimulatorCore.hull_C_bi; omega_ib^b = omega_nb^b +
    C_n^b (omega_ie^n + omega_en^n), with omega_en^n = (lambda_dot cos L,
    -L_dot, -lambda_dot sin L) and the ZYX Euler-rate relation for omega_nb^b.
    ``work``: a (3, 3, 3) scratch array.
    """
    psi_c, r, v, _, N, E = course_state(seg, t)
    L = hp[0] + N * hp[2]
    lam = hp[1] + E * hp[3]
    Ld = v * math.cos(psi_c) * hp[2]
    ld = v * math.sin(psi_c) * hp[3]
    ar, wr, ap, wp, ay, wy = hp[4], hp[5], hp[6], hp[7], hp[8], hp[9]
    phi = ar * math.sin(wr * t + 0.0)
    the = ap * math.sin(wp * t + 1.0)
    psi = psi_c + ay * math.sin(wy * t + 2.0)
    phid = ar * wr * math.cos(wr * t + 0.0)
    thed = ap * wp * math.cos(wp * t + 1.0)
    psid = r + ay * wy * math.cos(wy * t + 2.0)
    sf, cf, st, ct, sp, cp = math.sin(phi), math.cos(phi), math.sin(the), math.cos(the), math.sin(psi), math.cos(psi)
    Cbn, Cne, Cbe = work[0], work[1], work[2]
    Cbn[0, 0], Cbn[0, 1], Cbn[0, 2] = ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp
    Cbn[1, 0], Cbn[1, 1], Cbn[1, 2] = ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp
    Cbn[2, 0], Cbn[2, 1], Cbn[2, 2] = -st, sf * ct, cf * ct
    sL, cL, sl, cl = math.sin(L), math.cos(L), math.sin(lam), math.cos(lam)
    # C_n^e = (C_e^n)^T, Eq. (7)
    Cne[0, 0], Cne[1, 0], Cne[2, 0] = -cl * sL, -sl * sL, cL
    Cne[0, 1], Cne[1, 1], Cne[2, 1] = -sl, cl, 0.0
    Cne[0, 2], Cne[1, 2], Cne[2, 2] = -cl * cL, -sl * cL, -sL
    c, s = math.cos(earth.OMEGA_IE * t), math.sin(earth.OMEGA_IE * t)
    for i in range(3):
        for j in range(3):
            Cbe[i, j] = Cne[i, 0] * Cbn[0, j] + Cne[i, 1] * Cbn[1, j] + Cne[i, 2] * Cbn[2, j]
    for j in range(3):              # C_e^i = R_z(omega_ie t)
        C_bi[0, j] = c * Cbe[0, j] - s * Cbe[1, j]
        C_bi[1, j] = s * Cbe[0, j] + c * Cbe[1, j]
        C_bi[2, j] = Cbe[2, j]
    w_in0 = earth.OMEGA_IE * cL + ld * cL
    w_in1 = -Ld
    w_in2 = -earth.OMEGA_IE * sL - ld * sL
    for i in range(3):
        w_b[i] = Cbn[0, i] * w_in0 + Cbn[1, i] * w_in1 + Cbn[2, i] * w_in2
    w_b[0] += phid - psid * st
    w_b[1] += thed * cf + psid * ct * sf
    w_b[2] += -thed * sf + psid * ct * cf


def hull_grid_step(imu_rate: float) -> int:
    """Samples between exact :func:`hull_state` evaluations of :func:`hull_sample`."""
    return max(1, round(imu_rate / HULL_RATE_HZ))


def hull_cache() -> np.ndarray:
    """The cache of :func:`hull_sample`: rows [grid index, C_b^i (9), omega_ib^b (3)], empty."""
    c = np.zeros((2, 13))
    c[:, 0] = -1.0
    return c


@njit(cache=True, nogil=True)
def _hull_row(g, h, dt, hp, seg, row, C_bi, w_b, work):
    hull_state((g * h + 0.5) * dt, hp, seg, C_bi, w_b, work)
    row[0] = g
    for i in range(3):
        for j in range(3):
            row[1 + 3 * i + j] = C_bi[i, j]
        row[10 + i] = w_b[i]


@njit(cache=True, nogil=True)
def hull_sample(k: int, dt: float, h: int, hp: np.ndarray, seg: np.ndarray, cache: np.ndarray, C_bi: np.ndarray,
                w_b: np.ndarray, work: np.ndarray) -> None:
    """Hull C_b^i and omega_ib^b at the middle of sample k: exact every h samples (at the middle of samples
    0, h, 2h, ...), linear in between; ``cache`` from :func:`hull_cache` (h = 1: exact everywhere)."""
    g = k // h
    fr = (k - g * h) / h
    if cache[0, 0] != g:
        if cache[1, 0] == g:
            cache[0, :] = cache[1, :]
        else:
            _hull_row(g, h, dt, hp, seg, cache[0], C_bi, w_b, work)
    if fr > 0.0 and cache[1, 0] != g + 1:
        _hull_row(g + 1, h, dt, hp, seg, cache[1], C_bi, w_b, work)
    a = 1.0 - fr
    for i in range(3):
        for j in range(3):
            C_bi[i, j] = a * cache[0, 1 + 3 * i + j] + (fr * cache[1, 1 + 3 * i + j] if fr > 0.0 else 0.0)
        w_b[i] = a * cache[0, 10 + i] + (fr * cache[1, 10 + i] if fr > 0.0 else 0.0)
