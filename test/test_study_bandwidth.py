"""``ssins study bandwidth`` on a short window: JSON rows, the 10-Hz vs 100-Hz contrast, plots, bad options."""

import json
from pathlib import Path

import pytest

from space_stable_ins import cli
from space_stable_ins.studies import bandwidth


def test_study_bandwidth_json_and_plots(tmp_path, capsys):
    out = tmp_path / "bw.json"
    rc = cli.main(["study", "bandwidth", "--bandwidths", "10,100", "--modes", "rate", "--window-s", "150",
                   "--hours", "1", "--json", str(out), "--plots", str(tmp_path / "plots")])
    assert rc == 0
    text = capsys.readouterr().out
    assert "estimated" in text.splitlines()[0] and "method window" in text.splitlines()[0]     # the default
    assert "loop designed for the 100-Hz sensor" in text and "caged comagnetometer" in text
    assert "zero-order hold + 1 sample(s) of computation delay" in text
    data = json.loads(out.read_text())
    assert data["kind"] == "bandwidth" and data["method"] == "window" and data["computation_delay_samples"] == 1
    rows = {r["bandwidth_hz"]: r for r in data["rows"]}
    assert set(rows) == {10.0, 100.0}
    for r in rows.values():
        assert set(bandwidth.ROW_KEYS) <= set(r)
        assert r["mode"] == "rate" and r["status"] == "ok"
        # designed to the targets with the real delays: rate mode is conditionally stable, both gain margins
        assert r["phase_margin_deg"] >= 44.95 and r["gain_margin_db"] >= 10.0 and r["lower_gain_margin_db"] <= -10.0
        assert r["delay_margin_ms"] == pytest.approx(r["phase_margin_deg"] / (0.36 * r["crossover_hz"]), rel=0.05)
        assert r["max_radial_nmi_168h"] is None                  # only 1 h asked for
    # the 100-Hz sensor carries a loop six times faster and isolates the sea state far better
    assert rows[100.0]["crossover_hz"] > 5 * rows[10.0]["crossover_hz"]
    assert rows[100.0]["isolation_rms_arcsec"] < 0.05 * rows[10.0]["isolation_rms_arcsec"]
    ref = {r["bandwidth_hz"]: r for r in data["reference_loop"]["rows"]}
    assert ref[100.0]["stable"] and not ref[10.0]["stable"]
    sat = data["saturation"]
    assert sat["peak_hull_rate_deg_s"] > 5.0 and sat["caged_rate_saturated_fraction"] > 0.1
    assert sat["caged_rate_attitude_error_deg"] > 0.01
    for name in ("bode.png", "isolation.png", "error_growth.png"):
        assert (tmp_path / "plots" / name).stat().st_size > 10_000
    assert data["plots"] == [str(Path("plots") / n) for n in ("bode.png", "isolation.png", "error_growth.png")]


def test_computation_delay_slows_the_loop():
    """More computation delay, less phase at the same loop frequency: the designed loop is slower."""
    from space_stable_ins.core import scenario
    from space_stable_ins.resources import config_path
    scn = scenario.load(config_path("platform_sea_state.yaml"))
    loops = [bandwidth.design_row(scn, "rate", 100.0, bandwidth.StudyOptions(computation_delay_samples=d)).servo.loop_hz
             for d in (0, 1, 3)]
    assert loops[0] > loops[1] > loops[2]
    with pytest.raises(ValueError, match="computation delay"):
        bandwidth.StudyOptions(computation_delay_samples=-1).check()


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
    (["--window-s", "60", "--hours", "0.5"], "--window-s 60 leaves too few knowledge samples"),   # was an IndexError
    (["--computation-delay", "-1"], "--computation-delay"),
    (["--workers", "0"], "--workers"),
])
def test_bad_options_are_one_line_errors(argv, needle, capsys):
    assert cli.main(["study", "bandwidth", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
