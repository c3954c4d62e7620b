"""``ssins compare``: rows, scenario diff, differences on the common span at the coarser interval, JSON,
PNGs, errors; a graph bag against the batch bag of the same scenario agrees within the graph-vs-batch
tolerance (test_graph.py TOLERANCE_NMI)."""

import io
import json

import numpy as np
import pytest
import yaml

from space_stable_ins import cli
from space_stable_ins import compare as cmp
from space_stable_ins.bags import batchbag, runbag
from space_stable_ins.bags import rawdata as rawbag
from space_stable_ins.core import batch, scenario, units

TOLERANCE_NMI = 1e-6          # graph vs batch, as test_graph.py

BASE = {
    "name": "cmp",
    "start": {"latitude_deg": 40.0, "longitude_deg": 116.3, "altitude_m": -100.0},
    "duration_h": 2.0, "imu_rate_hz": 100.0, "nav_rate_hz": 10.0, "output_interval_s": 60.0, "seed": 1,
    "damping": {"vertical": True, "horizontal": False},
    "errors": {"gyro": {"bias_deg_h": [0.01, 0.01, 0.01]}, "accel": {"bias_ug": [20.0, 20.0, 20.0]}},
}


def _batch_bag(tmp_path, name, **changes):
    scn = scenario.from_mapping(dict(BASE, **changes))
    res = batch.run(scn)
    batchbag.write_batch_bag(tmp_path / name, res)
    return tmp_path / name, res


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """Two batch bags, read (never written) by the tests that share them."""
    d = tmp_path_factory.mktemp("two_runs")
    a, ra = _batch_bag(d, "undamped.mcap")
    b, rb = _batch_bag(d, "damped.mcap", duration_h=1.5, output_interval_s=20.0,
                       damping={"vertical": True, "horizontal": True})
    return (a, ra), (b, rb)


def test_rows_scenario_diff_and_difference_on_the_common_span(two_runs, tmp_path, capsys):
    (a, ra), (b, rb) = two_runs
    js = tmp_path / "c.json"
    rc = cli.main(["compare", str(a), str(b), "--json", str(js), "--out", str(tmp_path / "png")])
    out = capsys.readouterr().out
    assert rc == 0, out
    data = json.loads(js.read_text())
    assert data["kind"] == "compare" and [r["run"] for r in data["rows"]] == ["undamped", "damped"]
    row_a, row_b = data["rows"]
    assert row_a["engine"] == row_b["engine"] == "batch"
    assert row_a["duration_h"] == pytest.approx(2.0) and row_b["duration_h"] == pytest.approx(1.5)
    assert (row_a["interval_s"], row_b["interval_s"]) == (60.0, 20.0)
    s = ra.summary()
    for key, ref in (("max_lat_nmi", "max_lat_nmi"), ("max_east_nmi", "max_lon_nmi"),
                     ("max_radial_nmi", "max_radial_nmi"), ("hours_per_nmile", "hours_per_nmile")):
        assert row_a[key] == pytest.approx(s[ref], rel=1e-12), key
    assert row_a["rms_radial_nmi"] == pytest.approx(np.sqrt(np.mean(ra.lat_err_nmi ** 2 + ra.lon_err_nmi ** 2)))
    assert row_a["max_diff_vs_ref_nmi"] is None
    # scenario diff: exactly the keys that differ
    diff = {d["key"]: d["values"] for d in data["scenario_diff"]}
    assert set(diff) == {"duration_h", "output_interval_s", "damping.horizontal"}
    assert diff["damping.horizontal"] == {"undamped": False, "damped": True}
    # difference: 0 .. 1.5 h at the coarser 60-s interval, on both runs' common stamps
    (pair,) = data["max_difference"]["pairs"]
    assert pair["n"] == 90 and pair["interval_s"] == 60.0 and not pair["interpolated"]
    assert pair["common_span_h"] == pytest.approx(1.5)
    k = np.arange(90)
    d_lat = rb.lat_err_nmi[3 * k + 2] - ra.lat_err_nmi[k]
    d_lon = rb.lon_err_nmi[3 * k + 2] - ra.lon_err_nmi[k]
    assert pair["max_radial_nmi"] == pytest.approx(np.max(np.hypot(d_lat, d_lon)), rel=1e-12)
    assert pair["max_radial_nmi"] > 1e-4                                # damping changes the run
    assert data["max_difference"]["between"] == ["undamped", "damped"]
    assert row_b["max_diff_vs_ref_nmi"] == pair["max_radial_nmi"]
    # PNGs and the printed table
    assert len(data["plots"]) == 2
    for p in data["plots"]:
        with open(p, "rb") as png:
            assert png.read(8) == b"\x89PNG\r\n\x1a\n"
    for needle in ("undamped", "damped", "1 nmile per", "damping.horizontal: undamped False | damped True",
                   "1.5 h in common, 90 points every 60 s"):
        assert needle in out, needle


def test_stamps_that_do_not_coincide_are_interpolated(tmp_path):
    a, _ = _batch_bag(tmp_path, "a", duration_h=0.5, output_interval_s=60.0)
    b, _rb = _batch_bag(tmp_path, "b", duration_h=0.5, output_interval_s=7.0)
    c = cmp.compare([a, b])
    (d,) = c.diffs
    assert d["interval_s"] == 60.0 and d["interpolated"]
    assert d["n"] == 29 and d["common_end_h"] == pytest.approx(257 * 7 / 3600)     # 7-s run ends at 1799 s
    # same scenario but the interval: the difference is the interpolation error only
    assert d["max_radial_nmi"] < 1e-4
    assert [x["key"] for x in c.scenario_diff] == ["output_interval_s"]


