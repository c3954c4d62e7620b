"""The Monte Carlo vs covariance verdict (studies/agreement.py): its false-alarm rate under the null, measured.

Null trials are drawn from the exact joint law of the (latitude, east) errors of ``config/full_random.yaml``
(12 h) at the verdict's epochs: the covariance model's P(t_i) and Phi^(j - i) P(t_i) between epochs (the
correlation in time that made the earlier criterion false-alarm). Each trial is 200 runs, as in the
report that found the problem.
"""

import numpy as np
import pytest

from space_stable_ins.core import scenario, units
from space_stable_ins.resources import config_path
from space_stable_ins.studies import agreement, covariance

RUNS = 200


@pytest.fixture(scope="module")
def law():
    scn = scenario.load(config_path("full_random.yaml")).with_changes(duration_h=12.0)
    t = np.arange(1, 721) * 60.0
    return scn, t, covariance.propagate(scn, t)


def _draw(J, trials, rng, runs=RUNS):
    """(trials, runs, K, 2) draws of the joint law J (2K x 2K)."""
    vals, vecs = np.linalg.eigh(J)
    root = vecs * np.sqrt(np.clip(vals, 0.0, None))
    return (rng.standard_normal((trials, runs, len(J))) @ root.T).reshape(trials, runs, -1, 2)


def _alarm_rate(J, P, trials, rng, scale=1.0):
    hits = 0
    for _ in range(trials // 1000):
        hits += int(np.sum(agreement.rejects(scale * _draw(J, 1000, rng), P)))
    return hits / trials


def test_false_alarm_rate_under_the_null_is_at_most_one_percent(law):
    scn, t, cov = law
    idx = agreement.epoch_indices(t)
    J = covariance.joint_epoch_covariance(scn, t, idx)
    P = agreement.epoch_covariances(cov, idx)
    assert np.allclose(J[np.arange(len(J)), np.arange(len(J))].reshape(-1, 2),
                       P[:, [0, 1], [0, 1]], rtol=1e-9)              # the joint law has the covariance's sigmas
    corr = J / np.sqrt(np.outer(np.diag(J), np.diag(J)))
    assert np.max(np.abs(corr - np.eye(len(J)))) > 0.7               # strongly correlated epochs
    trials = 20_000
    rate = _alarm_rate(J, P, trials, np.random.default_rng(2024))
    print(f"false-alarm rate under the null: {100 * rate:.2f} % of {trials} trials of {RUNS} runs "
          f"(bound {100 * agreement.DEFAULT_ALPHA:g} %)")
    assert 0.002 < rate <= agreement.DEFAULT_ALPHA
    # and it does see a wrong sigma: 15 % too large everywhere
    power = _alarm_rate(J, P, 2000, np.random.default_rng(5), scale=1.15)
    print(f"detection of a 15 % sigma error: {100 * power:.1f} % of 2000 trials")
    assert power > 0.9


def test_the_earlier_criterion_false_alarms_far_more_often(law):
    """Max over time points of |MC sigma / cov sigma - 1| against 3 standard errors, on 48 of the 720 points."""
    scn, t, _cov = law
    idx = list(range(14, 720, 15))
    J = covariance.joint_epoch_covariance(scn, t, idx)
    sig = np.sqrt(np.diag(J)).reshape(-1, 2)
    se = 1.0 / np.sqrt(2.0 * (RUNS - 1))
    rng = np.random.default_rng(7)
    alarms = 0
    trials = 1000
    for _ in range(trials // 500):
        e = _draw(J, 500, rng)
        dev = np.abs(e.std(axis=1, ddof=1) / sig - 1.0) / se
        alarms += int(np.sum(np.max(dev, axis=(1, 2)) > 3.0))
    rate = alarms / trials
    print(f"earlier criterion on 48 time points: false alarms in {100 * rate:.1f} % of {trials} null trials")
    assert rate > 0.05


def test_verdict_of_real_draws_in_words(law):
    scn, t, cov = law
    idx = agreement.epoch_indices(t)
    J = covariance.joint_epoch_covariance(scn, t, idx)
    rng = np.random.default_rng(1)
    e = _draw(J, 1, rng)[0]
    lat, lon = np.zeros((RUNS, len(t))), np.zeros((RUNS, len(t)))
    lat[:, idx], lon[:, idx] = e[..., 0], e[..., 1]
    a = agreement.check(t, lat, lon, cov)
    assert [r["time_h"] for r in a["rows"]] == pytest.approx([3.75, 6.5, 9.25, 12.0])
    assert a["agree"] and a["verdict"].startswith("Monte Carlo and covariance agree") and "1 %" in a["verdict"]
    bad = agreement.check(t, 1.3 * lat, lon, cov)
    assert not bad["agree"] and "DISAGREE" in bad["verdict"] and "latitude 1.3" in bad["verdict"]
    with pytest.raises(ValueError, match="time grid"):
        agreement.check(t[:-1], lat[:, :-1], lon[:, :-1], cov)
    # a 1-h run: from half the run (30 min) to its end
    assert [(i + 1) * 60.0 / units.HOUR for i in agreement.epoch_indices(np.arange(1, 61) * 60.0)] == \
        pytest.approx([38 / 60, 45 / 60, 53 / 60, 1.0])
