"""Error attribution: the parts add up to the full run."""

import json
from pathlib import Path

import numpy as np
import pytest

from space_stable_ins import cli
from space_stable_ins.core import scenario
from space_stable_ins.resources import config_path
from space_stable_ins.studies import attribution


def test_paper_budget_parts_add_up():
    scn = scenario.load(config_path("paper_168h.yaml")).with_changes(duration_h=24.0, nav_rate_hz=1.0)
    res, _t, parts, full, residual = attribution.attribute(scn)
    assert {"eps_x", "eps_y", "eps_z", "alpha_xz", "alpha_yz", "dS_z", "acc_x", "acc_y", "acc_z"} <= set(parts)
    assert res["residual_relative"] < 1e-3
    assert res["sum_of_shares"] == pytest.approx(1.0, abs=1e-9)
    assert np.allclose(sum(parts.values()) + residual, full)
    eq, *_ = attribution.attribute(scn, method="eq14")
    assert eq["residual_relative"] < 0.05          # Eq. 14 leaves out Schuler terms and couplings


def test_random_sources_are_attributed_with_the_same_realisation():
    scn = scenario.load(config_path("full_random.yaml")).with_changes(duration_h=2.0, nav_rate_hz=2.0)
    res, _t, parts, _full, _residual = attribution.attribute(scn)
    assert {"gyro_arw", "gyro_bias_instability", "gyro_rrw", "accel_vrw", "acc_mis_xy"} <= set(parts)
    assert res["residual_relative"] < 1e-3


def test_cli_attribute(tmp_path, capsys):
    out = tmp_path / "a.json"
    rc = cli.main(["attribute", str(config_path("paper_168h.yaml")), "--hours", "2", "--json", str(out),
                   "--out", str(tmp_path)])
    text = capsys.readouterr()
    assert rc == 0, text.err
    doc = json.loads(out.read_text())
    assert doc["kind"] == "attribution" and doc["rows"][-1]["source"] == "residual"
    assert all(Path(p).stat().st_size > 10000 for p in doc["plots"])
    assert "which term eats the budget" in text.out
    assert cli.main(["attribute", str(tmp_path / "nope.yaml")]) == 2
    assert "no such scenario file or bag" in capsys.readouterr().err


def test_attribute_a_recorded_run(tmp_path, capsys):
    """A run's bag (here a batch bag of ssins run --record): its scenario and recorded error are used."""
    bag = tmp_path / "run"
    assert cli.main(["run", str(config_path("paper_168h.yaml")), "--hours", "1", "--out", str(tmp_path),
                     "--record", str(bag)]) == 0, capsys.readouterr().err
    out = tmp_path / "a.json"
    assert cli.main(["attribute", str(bag), "--json", str(out), "--out", str(tmp_path)]) == 0, \
        capsys.readouterr().err
    doc = json.loads(out.read_text())
    assert doc["full_from"] == "recorded run" and doc["residual_relative"] < 1e-3
    assert doc["hours"] == pytest.approx(1.0)
