"""Covariance analysis against the Monte Carlo and against single-error simulations; its numerics over a week;
the navigation fix's covariance (core.covariance.FixCovariance) against it."""

import dataclasses

import numpy as np
import pytest

from space_stable_ins import resources
from space_stable_ins.core import batch, scenario, units
from space_stable_ins.core import covariance as core_cov
from space_stable_ins.resources import config_path
from space_stable_ins.studies import agreement, covariance, montecarlo


def test_covariance_agrees_with_montecarlo_within_its_sampling_error():
    """Full random model, 200 runs x 12 h (1-Hz navigation): the agreement verdict (studies/agreement.py)."""
    scn = scenario.load(config_path("full_random.yaml")).with_changes(duration_h=12.0, nav_rate_hz=1.0,
                                                                       output_interval_s=600.0)
    res, (t, lat, lon) = montecarlo.run_montecarlo(scn, 200, executor="inprocess")
    cov = covariance.propagate(scn, t)
    c = covariance.compare(res, cov, lat, lon)
    assert c["agreement"]["agree"], c
    assert c["lat_max_abs_mean_in_se"] < 4 and c["lon_max_abs_mean_in_se"] < 4, c


@pytest.mark.parametrize("errors", [{"gyro": {"bias_deg_h": [1e-4, 0, 0]}},
                                    {"gyro": {"misalignment_arcsec": {"yz": 2.0}}},
                                    {"accel": {"bias_ug": [0, 0, 10.0]}},
                                    {"initial_attitude_arcsec": [0, 2.0, 0]}],
                         ids=["eps_x", "alpha_yz", "acc_z", "psi_y"])
def test_one_constant_term_gives_sigma_equal_to_its_simulated_error(errors):
    """A term drawn N(0, value^2) has sigma(t) = |error of the value| (Schuler oscillations included)."""
    scn = scenario.from_mapping({"start": {"latitude_deg": 40.0, "longitude_deg": 116.3, "altitude_m": 0.0},
                                 "duration_h": 48.0, "nav_rate_hz": 1.0, "output_interval_s": 300.0,
                                 "errors": errors})
    res = batch.run(scn)
    cov = covariance.propagate(scn, res.t)
    peak = max(np.max(np.abs(res.lat_err_nmi)), np.max(np.abs(res.lon_err_nmi)))
    assert np.max(np.abs(cov["lat_sigma"] - np.abs(res.lat_err_nmi))) < 0.01 * peak
    assert np.max(np.abs(cov["lon_sigma"] - np.abs(res.lon_err_nmi))) < 0.01 * peak


def test_covariance_study_168h():
    res, cov = covariance.run_covariance(scenario.load(config_path("full_random.yaml")))
    assert res["kind"] == "covariance" and len(res["t_s"]) == 168 * 60
    assert res["rows"][-1]["time_h"] == 168.0 and res["rows"][-1]["radial_rms_nmi"] > 1.0
    assert cov["radial_rms"][-1] > 2 * cov["radial_rms"][int(12 * units.HOUR / 60)]   # unbounded growth


def _correlation_matrix(P):
    """P scaled to unit diagonal on its excited states (the states span 1e-20 rad^2 ... 1e7 m^2)."""
    d = np.diag(P)
    keep = d > 0
    s = 1.0 / np.sqrt(d[keep])
    return P[np.ix_(keep, keep)] * s[:, None] * s[None, :]


@pytest.mark.parametrize("name", sorted(resources.shipped_scenarios()))
def test_covariance_stays_positive_semidefinite_over_a_week(name):
    """Every state covariance over 168 h (1-h steps, where Van Loan on the whole step lost every digit to
    exp(dt / 100 s), and 10-min steps) is symmetric positive semi-definite, every |correlation| <= 1, and the
    two step lengths give the same sigmas."""
    scn = scenario.load(resources.shipped_scenarios()[name]).with_changes(duration_h=168.0)
    scn = dataclasses.replace(scn, trajectory=dataclasses.replace(scn.trajectory, speed=0.0, manoeuvres=()))
    for P in core_cov.Propagator(scn).steps(3600.0, 168):
        np.testing.assert_array_equal(P, P.T)
        R = _correlation_matrix(P)
        assert np.all(np.abs(R) <= 1.0 + 1e-9)
        assert R.size == 0 or np.min(np.linalg.eigvalsh(R)) > -1e-9
    hourly = covariance.propagate(scn, np.arange(1, 169) * 3600.0)
    fine = covariance.propagate(scn, np.arange(1, 1009) * 600.0)
    for key in ("lat_sigma", "lon_sigma", "radial_rms", "lat_lon_corr"):
        assert np.all(np.isfinite(hourly[key]))
        np.testing.assert_allclose(hourly[key], fine[key][5::6], rtol=1e-6, atol=1e-9 if key == "lat_lon_corr" else 0)
    assert np.all(np.abs(hourly["lat_lon_corr"]) <= 1.0)
    if scn.errors.gyro.bias.any():
        assert np.all(hourly["lat_sigma"] > 0) and np.all(hourly["lon_sigma"] > 0)
    else:                                               # no error terms: zero sigmas, correlation 0 (not NaN)
        assert not np.any(hourly["lat_sigma"]) and not np.any(hourly["lat_lon_corr"])


