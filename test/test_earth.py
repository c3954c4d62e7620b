"""WGS-84 Earth model: geodetic/ECEF round trip, normal gravity, C_e^n (Eq. 6, 7)."""

import numpy as np
import pytest

from space_stable_ins.core import earth, units


def test_geodetic_ecef_round_trip():
    rng = np.random.default_rng(0)
    L = rng.uniform(-np.pi / 2 + 1e-6, np.pi / 2 - 1e-6, 2000)
    L[:3] = [0.0, np.radians(89.9999), np.radians(-89.99)]
    lam = rng.uniform(-np.pi, np.pi, L.size)
    h = rng.uniform(-6000.0, 20000.0, L.size)
    L2, lam2, h2 = earth.ecef_to_geodetic(earth.geodetic_to_ecef(L, lam, h))
    assert np.max(np.abs(L2 - L)) < 1e-13
    assert np.max(np.abs(np.angle(np.exp(1j * (lam2 - lam))))) < 1e-13
    assert np.max(np.abs(h2 - h)) < 1e-6


def test_eq6_altitude_misprint_is_not_used():
    """Eq. (6) prints h = p^2 / cos L - R_N; the correct p / cos L - R_N is implemented."""
    L, h = np.radians(40.0), -100.0
    r = earth.geodetic_to_ecef(L, 0.5, h)
    p = np.hypot(r[0], r[1])
    _, R_N = earth.radii(L)
    assert p / np.cos(L) - R_N == pytest.approx(h, abs=1e-6)
    assert abs(p ** 2 / np.cos(L) - R_N - h) > 1e12
    assert earth.ecef_to_geodetic(r)[2] == pytest.approx(h, abs=1e-6)


@pytest.mark.parametrize("lat_deg, published", [(0.0, 9.7803253359),
                                                (90.0, 9.8321849378)])
def test_normal_gravity_against_published_wgs84(lat_deg, published):
    """NIMA TR8350.2 Table 3.4: gamma_e, gamma_p; our J2..J6 field + centrifugal on the ellipsoid."""
    L = np.radians(min(lat_deg, 89.999999))
    g = earth.gravity_e(earth.geodetic_to_ecef(L, 0.3, 0.0))
    assert np.linalg.norm(g) == pytest.approx(published, abs=2e-7)
    assert earth.normal_gravity_somigliana(np.radians(lat_deg)) == pytest.approx(published, abs=1e-9)


def test_gravity_is_along_the_ellipsoid_normal():
    for lat in np.radians([-70, -20, 10, 40, 80]):
        g_n = earth.C_en(lat, 1.0) @ earth.gravity_e(earth.geodetic_to_ecef(lat, 1.0, 0.0))
        assert abs(g_n[0]) < 1e-8 and abs(g_n[1]) < 1e-8 and g_n[2] > 9.7


def test_C_en_is_orthonormal_ned():
    L, lam = np.radians(40.0), np.radians(116.3)
    C = earth.C_en(L, lam)
    assert np.allclose(C @ C.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(C) == pytest.approx(1.0)
    up_e = earth.geodetic_to_ecef(L, lam, 1.0) - earth.geodetic_to_ecef(L, lam, 0.0)
    assert np.allclose(C @ up_e, [0, 0, -1], atol=1e-9)        # down axis
    north_e = earth.geodetic_to_ecef(L + 1e-7, lam, 0) - earth.geodetic_to_ecef(L, lam, 0)
    assert (C @ north_e)[0] > 0 and abs((C @ north_e)[1]) < 1e-9


def test_C_ie_rotates_with_the_earth():
    t = units.HOUR * 6
    C = earth.C_ie(t)
    # a vector fixed in the i-frame appears to turn west (by -omega t) in the e-frame
    v = C @ np.array([1.0, 0.0, 0.0])
    assert np.arctan2(v[1], v[0]) == pytest.approx(-earth.OMEGA_IE * t)


def test_skew_is_the_papers_bracket():
    from space_stable_ins.core.transform import rotvec_to_matrix, skew
    a, b = np.array([1.0, -2.0, 3.0]), np.array([0.5, 0.25, -1.0])
    assert np.array_equal(skew(a), [[0, -3, -2], [3, 0, -1], [2, 1, 0]])
    assert np.allclose(skew(a) @ b, np.cross(a, b))
    small = 1e-9 * a
    assert np.allclose(rotvec_to_matrix(small), np.eye(3) + skew(small), atol=1e-17)
