"""Vehicle truth: position, velocity, acceleration in the e-frame and attitude.

A vehicle either lies still or steams at constant course and speed at constant
depth.  The track keeps the latitude and longitude rates of the start point
constant (a rhumb line up to the small change of the radii along it), so
r^e(t), v^e(t), a^e(t) are closed-form.  Sea-state attitude motion
(sinusoidal roll, pitch, yaw about the course) moves the hull, not the
stable element: it only reaches the gimbal angles C_b^p and Eq. (8).
"""

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from . import earth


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

    def __post_init__(self):
        R_M, R_N = earth.radii(self.L0)
        self.L_dot = self.speed * np.cos(self.course) / (R_M + self.h0)
        self.lam_dot = self.speed * np.sin(self.course) / ((R_N + self.h0) * np.cos(self.L0))

    @property
    def stationary(self):
        return self.speed == 0.0

    def geodetic(self, t):
        t = np.asarray(t, float)
        return self.L0 + self.L_dot * t, self.lam0 + self.lam_dot * t, self.h0 + 0.0 * t

    def r_e(self, t):
        L, lam, h = self.geodetic(t)
        return earth.geodetic_to_ecef(L, lam, h)

    def kinematics(self, t):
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
        Ld, ld = self.L_dot, self.lam_dot
        r = np.stack([P * cl, P * sl, Q], -1)
        v = np.stack([P1 * Ld * cl - P * sl * ld, P1 * Ld * sl + P * cl * ld, Q1 * Ld], -1)
        a = np.stack([P2 * Ld ** 2 * cl - 2 * P1 * Ld * ld * sl - P * ld ** 2 * cl,
                      P2 * Ld ** 2 * sl + 2 * P1 * Ld * ld * cl - P * ld ** 2 * sl,
                      Q2 * Ld ** 2 + 0.0 * lam], -1)
        return r, v, a

    def v_n(self, t):
        """Velocity in NED (..., 3)."""
        L, lam, _ = self.geodetic(t)
        _, v, _ = self.kinematics(t)
        return np.einsum("...ij,...j->...i", earth.C_en(L, lam), v)

    def specific_force_e(self, t):
        """True specific force f^e = a^e + 2 omega_ie^e x v^e - g^e (Eq. 5 solved for C_p^e f^p)."""
        r, v, a = self.kinematics(t)
        g = earth.gravity_e_array(r)
        return a + 2.0 * np.cross(earth.omega_ie_e, v) - g

    def euler_nb(self, t):
        """Vehicle roll, pitch, heading (rad), (..., 3)."""
        t = np.asarray(t, float)
        w = 2.0 * np.pi / self.wave_period
        return np.stack([self.roll_amp * np.sin(w * t),
                         self.pitch_amp * np.sin(w * t + 1.0),
                         self.course + self.yaw_amp * np.sin(w * t + 2.0)], -1)

    def C_bn(self, t):
        """C_b^n: body (forward-right-down) to NED, (..., 3, 3)."""
        e = self.euler_nb(t)
        return Rotation.from_euler("ZYX", e[..., ::-1].reshape(-1, 3)).as_matrix().reshape(e.shape[:-1] + (3, 3))


# Gauss-Legendre nodes on [0, 1] for integrating the specific force of a moving vehicle.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(4)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W


def integrated_specific_force_i(traj, t0, T):
    """Integral of the true specific force in the i-frame over [t0, t0 + T], shape (n, 3).

    The i-frame coincides with the e-frame at t = 0 (Sect. 4.1 (a)), so
    f^i = C_e^i(t) f^e.  At rest f^e is constant and the integral is closed
    form; a moving vehicle uses 4-point Gauss-Legendre quadrature.
    """
    t0 = np.asarray(t0, float)
    w = earth.OMEGA_IE
    if traj.stationary:
        f_e = traj.specific_force_e(np.zeros(1))[0]
        tm = t0 + 0.5 * T
        half = np.sin(0.5 * w * T) / w
        S = 2.0 * np.cos(w * tm) * half       # integral of cos(w t)
        Cs = 2.0 * np.sin(w * tm) * half      # integral of sin(w t)
        return np.stack([S * f_e[0] - Cs * f_e[1], Cs * f_e[0] + S * f_e[1],
                         np.full_like(tm, T * f_e[2])], -1)
    out = np.zeros(t0.shape + (3,))
    for x, wt in zip(_GL_X, _GL_W):
        t = t0 + x * T
        f_e = traj.specific_force_e(t)
        f_i = np.einsum("...ji,...j->...i", earth.C_ie(t), f_e)   # C_e^i = (C_i^e)^T
        out += wt * T * f_i
    return out