def test_an_indefinite_covariance_raises():
    bad = np.array([[[1.0, 2.0], [2.0, 1.0]]])                    # eigenvalues 3, -1: correlation 2
    with pytest.raises(ArithmeticError, match="not positive semi-definite"):
        core_cov.sigmas_and_correlation(bad)


@pytest.mark.parametrize("name", ["default", "full_random"])
def test_fix_covariance_is_the_covariance_analysis(name):
    """The NavSatFix variances (core.covariance.FixCovariance, the node's and the batch bag's) are the
    covariance analysis' sigma^2 of the scenario: exact at the table's times (every navigation step of the first
    minute), interpolated within 0.4 % of sigma between them; the same whether the table was computed ahead or
    extended on demand."""
    scn = scenario.load(config_path(f"{name}.yaml")).with_changes(duration_h=168.0)
    fc = core_cov.FixCovariance(scn)
    assert len(fc.t) == 1                                           # nothing computed before it is asked
    fc.extend(scn.duration)                                         # the whole week ahead
    for t_s in (0.1, 0.5, 1.0, 60.0, 3600.0, 24 * units.HOUR, 168 * units.HOUR,         # table times
                60.5, 630.0, 3630.0, 24 * units.HOUR + 25.0, 168 * units.HOUR - 7.5):
        cov = covariance.propagate(scn, np.array([t_s]))        # one step from 0 to t_s: no interpolation
        east, north, up = fc.variances(t_s)
        tol = 1e-7 if np.isclose(t_s, fc.t).any() else 4e-3
        assert np.sqrt(north) == pytest.approx(cov["lat_sigma"][0] * units.NMILE, rel=tol, abs=1e-9), t_s
        assert np.sqrt(east) == pytest.approx(cov["lon_sigma"][0] * units.NMILE, rel=tol, abs=1e-9), t_s
        assert up == core_cov.SIGMA_UP_M ** 2 == 1.0
    t = np.linspace(0.0, 168 * units.HOUR, 1001)
    lazy = core_cov.FixCovariance(scn)                              # the node's: grown as the run asks
    lazy.variances(0.1)
    assert lazy.t[-1] == pytest.approx(core_cov.FIX_SEGMENTS[0][1])  # the first segment only
    asked = [lazy.variances(t_s) for t_s in t[:500]] + [lazy.variances(t)]
    ahead = [fc.variances(t_s) for t_s in t[:500]] + [fc.variances(t)]
    for a, b in zip(asked, ahead, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=0)
    assert len(fc.t) == 1 + 600 + 240 + 150 + 10050 and not fc.approximations


def test_fix_covariance_names_its_approximations():
    raw = {"start": {"latitude_deg": 40.0}, "motion": {"speed_mps": 5.0}, "duration_h": 1.0,
           "errors": {"gyro": {"bias_deg_h": 1e-4, "bias_instability_deg_h": 1e-4,
                               "bias_instability_tau_s": [600.0, 3600.0, 3600.0]}}}
    fc = core_cov.FixCovariance(scenario.from_mapping(raw))
    assert len(fc.approximations) == 2 and "at rest" in fc.approximations[0] and "largest" in fc.approximations[1]
    with pytest.raises(ValueError, match="one bias-instability time constant"):
        covariance.propagate(scenario.from_mapping(dict(raw, motion={})), np.array([60.0]))


def test_montecarlo_spread_is_the_published_fix_sigma():
    """40 runs x 6 h of full_random.yaml (1-Hz navigation): the chi-square verdict of studies.agreement
    against the published diagonal fix covariance (the latitude / east correlation, |rho| < 0.1, left out as
    the NavSatFix leaves it out) says agree."""
    scn = scenario.load(config_path("full_random.yaml")).with_changes(duration_h=6.0, nav_rate_hz=1.0,
                                                                       output_interval_s=600.0)
    _res, (t, lat, lon) = montecarlo.run_montecarlo(scn, 40, executor="inprocess")
    east, north, _ = core_cov.FixCovariance(scn).variances(t)
    published = {"lat_sigma": np.sqrt(north) / units.NMILE, "lon_sigma": np.sqrt(east) / units.NMILE,
                 "lat_lon_corr": np.zeros(len(t))}
    verdict = agreement.check(t, lat, lon, published)
    print(agreement.format_verdict(verdict))
    assert verdict["agree"], verdict
    ratios = [r[k] for r in verdict["rows"] for k in ("lat_sigma_ratio", "east_sigma_ratio")]
    assert min(ratios) > 0.6 and max(ratios) < 1.4                  # the old envelope was 0.22 x east at 1 h
