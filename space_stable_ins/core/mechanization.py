"""Space-stable mechanization in the e-frame (Eq. 5) with outputs Eq. (6)-(8).

    r_dot^e   = v^e
    v_dot^e   = C_p^e f^p - 2 [omega_ie^e] v^e + g^e
    C_dot_p^e = -[omega_ie^e] C_p^e + C_p^e [omega_d^p]

The navigation computer keeps C_p^e = C_i^e(t) C_p^i: the Earth-rate part of
Eq. (5) is integrated exactly; C_p^i is updated with the rotation increments
the comagnetometers indicate (``omega_d^p``: the residual rotation of the
stable element, zero for an ideal servo).  Per navigation step of length T
the computer receives the velocity increment dv^p = int f^p dt and the rotation
increment dtheta^p = int omega_d^p dt, accumulated from the high-rate samples
as a real INS computer does; the velocity and position update is a
second-order (Heun) step with C_p^e at mid-step.

The vertical channel is unstable (+2 omega_s^2 feedback).  It is damped by a
third-order loop on an external altitude/depth reference h_ref
(delta h = h - h_ref):
    h_dot  = v_up - k1 delta h,  v_dot_up = a_up - k2 delta h - b,  b_dot = k3 delta h
with all three closed-loop poles at -1/tau:  k1 = 3/tau,
k2 = 3/tau^2 + 2 omega_s^2, k3 = 1/tau^3.

Optional horizontal (level) damping with an external velocity reference v_ref
(EM log, or zero at rest) adds  -c (v - v_ref)_level  to v_dot with
c = 2 zeta omega_s: the Schuler and Foucault oscillations decay (time
constant 1 / (zeta omega_s), 2.2 h for the default zeta = 0.1) while the 24-h
errors of Eq. (12) stay, up to a phase lag of about 2 zeta omega_ie / omega_s
(1.2 % at zeta = 0.1, 6 % at zeta = 0.5) that a zero-velocity reference
imposes on them.  It is off by default (the paper's Eq. 12 assumes damped
Schuler oscillations: compare both).
"""

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from . import earth
from .earth import OMEGA_IE, ecef_to_geodetic_warm, gravity_xyz
from .transform import matmul3_into, rotvec_into

# state vector layout
R_, V_, B_, C_ = slice(0, 3), slice(3, 6), 6, slice(7, 16)
STATE_SIZE = 16
OMEGA_S2 = 9.80 / 6.371e6   # Schuler frequency squared, only for the damping gains


@dataclass
class Damping:
    vertical: bool = True
    vertical_tau: float = 100.0       # s, triple pole of the depth loop
    horizontal: bool = False
    horizontal_zeta: float = 0.1      # damping ratio of the Schuler loop (see module docstring)

    def params(self, T: float) -> np.ndarray:
        tau = self.vertical_tau
        c_h = 2.0 * self.horizontal_zeta * math.sqrt(OMEGA_S2)
        return np.array([T, 3.0 / tau, 3.0 / tau ** 2 + 2.0 * OMEGA_S2, 1.0 / tau ** 3,
                         c_h, float(self.vertical), float(self.horizontal)])


def initial_state(r_e: np.ndarray, v_e: np.ndarray, C_pi: np.ndarray) -> np.ndarray:
    """Navigation state vector from position, velocity and the computer's C_p^i."""
    x = np.zeros(STATE_SIZE)
    x[R_] = r_e
    x[V_] = v_e
    x[C_] = np.asarray(C_pi, float).reshape(9)
    return x


@njit(cache=True, nogil=True, inline="always")
def damp(rx: float, ry: float, rz: float, vx: float, vy: float, vz: float, b: float, dh: float, v_ref: np.ndarray,
         ux: float, uy: float, uz: float, p: np.ndarray) -> tuple[float, float, float, float, float, float, float]:
    """One step of the vertical and horizontal damping loops (module docstring), after the Heun step:
    dh = h - h_ref, v_ref^e the velocity reference, u the local up.  Returns r^e, v^e and the loop state b."""
    T, k1, k2, k3, c_h = p[0], p[1], p[2], p[3], p[4]
    if p[5] > 0.5:
        rx -= k1 * dh * T * ux
        ry -= k1 * dh * T * uy
        rz -= k1 * dh * T * uz
        a = (k2 * dh + b) * T
        vx -= a * ux
        vy -= a * uy
        vz -= a * uz
        b += k3 * dh * T
    if p[6] > 0.5:
        ex, ey, ez = vx - v_ref[0], vy - v_ref[1], vz - v_ref[2]
        d = ex * ux + ey * uy + ez * uz
        vx -= c_h * T * (ex - d * ux)
        vy -= c_h * T * (ey - d * uy)
        vz -= c_h * T * (ez - d * uz)
    return rx, ry, rz, vx, vy, vz, b


