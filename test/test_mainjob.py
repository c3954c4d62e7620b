"""The main job (``ssins run-default``, mainjob.py) in a short form: batch bag, graph bag, compare, the
7-day-style figure and the agreement printed, PNGs and the summary written."""

import json

from space_stable_ins import cli


def test_main_job_short_form(tmp_path, ros_env, ros_domain, capsys):
    out = tmp_path / "out"
    rc = cli.main(["run-default", "--out", str(out), "--hours", "0.5", "--graph-hours", "0.005",
                   "--domain-id", str(ros_domain)])
    text = capsys.readouterr().out
    assert rc == 0, text
    for needle in ("[1/3] batch engine", "[2/3] node graph", "[3/3] ssins compare", "1 nmile per",
                   "node graph vs batch engine: agree to", "wall time", "OK"):
        assert needle in text, needle
    summary = json.loads((out / "default_summary.json").read_text())
    assert summary["ok"] is True and summary["graph_status"] == "OK"
    assert summary["batch"]["duration_h"] == 0.5
    assert 0 < summary["agreement_nmi"] < summary["tolerance_nmi"] == 1e-6
    assert [r["engine"] for r in summary["rows"]] == ["batch", "graph"]
    names = sorted(p.split("/")[-1] for p in summary["plots"])
    assert names == ["compare_differences.png", "compare_errors.png", "default_168h_errors.png"]
    for p in summary["plots"]:
        with open(p, "rb") as png:
            assert png.read(8) == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "compare.json").read_text())["kind"] == "compare"
    assert (out / "default_168h.mcap" / "metadata.yaml").exists() and (out / "default_graph.mcap").is_dir()
    # a second run replaces the outputs
    assert cli.main(["run-default", "--out", str(out), "--hours", "0.2", "--graph-hours", "0.005",
                     "--domain-id", str(ros_domain)]) == 0
    assert json.loads((out / "default_summary.json").read_text())["batch"]["duration_h"] == 0.2
    assert cli.main(["run-default", "--out", str(out), "--graph-hours", "-1"]) == 2
