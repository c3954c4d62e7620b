"""Conversions between users' units (config files, reports) and SI.

Everything inside the core is SI: rad, rad/s, m, m/s^2, s.
"""

import math
from typing import TypeVar

import numpy as np

#: a value in one unit: a scalar or an array (the conversions keep its kind)
Value = TypeVar("Value", float, np.ndarray)

DEG = math.pi / 180.0
ARCSEC = DEG / 3600.0
HOUR = 3600.0
DEG_PER_HOUR = DEG / HOUR                   # rad/s
DEG_PER_SQRT_HOUR = DEG / math.sqrt(HOUR)   # rad/sqrt(s)  (angle random walk)
DEG_PER_HOUR_SQRT_HOUR = DEG / HOUR / math.sqrt(HOUR)  # rad/s/sqrt(s) (rate random walk)
PPM = 1e-6
G0 = 9.80665                                # m/s^2, standard gravity (only for µg units)
MICRO_G = 1e-6 * G0
UG_PER_SQRT_HZ = MICRO_G                    # (m/s^2)/sqrt(Hz) (velocity random walk)
NMILE = 1852.0                              # m, international nautical mile


def deg_per_hour(x: Value) -> Value:
    """deg/h -> rad/s."""
    return x * DEG_PER_HOUR


def to_deg_per_hour(x: Value) -> Value:
    """rad/s -> deg/h."""
    return x / DEG_PER_HOUR


def arcsec(x: Value) -> Value:
    """arcsec -> rad."""
    return x * ARCSEC


def ppm(x: Value) -> Value:
    """ppm -> dimensionless."""
    return x * PPM


def micro_g(x: Value) -> Value:
    """µg -> m/s^2."""
    return x * MICRO_G


def to_nmile(x: Value) -> Value:
    """m -> nautical miles."""
    return x / NMILE
