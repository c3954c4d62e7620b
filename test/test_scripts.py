"""The end-to-end example workflows in scripts/, each in its short form (``--quick``), as CI runs them."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts"


def run_script(name, out, ros_domain, timeout=300):
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env.pop("ROS_DOMAIN_ID", None)          # a workflow's `ssins graph` leases a free domain of its own
    env["MPLBACKEND"] = "Agg"
    proc = subprocess.run(["bash", str(SCRIPTS / name), "--quick", str(out)], cwd=out.parent, env=env,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout
    return proc.stdout


def test_every_script_is_strict_bash_with_localhost_discovery():
    scripts = sorted(SCRIPTS.glob("*.sh"))
    assert {p.name for p in scripts} >= {"compare_damping.sh", "foreign_imu_replay.sh", "lab_csv_replay.sh"}
    for p in scripts:
        text = p.read_text()
        assert text.startswith("#!/usr/bin/env bash\n") and "set -euo pipefail" in text, p
        assert "export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" in text and "--quick" in text, p
        assert "ROS_DOMAIN_ID=" not in text and "--domain-id" not in text, p     # ssins graph picks a free one
        assert os.access(p, os.X_OK), p


def test_compare_damping(tmp_path, ros_domain):
    out = tmp_path / "damping"
    text = run_script("compare_damping.sh", out, ros_domain)
    data = json.loads((out / "compare.json").read_text())
    assert [r["run"] for r in data["rows"]] == ["undamped", "damped"]
    assert all(r["duration_h"] == pytest.approx(6.0) for r in data["rows"])
    diff = {d["key"]: d["values"] for d in data["scenario_diff"]}
    assert diff["damping.horizontal"] == {"undamped": False, "damped": True} and set(diff) == {
        "name", "damping.horizontal"}
    assert data["max_difference"]["max_radial_nmi"] > 1e-4            # damping changes the run
    assert all(Path(p).is_file() for p in data["plots"]) and len(data["plots"]) == 2
    assert "1 nmile per" in text


def test_foreign_imu_replay(tmp_path, ros_domain):
    out = tmp_path / "foreign"
    text = run_script("foreign_imu_replay.sh", out, ros_domain)
    assert "72000 sensor_msgs/Imu messages on /xsens/imu" in text
    assert "angle random walk" in text and (out / "allan_x.png").is_file()
    data = json.loads((out / "compare.json").read_text())
    assert [r["run"] for r in data["rows"]] == ["plain", "replay"]
    keys = {d["key"] for d in data["scenario_diff"]}
    assert {"replay.file", "replay.topic", "replay.level_deg_h"} <= keys
    assert data["max_difference"]["max_radial_nmi"] > 1e-6            # the replayed error is in the run


def test_lab_csv_replay(tmp_path, ros_domain):
    out = tmp_path / "lab"
    text = run_script("lab_csv_replay.sh", out, ros_domain, timeout=600)     # 5 min measured at load 10
    assert "lab_log.csv: 71996 rows" in text and "wrote 72000 ComagnetometerSample messages" in text
    assert "1 value interpolated (rate_x 1)" in text and "4 samples interpolated" in text
    assert "scale 0.002 V/(deg/h), offset 0.25 V" in text
    assert "angle random walk" in text and (out / "allan_x.png").is_file()
    data = json.loads((out / "compare.json").read_text())
    assert [r["run"] for r in data["rows"]] == ["plain", "replay"]
    assert {"replay.file", "replay.level_deg_h"} <= {d["key"] for d in data["scenario_diff"]}
    assert data["max_difference"]["max_radial_nmi"] > 1e-6            # the replayed error is in the run
