"""Monte Carlo: fast path vs the per-sample path, seeding per run index, Dask LocalCluster = in-process, CLI."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from space_stable_ins import cli
from space_stable_ins.core import batch, batch_mc, noise, scenario
from space_stable_ins.resources import config_path
from space_stable_ins.studies import montecarlo

SSINS = str(Path(sys.executable).parent / "ssins")


def _scn(errors, hours=1.0, **kw):
    raw = {"start": {"latitude_deg": 40.0, "longitude_deg": 116.3, "altitude_m": -100.0}, "duration_h": hours,
           "imu_rate_hz": 200.0, "nav_rate_hz": 10.0, "output_interval_s": 60.0, "errors": errors}
    raw.update(kw)
    return scenario.from_mapping(raw)


def test_fast_path_equals_batch_engine_without_noise():
    scn = scenario.load(config_path("paper_168h.yaml")).with_changes(duration_h=24.0)
    ref = batch.run(scn)
    fast = batch_mc.run_many([scn])[0]
    assert np.max(np.abs(fast.lat_err_nmi - ref.lat_err_nmi)) < 1e-6
    assert np.max(np.abs(fast.lon_err_nmi - ref.lon_err_nmi)) < 1e-6


def _step_noise(white, scale, knots, M):
    R, steps = white.shape[0], M.shape[0]
    return batch_mc.step_noise(white, scale, knots, M.indptr, M.indices, M.data, np.empty((R, steps, 6)))


def test_step_sums_have_the_per_sample_statistics():
    """Drawn navigation-step sums vs sums of the per-sample path's 200-Hz draws: same mean and variance."""
    scn = _scn({"gyro": {"arw_deg_sqrt_h": 1e-3}, "accel": {"vrw_ug_sqrt_hz": 10.0}})
    st = noise.NoiseStream(scn.errors, scn.imu_rate, scn.seed)
    m = scn.samples_per_nav
    M = st._interp_matrix(m)
    per_sample = np.concatenate([st.white_sums(c, m) * st.white for c in range(4)])
    scale = (np.sqrt(m) * st.white)[None]
    fast = np.concatenate([_step_noise(batch_mc.white_step_normals(scn.seed, c, np.empty((1, 6000, 6), np.float32)),
                                       scale, np.empty((1, 0, 6)), M)[0] for c in range(4)])
    n = len(fast)
    for ch in range(6):
        sd = st.white[ch] * np.sqrt(m)
        for x in (per_sample[:, ch], fast[:, ch]):
            assert abs(np.mean(x)) < 4 * sd / np.sqrt(n)
            assert np.var(x) / sd ** 2 == pytest.approx(1.0, abs=4 * np.sqrt(2.0 / n))


def test_step_noise_sums_the_slow_knots_as_the_per_sample_interpolation():
    """The fused kernel's slow part equals the sparse interpolation matrix applied to the knots."""
    scn = _scn({"gyro": {"bias_instability_deg_h": 1e-3}}, nav_rate_hz=0.4)    # 2.5-s steps span 3-4 knots
    st = noise.NoiseStream(scn.errors, scn.imu_rate, scn.seed)
    M = st._interp_matrix(scn.samples_per_nav)
    rng = np.random.default_rng(1)
    knots = rng.standard_normal((2, M.shape[1], 6))
    white = rng.standard_normal((2, M.shape[0], 6)).astype(np.float32)
    scale = rng.uniform(0.5, 2.0, (2, 6))
    got = _step_noise(white, scale, knots, M)
    for j in range(2):
        assert np.allclose(got[j], white[j] * scale[j] + M @ knots[j], rtol=1e-13, atol=1e-13)


def test_fast_and_per_sample_paths_give_the_same_error_statistics():
    """40 one-hour runs of white noise through each path: the spread of the position errors agrees."""
    base = _scn({"gyro": {"arw_deg_sqrt_h": 0.05}, "accel": {"vrw_ug_sqrt_hz": 200.0}}, hours=1.0,
                output_interval_s=600.0)
    runs = [base.with_changes(seed=100 + i) for i in range(40)]
    slow = np.array([[r.lat_err_nmi[-1], r.lon_err_nmi[-1]] for r in map(batch.run, runs)])
    fast = np.array([[r.lat_err_nmi[-1], r.lon_err_nmi[-1]] for r in batch_mc.run_many(runs)])
    assert not np.allclose(slow, fast)                       # different draws ...
    ratio = fast.std(0, ddof=1) / slow.std(0, ddof=1)
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio     # ... same distribution (F-test at ~1 %, 39 dof)