@njit(cache=True, nogil=True)
def propagate(x: np.ndarray, dv_p: np.ndarray, dth_p: np.ndarray, t0: float, h_ref: np.ndarray, v_ref_e: np.ndarray,
              p: np.ndarray, out_every: int, out_r: np.ndarray, out_v: np.ndarray, k_first: int = 0) -> int:
    """Advance state ``x`` (in place) by len(dv_p) steps from time t0 (Eq. 5).

    Writes r^e, v^e after every ``out_every``-th step of the run into out_r/out_v
    (step k of this call is step ``k_first + k`` of the run) and returns the
    number of rows written.  Scalar code without allocations in
    the loop: this is the hot loop of 168-h runs.
    """
    T = p[0]
    vertical, horizontal = p[5] > 0.5, p[6] > 0.5
    w = OMEGA_IE
    n_out = 0
    rx, ry, rz, vx, vy, vz, b = x[0], x[1], x[2], x[3], x[4], x[5], x[6]
    C_pi = x[7:16].copy().reshape(3, 3)
    C_mid = C_pi.copy()
    R = np.empty((3, 3))
    tmp = np.empty((3, 3))
    L_prev = math.atan2(rz, math.sqrt(rx * rx + ry * ry) * (1.0 - earth.E2))
    iters = 6
    for k in range(dv_p.shape[0]):
        t_mid = t0 + (k + 0.5) * T
        if dth_p[k, 0] != 0.0 or dth_p[k, 1] != 0.0 or dth_p[k, 2] != 0.0:
            rotvec_into(0.5 * dth_p[k, 0], 0.5 * dth_p[k, 1], 0.5 * dth_p[k, 2], R)
            matmul3_into(C_pi, R, C_mid)
            rotvec_into(dth_p[k, 0], dth_p[k, 1], dth_p[k, 2], R)
            matmul3_into(C_pi, R, tmp)
            C_pi[:, :] = tmp
        else:
            C_mid[:, :] = C_pi
        # dv^e = C_i^e(t_mid) C_p^i dv^p
        ax = C_mid[0, 0] * dv_p[k, 0] + C_mid[0, 1] * dv_p[k, 1] + C_mid[0, 2] * dv_p[k, 2]
        ay = C_mid[1, 0] * dv_p[k, 0] + C_mid[1, 1] * dv_p[k, 1] + C_mid[1, 2] * dv_p[k, 2]
        az = C_mid[2, 0] * dv_p[k, 0] + C_mid[2, 1] * dv_p[k, 1] + C_mid[2, 2] * dv_p[k, 2]
        c, s = math.cos(w * t_mid), math.sin(w * t_mid)
        dvx, dvy, dvz = c * ax + s * ay, -s * ax + c * ay, az
        gx, gy, gz = gravity_xyz(rx + 0.5 * T * vx, ry + 0.5 * T * vy, rz + 0.5 * T * vz)
        # Heun step; omega_ie^e x v = (-w v_y, w v_x, 0)
        px = vx + dvx + (gx + 2.0 * w * vy) * T
        py = vy + dvy + (gy - 2.0 * w * vx) * T
        mx, my = 0.5 * (vx + px), 0.5 * (vy + py)
        nvx = vx + dvx + (gx + 2.0 * w * my) * T
        nvy = vy + dvy + (gy - 2.0 * w * mx) * T
        nvz = vz + dvz + gz * T
        rx += 0.5 * T * (vx + nvx)
        ry += 0.5 * T * (vy + nvy)
        rz += 0.5 * T * (vz + nvz)
        vx, vy, vz = nvx, nvy, nvz
        if vertical or horizontal:
            L, lam, h = ecef_to_geodetic_warm(rx, ry, rz, L_prev, iters)
            L_prev = L
            iters = 2
            ux, uy, uz = math.cos(L) * math.cos(lam), math.cos(L) * math.sin(lam), math.sin(L)
            rx, ry, rz, vx, vy, vz, b = damp(rx, ry, rz, vx, vy, vz, b, h - h_ref[k], v_ref_e[k], ux, uy, uz, p)
        if (k_first + k + 1) % out_every == 0:
            out_r[n_out, 0], out_r[n_out, 1], out_r[n_out, 2] = rx, ry, rz
            out_v[n_out, 0], out_v[n_out, 1], out_v[n_out, 2] = vx, vy, vz
            n_out += 1
    x[0], x[1], x[2], x[3], x[4], x[5], x[6] = rx, ry, rz, vx, vy, vz, b
    x[7:16] = C_pi.reshape(9)
    return n_out


def attitude_bn(r_e: np.ndarray, t: float | np.ndarray, C_pi: np.ndarray, C_bp: np.ndarray) -> np.ndarray:
    """Eq. (8): C_b^n = C_e^n C_p^e C_b^p, with C_p^e = C_i^e(t) C_p^i."""
    L, lam, _ = earth.ecef_to_geodetic(r_e)
    return earth.C_en(L, lam) @ earth.C_ie(t) @ C_pi @ C_bp
