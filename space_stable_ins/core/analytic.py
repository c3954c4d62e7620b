"""Analytic error propagation of the space-stable INS: Eq. (12), (13), (14), Table 1.

Angles are position-error angles: dL is the latitude error, dE = cos L * d_lambda
is the *east* position-error angle (east distance / R).  Eq. (12) and Table 1
use dE for their "delta lambda": with it the paper's own Table 2 is
reproduced (e.g. eps_x: 0.65 nmile = 1.01 nmile * sin L), with the true
longitude arc it is not.  Distances: lat = R_M dL, east = R_N dE.

Two corrections to the printed Eq. (12), both checked against simulation:
* the accelerometer terms carry the sign that Eq. (9)-(11) give
  (steady Schuler loop: dL = phi_E + df_N / g, dE = -phi_N + df_E / g); the
  printed Eq. (12) has all of them with the opposite sign;
* the initial azimuth term is -phi_z0 cos L in dE (a rotation about the polar
  axis shifts longitude by -phi_z0, i.e. east distance -R cos L phi_z0); the
  printed Eq. (12) has -phi_z0, which is the longitude arc, inconsistent with
  its other terms.
Schuler and Foucault oscillations are omitted, as in the paper.
"""

from collections.abc import Sequence
from typing import Any

import numpy as np

from . import earth, units

OMEGA = earth.OMEGA_IE

#: a 3-vector of error terms (x, y, z)
Vector3 = Sequence[float] | np.ndarray


def position_error(t: float | np.ndarray, L: float, psi0: Vector3 = (0.0, 0.0, 0.0), d_omega: Vector3 = (0.0, 0.0, 0.0),
                   d_f: Vector3 = (0.0, 0.0, 0.0), g: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (12): latitude and east position-error angles (rad) at times t (s).

    psi0: initial attitude error Psi_0^e (rad); d_omega: constant drift
    delta_omega_d^p (rad/s); d_f: constant accelerometer error delta f^p (m/s^2).
    p-frame: x in the initial meridian plane on the equator, z the polar axis.
    """
    t = np.asarray(t, float)
    if g is None:
        g = float(earth.normal_gravity_somigliana(L))
    s, c = np.sin(OMEGA * t), np.cos(OMEGA * t)
    sL, cL = np.sin(L), np.cos(L)
    px, py, pz = psi0
    wx, wy, wz = d_omega
    fx, fy, fz = d_f
    dL = (-px * s + py * c - wx * t * s + wy * t * c
          - fx * sL * c / g - fy * sL * s / g + fz * cL / g)
    dE = (px * c * sL + py * s * sL - pz * cL + wx * t * c * sL + wy * t * s * sL - wz * t * cL
          - fx * s / g + fy * c / g)
    return dL, dE


def divergent_error(t: float | np.ndarray, L: float, eps: Vector3 = (0.0, 0.0, 0.0), alpha_xz: float = 0.0,
                    alpha_yz: float = 0.0, dS_z: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (14): the divergent part, from Eq. (12) with Eq. (13) and omega_ie^e = [0, 0, omega_ie]."""
    d_omega = (alpha_xz * OMEGA + eps[0], alpha_yz * OMEGA + eps[1], dS_z * OMEGA + eps[2])
    return position_error(t, L, d_omega=d_omega)


def to_nmile(dL: np.ndarray, dE: np.ndarray, L: float, h: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Position-error angles -> (latitude error, east error) in nautical miles."""
    R_M, R_N = earth.radii(L)
    return units.to_nmile(dL * (R_M + h)), units.to_nmile(dE * (R_N + h))


# Table 1: per error term, the latitude and longitude error laws (per unit error).
TABLE1 = {
    "eps_x":    ("-t sin(w t)",      "t cos(w t) sin L"),
    "eps_y":    ("t cos(w t)",       "t sin(w t) sin L"),
    "eps_z":    ("-",                "-t cos L"),
    "alpha_xz": ("-w t sin(w t)",    "w t cos(w t) sin L"),
    "alpha_yz": ("w t cos(w t)",     "w t sin(w t) sin L"),
    "dS_z":     ("-",                "-w t cos L"),
}


def table1_law(term: str, t: float | np.ndarray, L: float) -> tuple[np.ndarray, np.ndarray]:
    """Latitude and east error angles per unit error (rad per rad/s, or per rad) for a Table-1 term."""
    unit: dict[str, dict[str, Any]] = {
        "eps_x": dict(eps=(1, 0, 0)), "eps_y": dict(eps=(0, 1, 0)), "eps_z": dict(eps=(0, 0, 1)),
        "alpha_xz": dict(alpha_xz=1.0), "alpha_yz": dict(alpha_yz=1.0), "dS_z": dict(dS_z=1.0)}
    if term not in unit:
        raise KeyError(f"unknown Table-1 term {term!r}; use one of {sorted(unit)}")
    return divergent_error(t, L, **unit[term])
