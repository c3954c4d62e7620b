"""Requirement allocation (ssins budget) and the comagnetometer physics (Eq. 3/4)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from space_stable_ins import cli
from space_stable_ins.core import units
from space_stable_ins.studies import budget, physics, terms

SSINS = str(Path(sys.executable).parent / "ssins")


@pytest.fixture(scope="module")
def week():
    return budget.run_budget(1.0, 7.0, 40.0, check=False)


def test_single_term_limits_follow_table2(week):
    lim = week["single_term_limits"]
    # Eq. (14) at 40 deg: 0.0001 deg/h eps_y -> 1.005 nmile, 2" alpha_xz -> 1.41, 1 ppm dS_z -> 0.117
    assert lim["eps_y"] == pytest.approx(1e-4 / 1.005, rel=0.01)
    assert lim["alpha_xz"] == pytest.approx(2.0 / 1.413, rel=0.01)
    assert lim["dS_z"] == pytest.approx(1.0 / 0.1165, rel=0.01)
    rows = {r["term"]: r for r in week["rows"]}
    assert not rows["alpha_xz"]["paper_holds_alone"] and rows["dS_z"]["paper_holds_alone"]
    assert set(terms.PAPER_SET) <= set(lim)


def test_allocations_and_paper_set(week):
    a = week["allocation"]
    assert a["worst_case"]["max_radial_nmi_over_signs"] <= 1.0 + 1e-9      # guaranteed
    assert a["rss"]["max_radial_nmi_over_signs"] > 1.0 > a["rss"]["min_radial_nmi_over_signs"]
    lo, hi = week["paper_set"]["max_radial_nmi_range"]
    assert lo < week["paper_set"]["all_positive_nmi_eq14"] <= hi
    assert 3.5 < hi < 3.8 and 0.5 < lo < 1.5


def test_limits_checked_by_simulation():
    res = budget.run_budget(1.0, 1.0, 40.0, check=True, nav_rate=1.0)
    for r in res["rows"]:
        if r["term"] in terms.GYRO_TERMS:
            assert r["sim_max_radial_at_limit_nmi"] == pytest.approx(1.0, rel=0.01), r
        # one simulation gives the simulated limit exactly (the engine is linear in the term)
        assert budget.simulate_max_radial({r["term"]: r["limit_simulated"]}, 24.0, 40.0, 1.0) == \
            pytest.approx(1.0, rel=1e-3)
    lo, hi = res["paper_set"]["max_radial_nmi_range_simulated"]
    assert lo == pytest.approx(res["paper_set"]["max_radial_nmi_range"][0], rel=0.05)
    assert hi == pytest.approx(res["paper_set"]["max_radial_nmi_range"][1], rel=0.05)


def test_cli_budget_json_sweep_and_physics(tmp_path, capsys):
    out = tmp_path / "b.json"
    rc = cli.main(["budget", "--target-nmi", "1", "--days", "7", "--lat", "20:60:40", "--no-check", "--physics",
                   "--json", str(out), "--out", str(tmp_path)])
    assert rc == 0, capsys.readouterr().err
    doc = json.loads(out.read_text())
    assert doc["kind"] == "budget"
    assert set(doc["single_term_limits"]) >= {"eps_x", "eps_y", "eps_z", "alpha_xz", "alpha_yz", "dS_z",
                                              "acc_x", "acc_y", "acc_z"}
    lo, hi = doc["paper_set"]["max_radial_nmi_range"]
    assert 0 < lo < hi
    assert [b["latitude_deg"] for b in doc["by_latitude"]] == [20.0, 60.0]
    assert Path(doc["plots"][0]).stat().st_size > 10000
    phys = json.loads((tmp_path / "b_physics.json").read_text())
    assert phys["kind"] == "physics" and {r["parameter"] for r in phys["rows"]} == {"dB_z", "L_x", "L_y",
                                                                                     "pump_power"}
    # the console script in a fresh process: nothing else on stderr (a warning at import would be a line)
    proc = subprocess.run([SSINS, "budget", "--no-check", "--out", str(tmp_path), "--lat", "95"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1
    assert "--lat" in proc.stderr


def test_latitude_arguments():
    from space_stable_ins.cli import CommandError
    from space_stable_ins.commands.budget import parse_latitudes
    assert parse_latitudes("0:80:40") == [0.0, 40.0, 80.0] and parse_latitudes("20,40") == [20.0, 40.0]
    for bad in ("abc", "95", "0:80:0", "nan", ""):
        with pytest.raises(CommandError):
            parse_latitudes(bad)


def test_eq3_and_eq4_agree_and_have_the_right_limits():
    p = physics.CellParams()
    assert physics.eq3_matches_eq4(p) < 1e-9
    c = physics.eq4(p, dB_z=0.0, L_x=1e-15, L_y=0.0, L_z=0.0)
    assert c["alpha_xy"] == 0.0 and c["alpha_yx"] == 0.0
    assert c["eps_x"] / c["S_x"] == pytest.approx(-p.gamma * 1e-15, rel=1e-12)      # bias = gamma * light shift
    assert c["S_x"] == pytest.approx(p.gamma_e * p.P_z / (p.gamma * p.R_tot), rel=1e-12)   # Eq. 1 limit
    assert p.gamma == pytest.approx(p.gamma_n, rel=2e-3)
    b = 1e-12
    c = physics.eq4(p, dB_z=b, L_x=0.0, L_y=0.0, L_z=0.0)
    assert c["alpha_xy"] / c["S_x"] == pytest.approx(-p.gamma_e * b / p.R_tot, rel=1e-12)


def test_physics_requirements_are_the_analytic_ones():
    lim = {"eps_x": 1e-4, "eps_y": 1e-4, "eps_z": 1e-4, "dS_z": 8.6}
    fake = {"target_nmi": 1.0, "days": 7.0, "latitude_deg": 40.0, "single_term_limits": lim,
            "allocation": {"rss": {"values": lim}}}
    p = physics.CellParams(L_pump=0.0, theta_pump=0.0)
    res = physics.run_physics(fake, p)
    pairs = {(r["parameter"], r["nav_term"]): r for r in res["tables"]["all_pairs"]}
    expect_fT = 1e-4 * units.DEG_PER_HOUR / p.gamma / physics.FEMTOTESLA
    assert pairs[("L_x", "eps_x")]["requirement_alone"] == pytest.approx(expect_fT, rel=1e-6)
    # P_z = 1/2: S ~ x / (1 + x)^2 is flat to first order in pump power, |dS| = u^2 / (2 + u)^2;
    # a drop (u < 0) reaches the limit first: |u| = 2 sqrt(dS) / (1 + sqrt(dS))
    u = pairs[("pump_power", "dS_z")]["requirement_alone"] / 100.0
    r = math.sqrt(8.6e-6)
    assert u == pytest.approx(2 * r / (1 + r), rel=1e-6)
    # scale factor vs dB_z is quadratic at the compensation point: (gamma_e dB / R)^2 = dS
    dB = pairs[("dB_z", "dS_z")]["requirement_alone"] * physics.PICOTESLA
    assert 1.0 / (1.0 + (p.gamma_e * dB / p.R_tot) ** 2) == pytest.approx(1 - 8.6e-6, abs=1e-9)
    assert math.isinf(pairs[("dB_z", "eps_x")]["requirement_alone"])      # no light shift: dB_z cannot bias


def test_parse_overrides():
    assert physics.parse_overrides(["R_tot=2000", "P_z=0.4"]).R_tot == 2000.0
    for bad in (["R_tot"], ["nope=1"], ["P_z=2"], ["R_tot=nan"]):
        with pytest.raises(ValueError):
            physics.parse_overrides(bad)
    assert np.isfinite(physics.CellParams().Q)