def test_bag_without_the_run_topics_is_one_clear_line(tmp_path, two_runs, capsys):
    (a, _), _ = two_runs
    raw = tmp_path / "raw"
    rawbag.write_bag(raw, None, 100.0, 0.001, seed=1)
    rc = cli.main(["compare", str(a), str(raw), "--no-plots"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "not a run bag: it has no /ssins/error/position" in err and "/comag/raw" in err
    rc = cli.main(["compare", str(a), str(tmp_path / "missing")])
    err = capsys.readouterr().err
    assert rc == 2 and "does not exist" in err
    rc = cli.main(["compare", str(a)])
    assert rc == 2 and "at least two runs" in capsys.readouterr().err


def test_fail_above(two_runs, capsys):
    (a, _), (b, _) = two_runs
    assert cli.main(["compare", str(a), str(b), "--no-plots", "--fail-above", "1e-9"]) == 1
    assert "FAILED" in capsys.readouterr().out
    assert cli.main(["compare", str(a), str(b), "--no-plots", "--fail-above", "1"]) == 0


GRAPH_SCENARIO = {
    "name": "graph_vs_batch_bag",
    "start": {"latitude_deg": 40.0, "longitude_deg": 116.3, "altitude_m": -100.0},
    "motion": {"speed_mps": 5.0, "course_deg": 30.0, "roll_amp_deg": 2.0, "pitch_amp_deg": 1.0,
               "yaw_amp_deg": 0.5, "wave_period_s": 8.0},
    "duration_h": 0.01, "imu_rate_hz": 100.0, "nav_rate_hz": 10.0, "output_interval_s": 1.0, "seed": 7,
    "errors": {"gyro": {"bias_deg_h": [0.01, -0.02, 0.01], "scale_factor_ppm": [1.0, 1.0, 1.0],
                        "misalignment_arcsec": {"xz": 2.0, "yz": 2.0}, "arw_deg_sqrt_h": 0.0001},
               "accel": {"bias_ug": [300.0, -200.0, 100.0], "vrw_ug_sqrt_hz": 5.0}},
}


def test_graph_bag_against_the_batch_bag_of_the_same_scenario(tmp_path, ros_env, ros_domain, capsys):
    from space_stable_ins.graph.runner import GraphOptions, run_graph
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(GRAPH_SCENARIO, sort_keys=False))
    out = io.StringIO()
    res = run_graph(GraphOptions(scenario_file=str(path), record=str(tmp_path / "graph.mcap"),
                                 domain_id=ros_domain, stall_timeout=30.0), out=out)
    assert res.ok, f"{res.failure}\n{out.getvalue()}"
    assert cli.main(["run", str(path), "--out", str(tmp_path), "--record", str(tmp_path / "batch.mcap")]) == 0
    capsys.readouterr()
    js = tmp_path / "c.json"
    rc = cli.main(["compare", str(tmp_path / "batch.mcap"), str(tmp_path / "graph.mcap"), "--json", str(js),
                   "--out", str(tmp_path), "--fail-above", str(TOLERANCE_NMI)])
    text = capsys.readouterr().out
    assert rc == 0, text
    data = json.loads(js.read_text())
    assert [r["engine"] for r in data["rows"]] == ["batch", "graph"]
    assert [r["interval_s"] for r in data["rows"]] == [1.0, pytest.approx(0.1)]
    assert data["scenario_diff"] == []                  # the same scenario stored in both
    (pair,) = data["max_difference"]["pairs"]
    assert pair["n"] == 36 and pair["interval_s"] == 1.0 and not pair["interpolated"]
    print(f"graph vs batch bag: {pair['max_radial_nmi']:.3g} nmile")
    assert pair["max_radial_nmi"] < TOLERANCE_NMI
    assert data["rows"][0]["max_radial_nmi"] > 100 * TOLERANCE_NMI       # the agreement means something
    # the other result topics agree too, at the batch stamps: fixes, velocity, Eq. (8) attitude, truth
    g_runs = {}
    for which in ("batch", "graph"):
        bag = tmp_path / f"{which}.mcap"
        g_runs[which] = {}
        for topic in (runbag.TOPIC_NAV_VELOCITY, runbag.TOPIC_NAV_ATTITUDE, runbag.TOPIC_TRUTH_ATTITUDE,
                      runbag.TOPIC_TRUTH_VELOCITY):
            g_runs[which][topic] = runbag.vector3_series(bag, topic)
    # measured: velocity 1.2e-7 m/s (the graph's servo residual), attitude 5e-12 rad, truth 0
    for topic, tol in ((runbag.TOPIC_NAV_VELOCITY, 1e-6), (runbag.TOPIC_TRUTH_VELOCITY, 1e-12),
                       (runbag.TOPIC_NAV_ATTITUDE, 1e-10), (runbag.TOPIC_TRUTH_ATTITUDE, 1e-12)):
        tb, vb = g_runs["batch"][topic]
        tg, vg = g_runs["graph"][topic]
        idx = np.searchsorted(tg, tb - 1e-7)
        np.testing.assert_allclose(tg[idx], tb, rtol=0, atol=1e-9)
        d = np.max(np.abs(vg[idx] - vb))
        print(f"{topic}: graph vs batch {d:.3g}")
        assert d < tol, topic
    assert np.max(np.abs(g_runs["batch"][runbag.TOPIC_NAV_ATTITUDE][1] -
                         g_runs["batch"][runbag.TOPIC_TRUTH_ATTITUDE][1])) > 1e-7
    assert units.HOUR * data["rows"][1]["duration_h"] == pytest.approx(36.0)


def test_json_is_strict():
    data = cmp.jsonable({"a": float("inf"), "b": [np.float64(1.5), np.nan], "c": np.arange(2)})
    assert data == {"a": None, "b": [1.5, None], "c": [0, 1]}
    json.dumps(data, allow_nan=False)
