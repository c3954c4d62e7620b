"""Raw-data synthesis (core.rawdata, bags.rawdata) and semi-physical replay (core.replay, bags.replay)."""
import numpy as np
import pytest

from space_stable_ins.bags import BagNotFoundError, MessageTypeError, TopicNotFoundError
from space_stable_ins.bags import rawdata as rawbag
from space_stable_ins.bags import replay as replay_bag
from space_stable_ins.bags import typestore as tsm
from space_stable_ins.bags.cdr import StampedEncoder
from space_stable_ins.bags.writer import BagWriter
from space_stable_ins.core import allan, batch, rawdata, replay, scenario
from space_stable_ins.core import units as u
from space_stable_ins.core.noise import CHUNK_S
from space_stable_ins.core.scenario import ScenarioError
from space_stable_ins.resources import config_path

RATE = 200.0
HOURS = 0.05                  # 36000 samples


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    p = tmp_path_factory.mktemp("raw") / "raw"
    info = rawbag.write_bag(p, None, RATE, HOURS, seed=5)
    return p, info


# ---------------------------------------------------------------- synthesis

def test_default_model_has_the_paper_level():
    """RawModel() defaults: detrended RMS 0.01 deg/h for 7 h at 200 Hz (Sect. 5.2)."""
    assert rawdata.expected_rms(rawdata.RawModel(), 200.0, 7.0) == pytest.approx(0.01, rel=0.005)


def test_realisation_rms_matches_expectation():
    m = rawdata.RawModel()
    d = rawdata.synthesize(m, RATE, 0.5, seed=11, keys={"t", "rate_x", "rate_y"})
    for key in ("rate_x", "rate_y"):
        e, _ = replay.extract_random_error(d[key], 1 / RATE, "linear")
        assert replay.rms(e) / u.DEG_PER_HOUR == pytest.approx(rawdata.expected_rms(m, RATE, 0.5), rel=0.05)


def test_probes_consistent_with_eq4():
    """P = S Omega + alpha Omega' + eps (Eq. 4), rates are its calibrated inverse."""
    cal = rawdata.Cell().calibration()
    assert cal.S_y == -cal.S_x and cal.S_x == pytest.approx(4.165, rel=1e-3)     # 1/(rad/s)
    assert abs(cal.alpha_xy / cal.S_x) < 1e-4                                     # < 20 arcsec
    m = rawdata.RawModel(input_rate_deg_h=(15.0, -7.0))
    d = rawdata.synthesize(m, 50.0, 0.01, seed=2)
    om_x = 15.0 * u.DEG_PER_HOUR + d["error_x"]
    om_y = -7.0 * u.DEG_PER_HOUR + d["error_y"]
    np.testing.assert_allclose(d["probe_py"], cal.S_x * om_x + cal.alpha_xy * om_y + cal.eps_x, rtol=0, atol=1e-15)
    np.testing.assert_allclose(d["probe_px"], cal.S_y * om_y + cal.alpha_yx * om_x + cal.eps_y, rtol=0, atol=1e-15)
    np.testing.assert_allclose(d["rate_x"], om_x, rtol=0, atol=1e-16)
    np.testing.assert_allclose(d["rate_y"], om_y, rtol=0, atol=1e-16)
    assert np.all(np.abs(d["cell_temperature"] - 463.15) < 0.05)
    assert np.all(np.abs(d["compensation_field_z"] - 120e-9) < 1e-10)


def test_reproducible_and_block_independent():
    a = rawdata.synthesize(None, RATE, 0.2, seed=4, keys={"rate_x"})["rate_x"]
    b = rawdata.synthesize(None, RATE, 0.4, seed=4, keys={"rate_x"})["rate_x"]
    c = rawdata.synthesize(None, RATE, 0.2, seed=5, keys={"rate_x"})["rate_x"]
    assert np.array_equal(a, b[: len(a)])          # a longer record starts with the shorter one
    assert not np.allclose(a, c)


def test_model_validation():
    with pytest.raises(ValueError, match="arw_deg_sqrt_h"):
        rawdata.RawModel(arw_deg_sqrt_h=-1.0)
    with pytest.raises(ValueError, match="periodic_period_s"):
        rawdata.RawModel(periodic_period_s=0.0)


