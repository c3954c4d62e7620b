"""WGS-84 Earth model: constants, radii, gravity, geodetic <-> ECEF, C_e^n.

The e-frame is the usual WGS-84 ECEF frame (X through the Greenwich meridian).
The paper puts X_e through the initial local meridian and adds lambda_0 in
Eq. (6); both give the same geodetic longitude.  The n-frame is
north-east-down, as in the paper (Sect. 4.1 (c)).

Gravity ``g^e`` of Eq. (5) is *gravity* in the Earth-fixed frame:
gravitation of the WGS-84 normal field (zonal harmonics J2, J4, J6) plus the
centrifugal acceleration.  Truth and navigation computer use the same model,
so a perfect instrument set gives a perfect solution.
"""

import math

import numpy as np
from numba import njit

from .units import Value

A = 6378137.0                       # m, semi-major axis
F = 1.0 / 298.257223563             # flattening
B = A * (1.0 - F)                   # m, semi-minor axis
E2 = F * (2.0 - F)                  # first eccentricity squared
EP2 = E2 / (1.0 - E2)               # second eccentricity squared
GM = 3.986004418e14                 # m^3/s^2
OMEGA_IE = 7.292115e-5              # rad/s, Earth rotation rate
# Even zonal harmonics of the WGS-84 normal gravity field (NIMA TR8350.2, Table 3.3:
# J2 = -C20*sqrt(5) etc.).  J8 is ~1e-11 and below 1e-9 m/s^2 at the surface.
J2 = 1.082629821313e-3
J4 = -2.370911200e-6
J6 = 6.083464e-9

# Somigliana closed form (TR8350.2 Eq. 4-1), used only to check the field above.
GAMMA_E = 9.7803253359              # m/s^2, normal gravity at the equator
GAMMA_P = 9.8321849378              # m/s^2, normal gravity at the poles
K_SOMIGLIANA = (B * GAMMA_P) / (A * GAMMA_E) - 1.0

omega_ie_e = np.array([0.0, 0.0, OMEGA_IE])


def radii(L: Value) -> tuple[Value, Value]:
    """Meridian and prime-vertical radii of curvature R_M, R_N (Eq. 10) at latitude L."""
    s2 = np.sin(L) ** 2
    w = np.sqrt(1.0 - E2 * s2)
    R_N = A / w
    R_M = A * (1.0 - E2) / w ** 3
    return R_M, R_N


def normal_gravity_somigliana(L: Value) -> Value:
    """Magnitude of WGS-84 normal gravity on the ellipsoid (Somigliana), m/s^2."""
    s2 = np.sin(L) ** 2
    return GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / np.sqrt(1.0 - E2 * s2)


