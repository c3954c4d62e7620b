"""``ssins study bandwidth`` on a short window: JSON rows, the 10-Hz vs 100-Hz contrast, plots, bad options."""

import json

import pytest

from space_stable_ins import cli
from space_stable_ins.studies import bandwidth


def test_study_bandwidth_json_and_plots(tmp_path, capsys):
    out = tmp_path / "bw.json"
    rc = cli.main(["study", "bandwidth", "--bandwidths", "10,100", "--modes", "rate", "--method", "window",
                   "--window-s", "150", "--hours", "1", "--json", str(out), "--plots", str(tmp_path / "plots")])
    assert rc == 0
    text = capsys.readouterr().out
    assert "loop designed for the 100-Hz sensor" in text and "caged comagnetometer" in text
    data = json.loads(out.read_text())
    rows = {r["bandwidth_hz"]: r for r in data["rows"]}
    assert set(rows) == {10.0, 100.0}
    for r in rows.values():
        assert set(bandwidth.ROW_KEYS) <= set(r)
        assert r["mode"] == "rate" and r["status"] == "ok"
        assert r["phase_margin_deg"] >= 44.9 and r["gain_margin_db"] >= 9.9
        assert r["max_radial_nmi_168h"] is None                  # only 1 h asked for
    # the 100-Hz sensor carries a loop ten times faster and isolates the sea state far better
    assert rows[100.0]["crossover_hz"] > 5 * rows[10.0]["crossover_hz"]
    assert rows[100.0]["isolation_rms_arcsec"] < 0.05 * rows[10.0]["isolation_rms_arcsec"]
    ref = {r["bandwidth_hz"]: r for r in data["reference_loop"]["rows"]}
    assert ref[100.0]["stable"] and not ref[10.0]["stable"]
    sat = data["saturation"]
    assert sat["peak_hull_rate_deg_s"] > 5.0 and sat["caged_rate_saturated_fraction"] > 0.1
    assert sat["caged_rate_attitude_error_deg"] > 0.01
    for name in ("bode.png", "isolation.png", "error_growth.png"):
        assert (tmp_path / "plots" / name).stat().st_size > 10_000


def test_full_method_runs_the_servo_for_the_whole_duration(tmp_path):
    from space_stable_ins.core import scenario
    from space_stable_ins.resources import config_path
    scn = scenario.load(config_path("platform_sea_state.yaml"))
    row, cfg = bandwidth.run_row(scn, "angle", 100.0, bandwidth.StudyOptions(hours=0.05, full=True))
    assert row.status == "ok" and cfg.sensor.mode == "angle"
    t, _, _ = row.series["knowledge"]
    assert t[-1] == pytest.approx(0.05 * 3600 - 29.95)           # mean step-end time of the last 60-s average
    nav_t, _ = row.series["nav"]
    assert nav_t[-1] == pytest.approx(0.05 * 3600) and row.isolation_rms_arcsec > 0


@pytest.mark.parametrize("argv, needle", [
    (["--modes", "spin"], "--modes"),
    (["--bandwidths", "10,-3"], "--bandwidths"),
    (["--window-s", "0"], "--window-s"),
])
def test_bad_options_are_one_line_errors(argv, needle, capsys):
    assert cli.main(["study", "bandwidth"] + argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
