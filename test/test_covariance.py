"""Covariance analysis against the Monte Carlo and against single-error simulations."""

import numpy as np
import pytest

from space_stable_ins.core import batch, scenario, units
from space_stable_ins.resources import config_path
from space_stable_ins.studies import covariance, montecarlo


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
