"""Error-model configuration: users' units -> SI, and clear errors for bad parameters."""

import math

import numpy as np
import pytest

from space_stable_ins.core import errors, noise, units


def test_unit_conversions():
    assert units.deg_per_hour(1.0) == pytest.approx(math.pi / 180 / 3600)
    assert units.to_deg_per_hour(units.deg_per_hour(0.0001)) == pytest.approx(0.0001)
    assert units.arcsec(3600.0) == pytest.approx(math.pi / 180)
    assert units.ppm(1.0) == 1e-6
    assert units.micro_g(1.0) == pytest.approx(9.80665e-6)
    assert units.to_nmile(1852.0) == 1.0
    assert pytest.approx(math.pi / 180 / 60) == units.DEG_PER_SQRT_HOUR


def test_from_config_converts_to_si():
    m = errors.from_config({
        "gyro": {"bias_deg_h": [1e-4, 0, 0], "scale_factor_ppm": [0, 0, 1],
                 "misalignment_arcsec": {"xz": 2.0, "zy": 1.0}, "arw_deg_sqrt_h": 1e-3},
        "accel": {"bias_ug": 1.0}, "initial_attitude_arcsec": [0, 0, 10]})
    assert m.gyro.bias[0] == pytest.approx(4.84813681e-10, rel=1e-8)
    assert m.gyro.scale_factor[2] == 1e-6
    assert m.gyro.misalignment[0, 2] == pytest.approx(2 * units.ARCSEC)
    assert m.gyro.misalignment[2, 1] == pytest.approx(units.ARCSEC)
    assert m.gyro.white[0] == pytest.approx(1e-3 * math.pi / 180 / 60)
    assert np.allclose(m.accel.bias, 9.80665e-6)
    assert m.psi0[2] == pytest.approx(10 * units.ARCSEC)
    # Eq. (13), paper model: (dS + M) omega_ie^e + eps
    d = m.paper_drift()
    assert d[0] == pytest.approx(m.gyro.bias[0] + 2 * units.ARCSEC * 7.292115e-5)
    assert d[2] == pytest.approx(1e-6 * 7.292115e-5)


@pytest.mark.parametrize("cfg, needle", [
    ({"gyro": {"bias_deg_h": [1, 2]}}, "errors.gyro.bias_deg_h"),
    ({"gyro": {"bias_deg_h": [1, float("nan"), 0]}}, "finite"),
    ({"gyro": {"bias_dph": 1}}, "unknown parameter"),
    ({"gyro": {"misalignment_arcsec": {"xx": 1}}}, "unknown term 'xx'"),
    ({"accel": {"vrw_ug_sqrt_hz": -1}}, "must be >= 0"),
    ({"input_model": "magic"}, "input_model"),
])
def test_bad_parameters_name_the_problem(cfg, needle):
    with pytest.raises(errors.ErrorModelError, match=needle):
        errors.from_config(cfg)


def test_noise_stream_is_reproducible_and_has_the_configured_level():
    m = errors.from_config({"gyro": {"arw_deg_sqrt_h": 0.01}, "accel": {"vrw_ug_sqrt_hz": 5.0}})
    a = noise.NoiseStream(m, 50.0, seed=3)
    b = noise.NoiseStream(m, 50.0, seed=3)
    ca, cb = a.next_chunk(), b.next_chunk()
    assert np.array_equal(ca, cb)
    assert not np.array_equal(a.next_chunk(), ca)            # next chunk: a new stream
    dt = 1 / 50.0
    assert ca[:, 0].std() == pytest.approx(0.01 * units.DEG_PER_SQRT_HOUR / math.sqrt(dt), rel=0.03)
    assert ca[:, 4].std() == pytest.approx(5.0 * units.MICRO_G / math.sqrt(dt), rel=0.03)


def test_gauss_markov_level_and_correlation():
    m = errors.from_config({"gyro": {"bias_instability_deg_h": 1.0, "bias_instability_tau_s": 100.0}})
    st = noise.NoiseStream(m, 10.0, seed=5)
    x = np.concatenate([st.next_chunk() for _ in range(300)])[::10, 1] / units.DEG_PER_HOUR
    assert x.std() == pytest.approx(1.0, rel=0.1)
    assert np.corrcoef(x[:-100], x[100:])[0, 1] == pytest.approx(math.exp(-1), abs=0.06)