def test_bag_carries_data_and_metadata(bag):
    from space_stable_ins.bags.reader import read_series
    path, info = bag
    s = read_series(path, "/comag/raw", ["rate_x", "rate_y"])
    d = rawdata.synthesize(None, RATE, HOURS, seed=5, keys={"rate_x"})
    assert np.array_equal(s.values["rate_x"], d["rate_x"])
    assert info["samples"] == len(s) == int(HOURS * 3600 * RATE)
    e, _ = replay.extract_random_error(s.values["rate_y"], 1 / RATE)
    assert info["rms_y_deg_h"] == pytest.approx(replay.rms(e) / u.DEG_PER_HOUR, rel=1e-9)
    assert "expected_rms_deg_h" in s.custom_data["space_stable_ins.synth"]


# ---------------------------------------------------------------- extraction steps

def test_extraction_removes_exactly_the_trend():
    rng = np.random.default_rng(0)
    n, dt = 20000, 0.01
    t = np.arange(n) * dt
    noise = rng.standard_normal(n)
    temp = np.sin(t / 30.0)
    y = 3.0 + 0.2 * t + 1e-3 * t ** 2 + 5.0 * temp + noise
    e, coef = replay.extract_random_error(y, dt, "quadratic", {"T": temp})
    A = np.stack([np.ones(n), t, t ** 2, temp], -1)
    ref = noise - A @ np.linalg.lstsq(A, noise, rcond=None)[0]
    np.testing.assert_allclose(e, ref, atol=1e-9)
    assert coef["T"] == pytest.approx(5.0, abs=0.05)
    assert coef["quad"] == pytest.approx(1e-3, rel=0.05)
    e1, c1 = replay.extract_random_error(y, dt, "mean")
    assert abs(e1.mean()) < 1e-12 and c1["mean"] == pytest.approx(y.mean())


def test_scale_and_mirror():
    e = np.random.default_rng(1).standard_normal(1000)
    s, f = replay.scale_to_level(e, 2.5)
    assert replay.rms(s) == pytest.approx(2.5, rel=1e-12) and f == pytest.approx(2.5 / replay.rms(e))
    idx = replay.mirror_index(np.arange(4000), 1000)
    assert list(idx[995:1005]) == [995, 996, 997, 998, 999, 998, 997, 996, 995, 994]
    assert list(idx[1995:2002]) == [3, 2, 1, 0, 1, 2, 3]
    assert np.max(np.abs(np.diff(idx))) == 1           # continuous: never a jump, no repeated sample


def test_timestamp_policy():
    dt_ns = 5_000_000
    t = np.arange(1000, dtype=np.int64) * dt_ns + 10**18
    rep = replay.ReplayReport()
    g = replay.check_timestamps(t, report=rep)
    assert rep.n_samples == 1000 and rep.bag_rate_hz == pytest.approx(200.0) and rep.n_gaps == 0
    # out of order: refused, or sorted on request
    bad = t.copy()
    bad[[100, 101]] = bad[[101, 100]]
    with pytest.raises(replay.ReplayError, match=r"1 time stamp.* out of order, first at sample 101"):
        replay.check_timestamps(bad)
    rep = replay.ReplayReport()
    g = replay.check_timestamps(bad, allow_reorder=True, report=rep)
    assert rep.reordered and rep.n_out_of_order == 1 and list(g.order[99:103]) == [99, 101, 100, 102]
    # duplicates
    dup = np.insert(t, 500, t[500])
    with pytest.raises(replay.ReplayError, match="1 duplicate time stamp"):
        replay.check_timestamps(dup)
    rep = replay.ReplayReport()
    replay.check_timestamps(dup, allow_duplicates=True, report=rep)
    assert rep.n_duplicates == 1 and rep.n_samples == 1000
    # a small gap is filled, a long one refused
    small = np.delete(t, np.arange(300, 305))
    rep = replay.ReplayReport()
    g = replay.check_timestamps(small, report=rep)
    assert rep.n_gaps == 1 and rep.n_filled == 5 and rep.gaps[0] == (pytest.approx(299 * 0.005), 5)
    v = replay.to_grid(np.arange(1000.0)[np.r_[0:300, 305:1000]], g)
    np.testing.assert_allclose(v, np.arange(1000.0))
    big = np.delete(t, np.arange(300, 320))
    with pytest.raises(replay.ReplayError, match=r"gap of 20 sample\(s\) \(0.1 s\) after t = 1.495"):
        replay.check_timestamps(big)
    replay.check_timestamps(big, max_gap_s=0.2)
    # jitter
    jit = t.copy()
    jit[700] += dt_ns // 3
    with pytest.raises(replay.ReplayError, match="not uniformly sampled"):
        replay.check_timestamps(jit)
    # a constant clock-rate offset is absorbed in the fitted rate
    slow = (np.arange(1000) * dt_ns * (1 + 3e-5)).astype(np.int64) + 10**18
    rep = replay.ReplayReport()
    replay.check_timestamps(slow, report=rep)
    assert rep.bag_rate_hz == pytest.approx(200.0 / (1 + 3e-5), rel=1e-9)


