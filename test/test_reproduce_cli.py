"""``ssins reproduce`` and ``ssins run`` through the real command line."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from space_stable_ins import reproduce

SSINS = str(Path(sys.executable).parent / "ssins")


def test_infer_latitude_from_table2():
    assert reproduce.infer_latitude() == pytest.approx(40.3, abs=0.5)


def test_table2_json_and_plots(tmp_path):
    out = tmp_path / "t2.json"
    proc = subprocess.run([SSINS, "reproduce", "table2", "--hours", "30", "--nav-rate", "1", "--json", str(out),
                           "--plots", str(tmp_path / "fig")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "eps_x" in proc.stdout and "paper" in proc.stdout
    data = json.loads(out.read_text())
    assert set(data["cases"]) == {"eps_x", "eps_y", "eps_z", "alpha_xz", "alpha_yz", "dS_z",
                                  "acc_x", "acc_y", "acc_z"}
    assert data["latitude_deg"] == 40.0 and "east" in data["lon_convention"]
    c = data["cases"]["eps_y"]
    assert c["paper"] == {"lat_nmi": 1.01, "lon_nmi": 0.65}
    assert c["simulation"]["lat_nmi"] == pytest.approx(c["analytic"]["lat_nmi"], rel=0.02)
    assert data["cases"]["acc_x"]["paper"] is None
    assert (tmp_path / "fig" / "fig3.png").stat().st_size > 10000


def test_table1_check_finds_the_laws():
    _, results = reproduce.run_table2(hours=72.0, nav_rate=1.0)     # the laws hold at 1 Hz as at 10 Hz
    for row in reproduce.table1_check(results):
        for axis in ("lat", "lon"):
            if row[f"{axis}_ratio"] is not None:
                assert row[f"{axis}_ratio"] == pytest.approx(1.0, abs=0.02), row


def test_run_bad_scenario_gives_clear_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("duration_h: -3\n")
    proc = subprocess.run([SSINS, "run", str(bad)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "duration_h" in proc.stderr and "Traceback" not in proc.stderr
    proc = subprocess.run([SSINS, "run", str(tmp_path / "missing.yaml")], capture_output=True, text=True)
    assert proc.returncode == 2 and "cannot read scenario file" in proc.stderr