def test_runs_are_reproducible_per_index_and_draws_differ():
    scn = scenario.load(config_path("full_random.yaml")).with_changes(duration_h=0.5)
    _t, lat, lon = montecarlo.run_block(scn.raw, [1, 2, 3])
    _, lat3, lon3 = montecarlo.run_block(scn.raw, [3])
    assert np.array_equal(lat[2], lat3[0]) and np.array_equal(lon[2], lon3[0])
    assert not np.allclose(lat[0], lat[1])
    a = montecarlo.draw_errors(scn.raw["errors"], 7, 0, "sign")
    assert np.allclose(np.abs(a["gyro"]["bias_deg_h"]), 1e-4)
    assert montecarlo.draw_errors(scn.raw["errors"], 7, 0, "fixed") == scn.raw["errors"]


def test_dask_localcluster_equals_inprocess():
    scn = scenario.load(config_path("full_random.yaml")).with_changes(duration_h=0.5)
    a, (_, lat_a, lon_a) = montecarlo.run_montecarlo(scn, 5, executor="inprocess")
    b, (_, lat_b, lon_b) = montecarlo.run_montecarlo(scn, 5, executor="dask", n_workers=2)
    assert "LocalCluster (2 workers)" in b["executor"] and a["executor"] == "in-process"
    assert np.array_equal(lat_a, lat_b) and np.array_equal(lon_a, lon_b)
    assert a["stats"] == b["stats"]


def test_statistics():
    rng = np.random.default_rng(1)
    lat, lon = rng.normal(0, 1, (4000, 3)), rng.normal(0, 1, (4000, 3))
    s = montecarlo.statistics(lat, lon)
    assert np.allclose(s["cep"], np.sqrt(2 * np.log(2)), rtol=0.03)           # Rayleigh median
    assert np.allclose(s["radial_p95"], np.sqrt(-2 * np.log(0.05)), rtol=0.03)
    assert np.allclose(s["radial_rms"], np.sqrt(2), rtol=0.03)


def test_cli_montecarlo(tmp_path, capsys):
    out = tmp_path / "mc.json"
    rc = cli.main(["montecarlo", "--scenario", str(config_path("full_random.yaml")), "--runs", "4", "--hours", "0.5",
                   "--covariance", "--json", str(out), "--out", str(tmp_path)])
    stdout = capsys.readouterr().out
    assert rc == 0, stdout
    doc = json.loads(out.read_text())
    assert doc["kind"] == "montecarlo" and doc["runs"] == 4 and doc["executor"] == "in-process"
    assert len(doc["stats"]["radial_p95"]) == len(doc["t_s"]) == 30
    assert "covariance" in doc and Path(doc["plots"][0]).stat().st_size > 10000
    ag = doc["covariance"]["agreement"]                        # the verdict, with its false-alarm bound
    assert ag["alpha"] == 0.01 and ag["epochs"] == 4 and ag["verdict"] in stdout
    assert doc["errors"]["gyro"]["arw_deg_sqrt_h"] == 1e-5      # the input error model, for the report
    assert "agree_within_3se" not in doc["covariance"]
    for bad in (["--runs", "0"], ["--runs", "2", "--hours", "-1"]):
        rc = cli.main(["montecarlo", "--scenario", str(config_path("full_random.yaml")), *bad])
        err = capsys.readouterr().err
        assert rc == 2 and "error:" in err and "Traceback" not in err, (bad, err)


def test_cli_montecarlo_unreachable_scheduler():
    proc = subprocess.run([SSINS, "montecarlo", "--scenario", str(config_path("full_random.yaml")), "--runs", "2",
                           "--hours", "0.1", "--scheduler", "tcp://127.0.0.1:9"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "scheduler" in proc.stderr, proc.stderr