@njit(cache=True)
def gravity_xyz(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Gravity g^e (gravitation J2..J6 + centrifugal) at ECEF (x, y, z): tuple (gx, gy, gz)."""
    r2 = x * x + y * y + z * z
    r = math.sqrt(r2)
    u = z / r
    u2 = u * u
    q2 = A * A / r2
    # P_n(u) and dP_n/du for n = 2, 4, 6
    p2 = 0.5 * (3.0 * u2 - 1.0)
    d2 = 3.0 * u
    p4 = (35.0 * u2 * u2 - 30.0 * u2 + 3.0) / 8.0
    d4 = (140.0 * u2 * u - 60.0 * u) / 8.0
    p6 = (231.0 * u2 ** 3 - 315.0 * u2 * u2 + 105.0 * u2 - 5.0) / 16.0
    d6 = (1386.0 * u2 * u2 * u - 1260.0 * u2 * u + 210.0 * u) / 16.0
    # V = GM/r (1 - sum J_n (a/r)^n P_n(u)); grad V = dV/dr r_hat + dV/du (z_hat - u r_hat) / r
    dV_dr = -(GM / r2) * (1.0 - 3.0 * J2 * q2 * p2 - 5.0 * J4 * q2 * q2 * p4 - 7.0 * J6 * q2 ** 3 * p6)
    dV_du = -(GM / r) * (J2 * q2 * d2 + J4 * q2 * q2 * d4 + J6 * q2 ** 3 * d6)
    radial = dV_dr / r - dV_du * u / r2
    w2 = OMEGA_IE * OMEGA_IE
    return radial * x + w2 * x, radial * y + w2 * y, radial * z + dV_du / r


@njit(cache=True)
def gravity_e(r_e: np.ndarray) -> np.ndarray:
    """Gravity g^e at ECEF position ``r_e`` (3,), as an array."""
    gx, gy, gz = gravity_xyz(r_e[0], r_e[1], r_e[2])
    return np.array([gx, gy, gz])


def gravity_e_array(r_e: np.ndarray) -> np.ndarray:
    """Vectorised :func:`gravity_e` for positions of shape (..., 3)."""
    r_e = np.asarray(r_e, dtype=float)
    flat = r_e.reshape(-1, 3)
    out = np.empty_like(flat)
    for i in range(flat.shape[0]):
        out[i] = gravity_e(flat[i])
    return out.reshape(r_e.shape)


def geodetic_to_ecef(L: float | np.ndarray, lam: float | np.ndarray, h: float | np.ndarray) -> np.ndarray:
    """Geodetic latitude, longitude (rad), height (m) -> ECEF r^e (..., 3)."""
    L, lam, h = np.broadcast_arrays(np.asarray(L, float), np.asarray(lam, float),
                                    np.asarray(h, float))
    _, R_N = radii(L)
    cL = np.cos(L)
    return np.stack([(R_N + h) * cL * np.cos(lam),
                     (R_N + h) * cL * np.sin(lam),
                     (R_N * (1.0 - E2) + h) * np.sin(L)], axis=-1)


@njit(cache=True)
def ecef_to_geodetic_scalar(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Exact ECEF -> (L, lambda, h); see :func:`ecef_to_geodetic_warm`."""
    return ecef_to_geodetic_warm(x, y, z, math.atan2(z, math.sqrt(x * x + y * y) * (1.0 - E2)), 6)


@njit(cache=True)
def ecef_to_geodetic_warm(x: float, y: float, z: float, L: float, iterations: int) -> tuple[float, float, float]:
    """Exact ECEF -> (L, lambda, h), iterating Eq. (6) to machine precision.

    Eq. (6): tan L = r_z / p * (1 + e^2 R_N sin L / r_z), p = sqrt(r_x^2 + r_y^2).
    The paper's altitude line reads h = p^2 / cos L - R_N; the correct form,
    used here, is h = p / cos L - R_N (and, near the poles, the equivalent
    h = r_z / sin L - R_N (1 - e^2)).
    """
    p = math.sqrt(x * x + y * y)
    lam = math.atan2(y, x)
    # fixed point of Eq. (6) from the start value L; it contracts by ~e^2 per iteration
    for _ in range(iterations):
        s = math.sin(L)
        R_N = A / math.sqrt(1.0 - E2 * s * s)
        L = math.atan2(z + E2 * R_N * s, p)
    s = math.sin(L)
    c = math.cos(L)
    R_N = A / math.sqrt(1.0 - E2 * s * s)
    h = p / c - R_N if abs(c) > 0.5 else z / s - R_N * (1.0 - E2)
    return L, lam, h


def ecef_to_geodetic(r_e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised exact ECEF -> geodetic.  Returns arrays L, lambda, h."""
    r_e = np.asarray(r_e, dtype=float)
    flat = r_e.reshape(-1, 3)
    out = np.empty_like(flat)
    for i in range(flat.shape[0]):
        out[i] = ecef_to_geodetic_scalar(flat[i, 0], flat[i, 1], flat[i, 2])
    out = out.reshape(r_e.shape)
    return out[..., 0], out[..., 1], out[..., 2]


def C_en(L: float | np.ndarray, lam: float | np.ndarray) -> np.ndarray:
    """C_e^n of Eq. (7): rotation from the e-frame to the NED n-frame, shape (..., 3, 3)."""
    L = np.asarray(L, float)
    lam = np.asarray(lam, float)
    sL, cL, sl, cl = np.sin(L), np.cos(L), np.sin(lam), np.cos(lam)
    z = np.zeros_like(sL * sl)
    return np.stack([np.stack([-cl * sL, -sl * sL, cL + z], -1),
                     np.stack([-sl + 0 * sL, cl + 0 * sL, z], -1),
                     np.stack([-cl * cL, -sl * cL, -sL + z], -1)], -2)


def C_ie(t: float | np.ndarray) -> np.ndarray:
    """C_i^e: i-frame -> e-frame, a rotation by -omega_ie t about Z (i and e coincide at t = 0)."""
    t = np.asarray(t, float)
    c, s = np.cos(OMEGA_IE * t), np.sin(OMEGA_IE * t)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, s, z], -1),
                     np.stack([-s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)