def test_config_errors(bag):
    path, _ = bag
    with pytest.raises(replay.ReplayError, match="unknown key"):
        replay.parse_config({"file": "x", "levle_deg_h": 1})
    with pytest.raises(ScenarioError, match=r"replay\.file"):        # ReplayError is a ScenarioError
        replay.parse_config({"topic": "/a"})
    with pytest.raises(replay.ReplayError, match=r"replay\.detrend"):
        replay.parse_config({"file": "x", "detrend": "cubic"})
    with pytest.raises(BagNotFoundError):
        replay_bag.load({"file": str(path) + "_nope"}, RATE)
    with pytest.raises(TopicNotFoundError):
        replay_bag.load({"file": str(path), "topic": "/other"}, RATE)
    with pytest.raises(MessageTypeError, match="no numeric field 'rate_q'"):
        replay_bag.load({"file": str(path), "axes": {"x": "rate_q"}}, RATE)
    with pytest.raises(replay.ReplayError, match="recycle: mirror"):
        replay_bag.load({"file": str(path), "recycle": "none"}, RATE, duration=3600.0)


# ---------------------------------------------------------------- round trip

def test_roundtrip_level_and_allan_figures(bag):
    """synthesise -> bag -> replay: requested level, trend removed, mirrored, Allan figures scaled.

    Tolerances: RMS to 1e-9 (exact by construction); ARW of the replayed
    error within 15 % of the model's ARW times the scale factor (the -1/2
    region of a 0.05-h record is well determined).
    """
    path, _ = bag
    level = 1e-4
    run_h = 0.2
    noise = replay_bag.make_extra_gyro_noise({"file": str(path), "level_deg_h": level}, RATE, run_h * 3600)
    rep = noise.report
    assert rep.n_samples == 36000 and rep.bag_rate_hz == pytest.approx(RATE) and rep.copies == pytest.approx(4.0)
    assert set(rep.axes) == {"x", "y", "z"} and rep.axes["z"] == ("rate_x", pytest.approx(HOURS * 1800))
    n_chunk = int(CHUNK_S * RATE)
    chunks = [noise(c, n_chunk) for c in range(int(np.ceil(run_h * 3600 / CHUNK_S)))]
    drift = np.concatenate(chunks)[: int(run_h * 3600 * RATE)]     # (n, 3), delta_omega_d = -e
    assert drift.shape == (int(run_h * 3600 * RATE), 3)
    one = drift[:36000]
    assert replay.rms(noise.series["z"][0]) / u.DEG_PER_HOUR == pytest.approx(level, rel=1e-9)
    for j in range(2):
        assert replay.rms(one[:, j]) / u.DEG_PER_HOUR == pytest.approx(level, rel=1e-9)
        assert abs(one[:, j].mean()) < 1e-9 * level * u.DEG_PER_HOUR
        slope = np.polyfit(np.arange(36000), one[:, j], 1)[0]
        assert abs(slope) * 36000 < 1e-9 * level * u.DEG_PER_HOUR
    # mirrored copies: the second copy is the first reversed (without repeating the end sample)
    assert np.array_equal(drift[36000:71998, 0], one[-2:0:-1, 0])
    # z is rate_x shifted by half a record; y is rate_y
    assert np.array_equal(drift[:18000, 2], one[18000:, 0])
    assert abs(np.corrcoef(drift[:, 0], drift[:, 1])[0, 1]) < 0.5      # independent channels
    # Allan figures: the replayed error is the raw error scaled by report.scale
    fit = allan.oadev(-one[:, 0], RATE).fit()
    expected_arw = rawdata.RawModel().arw * rep.scale["rate_x"]
    assert fit.arw == pytest.approx(expected_arw, rel=0.15)
    assert "rate_x" in rep.format() and "mirror" in rep.format()


