"""The plugin's statistical assertions on synthetic runs (no ROS, no graph; the graph runs are in
test_plugin.py and examples/): NEES consistent / 2x overconfident / underconfident, over one run and over
seeds; the budget against the covariance analysis, within and at twice the budget; the fields of a bag as
arrays (a NavSatFix's covariance as (n, 9))."""

import math

import numpy as np
import pytest

from space_stable_ins.core import scenario
from space_stable_ins.core.batch import position_errors_m
from space_stable_ins.resources import config_path
from space_stable_ins.testing import TopicData, assert_nees, assert_within_budget, budget_sigma, monte_carlo_scenario

SCN = scenario.load(config_path("default.yaml")).with_changes(duration_h=0.003)
T = np.arange(1, 109) * 0.1
LAT0, LON0, H0 = math.radians(40.0), math.radians(116.3), -100.0


def _fix_topic(name, north, east, sigma):
    """NavSatFix arrays at ``north``/``east`` metres from the start, covariance diag(sigma^2, sigma^2, 1)."""
    from space_stable_ins.core import earth
    R_M, R_N = earth.radii(LAT0)
    lat = LAT0 + north / (R_M + H0)
    lon = LON0 + east / ((R_N + H0) * math.cos(LAT0))
    cov = np.zeros((len(T), 9))
    cov[:, 0] = cov[:, 4] = sigma ** 2
    cov[:, 8] = 1.0
    return TopicData(name, "sensor_msgs/msg/NavSatFix", T.copy(),
                     {"latitude": np.degrees(lat), "longitude": np.degrees(lon), "altitude": np.full(len(T), H0),
                      "position_covariance": cov})


class FakeRun:
    def __init__(self, topics, errors=None):
        self.topics, self.scenario = topics, SCN
        self.errors = errors

    def topic(self, name):
        return self.topics[name]


def _filter_runs(seeds, claimed_over_true):
    """Runs of a filter whose errors are N(0, s(t)^2) per axis, constant over the run (an INS's: a drawn bias),
    claiming sigma s(t) * claimed_over_true."""
    out = []
    s = 1e-3 * T ** 2
    truth = _fix_topic("/ssins/truth/fix", np.zeros(len(T)), np.zeros(len(T)), 0.0)
    for seed in seeds:
        z = np.random.default_rng(seed).standard_normal(2)
        est = _fix_topic("/my/fix", z[0] * s, z[1] * s, s * claimed_over_true)
        out.append(FakeRun({"/my/fix": est, "/ssins/truth/fix": truth}))
    return out


def test_nees_of_a_consistent_filter_passes_and_a_2x_overconfident_one_fails():
    runs = _filter_runs(range(8), 1.0)
    res = assert_nees(runs, "/my/fix")
    assert res.runs == 8 and res.dims == 2 and len(res.t) == 5 and res.t[-1] == pytest.approx(10.8)
    assert res.bounds[0] < np.mean(res.nees) < res.bounds[1]
    with pytest.raises(AssertionError, match=r"above its 95 % bounds .*overconfident, its errors 1\.\d+x|"
                       r"above its 95 % bounds .*overconfident, its errors 2\.\d+x") as info:
        assert_nees(_filter_runs(range(8), 0.5), "/my/fix")
    assert "16 degrees of freedom, over 5 check times" in str(info.value)
    with pytest.raises(AssertionError, match="underconfident"):
        assert_nees(_filter_runs(range(8), 20.0), "/my/fix")


def test_nees_of_one_run_has_two_degrees_of_freedom():
    (run,) = _filter_runs([1], 1.0)
    res = assert_nees(run, "/my/fix", times=[10.8])
    assert res.runs == 1 and len(res.t) == 1
    lo, hi = res.bounds
    from scipy.stats import chi2
    assert (lo, hi) == pytest.approx((chi2.ppf(0.025, 2), chi2.ppf(0.975, 2)))
    with pytest.raises(AssertionError, match="overconfident"):
        assert_nees(_filter_runs([1], 0.01), "/my/fix", times=[10.8])