def test_resampling_and_thermal_regression(tmp_path):
    """A 50-Hz bag replayed at 200 Hz; the thermal term of the model is regressed out."""
    m = rawdata.RawModel(thermal_deg_h_per_k=20.0)
    p = tmp_path / "r50"
    rawbag.write_bag(p, m, 50.0, 0.5, seed=8)
    cfg = {"file": str(p), "axes": {"x": "rate_x"}, "level_deg_h": 0.01, "thermal_regression": True}
    noise = replay_bag.load(cfg, 200.0, duration=1800.0)
    rep = noise.report
    assert rep.resample == (4, 1) and rep.bag_rate_hz == pytest.approx(50.0)
    assert noise.series["x"][0].shape[0] == 4 * 90000
    assert replay.rms(noise.series["x"][0]) / u.DEG_PER_HOUR == pytest.approx(0.01, rel=1e-9)
    assert rep.removed["rate_x"]["cell_temperature_deg_h_per_K"] == pytest.approx(20.0, rel=0.1)
    assert set(rep.axes) == {"x"} and np.all(noise(0, 1000)[:, 1:] == 0)


def test_bag_with_gap_and_imu_topic(tmp_path):
    """Imu raw data with a short gap (filled, reported) through the full loader."""
    store = tsm.get_typestore()
    enc = StampedEncoder(store, tsm.IMU, "imu")
    n = 4000
    k = np.delete(np.arange(n), [1000, 1001, 1002])
    t = 10**18 + (k + 1) * 5_000_000
    vals = np.zeros((len(k), len(enc.fields)))
    w = np.random.default_rng(3).standard_normal(len(k)) * 1e-7
    vals[:, enc.fields.index("angular_velocity.z")] = w
    with BagWriter(tmp_path / "imu") as bw:
        c = bw.add_topic("/imu", tsm.IMU)
        bw.write_block(c, t, enc.encode(t, vals))
    noise = replay_bag.load({"file": str(tmp_path / "imu"), "topic": "/imu", "channel": "z",
                         "axes": ["z"], "level_deg_h": 0.001}, 200.0, duration=10.0)
    rep = noise.report
    assert rep.n_gaps == 1 and rep.n_filled == 3 and rep.n_samples == n
    assert rep.axes == {"z": ("angular_velocity.z", 0.0)}
    assert "3 samples interpolated" in rep.format()


def test_batch_run_with_replay(bag):
    """make_extra_gyro_noise plugs into batch.run; the random error moves the solution."""
    path, _ = bag
    scn = scenario.load(config_path("default.yaml")).with_changes(duration_h=0.2, output_interval_s=60.0)
    cfg = {"file": str(path), "level_deg_h": 0.01}
    noise = replay_bag.make_extra_gyro_noise(cfg, scn.imu_rate, scn.duration)
    r1 = batch.run(scn, extra_gyro_noise=noise)
    r0 = batch.run(scn)
    assert r1.t.shape == r0.t.shape
    assert np.max(np.abs(r1.lat_err_nmi - r0.lat_err_nmi)) > 0
    assert np.isfinite(r1.summary()["hours_per_nmile"])


def test_cli_raw_synth(tmp_path, capsys):
    from space_stable_ins import cli
    out = tmp_path / "cli_raw"
    assert cli.main(["raw", "synth", "--hours", "0.01", "--rate", "100", "--out", str(out), "--seed", "3",
                     "--format", "sqlite3", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "wrote 3600 ComagnetometerSample messages" in text and "deg/h" in text
    assert cli.main(["raw", "synth", "--hours", "0.01", "--out", str(out), "--quiet"]) == 2
    assert "exists already" in capsys.readouterr().err
    assert cli.main(["raw", "synth", "--hours", "0.01", "--out", str(out), "--arw", "-1", "--quiet",
                     "--force"]) == 2
    assert "arw_deg_sqrt_h" in capsys.readouterr().err
    assert cli.main(["raw", "info", str(out)]) == 0
    assert "/comag/raw  space_stable_ins/msg/ComagnetometerSample  3600 messages" in capsys.readouterr().out


def test_fig6_quick(tmp_path, capsys):
    import argparse

    from space_stable_ins.commands import fig6
    parser = argparse.ArgumentParser()
    fig6.add_fig6_arguments(parser)
    args = parser.parse_args(["--quick", "--out", str(tmp_path / "f6"), "--quiet", "--no-reference"])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "Fig. 6a" in text and "Fig. 6b" in text and "1 nmile per" in text
    for name in ("fig5_raw.png", "fig6a.png", "fig6b.png", "fig6_summary.json"):
        assert (tmp_path / "f6" / name).stat().st_size > 1000