def test_nees_of_a_pose_in_the_local_enu_frame():
    """PoseWithCovarianceStamped: x east, y north, z up from the scenario's start."""
    truth = _fix_topic("/ssins/truth/fix", 5.0 * T, -2.0 * T, 0.0)       # the vehicle moves
    n = len(T)
    cov = np.zeros((n, 36))
    cov[:, 0] = cov[:, 7] = cov[:, 14] = 0.5 ** 2
    rng = np.random.default_rng(1)
    pose = TopicData("/my/pose", "geometry_msgs/msg/PoseWithCovarianceStamped", T.copy(), {
        "pose.pose.position.x": -2.0 * T + 0.5 * rng.standard_normal(n),
        "pose.pose.position.y": 5.0 * T + 0.5 * rng.standard_normal(n),
        "pose.pose.position.z": np.zeros(n), "pose.covariance": cov})
    res = assert_nees(FakeRun({"/my/pose": pose, "/ssins/truth/fix": truth}), "/my/pose", times=len(T))
    assert 0.5 < res.variance_ratio < 1.6


def test_budget_within_and_at_twice_the_budget():
    sigma = budget_sigma(SCN, T)
    assert sigma.shape == (len(T), 2) and np.all(np.diff(sigma[:, 0]) > 0)
    # about the accelerometer bias (1 ug per axis, each its own sigma) integrated twice, plus the VRW
    g = 9.80665e-6
    expect = math.sqrt((0.5 * g * 10.8 ** 2) ** 2 + g ** 2 * 10.8 ** 3 / 3)
    assert sigma[-1, 0] == pytest.approx(expect, rel=0.01) and sigma[-1, 1] == pytest.approx(expect, rel=0.01)

    def run_with(error):
        return FakeRun({}, errors=TopicData("/ssins/error/position", "geometry_msgs/msg/Vector3Stamped", T.copy(),
                                            {"vector.x": error[:, 0], "vector.y": error[:, 1]}))
    fine = assert_within_budget(run_with(2.0 * sigma * [1, -1]))
    assert fine.max_ratio == pytest.approx(2.0 / 3.0)
    with pytest.raises(AssertionError, match=r"beyond the budget \(3 sigma of the covariance analysis of scenario "
                       r"'default', normal draw\): first at t = 0\.100 s, worst 2x the budget"):
        assert_within_budget(run_with(6.0 * sigma))


def test_the_budget_of_a_users_fix_topic():
    truth = _fix_topic("/ssins/truth/fix", np.zeros(len(T)), np.zeros(len(T)), 0.0)
    sigma = budget_sigma(SCN, T)
    near = _fix_topic("/my/fix", 1.5 * sigma[:, 0], -1.5 * sigma[:, 1], 1.0)
    res = assert_within_budget(FakeRun({"/my/fix": near, "/ssins/truth/fix": truth}), topic="/my/fix")
    assert res.max_ratio == pytest.approx(0.5, rel=5e-3)
    far = _fix_topic("/my/fix", 7.0 * sigma[:, 0], np.zeros(len(T)), 1.0)
    with pytest.raises(AssertionError, match=r"/my/fix beyond the budget.*north"):
        assert_within_budget(FakeRun({"/my/fix": far, "/ssins/truth/fix": truth}), topic="/my/fix")


def test_monte_carlo_scenarios_are_the_studies_draws():
    a, b = monte_carlo_scenario("default", 0), monte_carlo_scenario("default", 1)
    assert a.raw["errors"] != b.raw["errors"] and a.seed != b.seed
    assert monte_carlo_scenario("default", 1).raw == b.raw                 # a pure function of the index


def test_fix_errors_use_the_batch_engines_definition():
    truth = _fix_topic("/ssins/truth/fix", np.zeros(len(T)), np.zeros(len(T)), 0.0)
    est = _fix_topic("/my/fix", np.full(len(T), 3.0), np.full(len(T), -4.0), 1.0)
    from space_stable_ins.testing import enu_errors
    _t, err, cov = enu_errors(est, truth)
    n, e, _ = position_errors_m((np.radians(est["latitude"]), np.radians(est["longitude"]), est["altitude"]),
                                (np.radians(truth["latitude"]), np.radians(truth["longitude"]), truth["altitude"]))
    assert np.allclose(err[:, 0], e) and np.allclose(err[:, 1], n) and np.allclose(err[:, 1], 3.0, atol=1e-6)
    assert cov.shape == (len(T), 3, 3) and cov[0, 2, 2] == 1.0
