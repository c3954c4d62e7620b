"""The package as a pytest plugin (issues 11, 16): loaded through its ``pytest11`` entry point by a suite
outside test/ with no conftest; a few ROS domains per xdist worker, taken in turn by its tests; users' plain nodes
that die, never start, never publish or publish nothing fail the test within the timeout it sets, one line
naming the node, its exit code and its log tail; every test an ordinary pytest item (unique JUnit ids,
-k); the fixtures' docstrings in ``pytest --fixtures``; no warnings; the shipped examples (examples/, copied
outside the project) pass.  The pytest runs here use this environment's installed package (run from a
temporary directory: a fresh venv per test run would cost minutes of pip; docs/testing.md says how to make the
fresh-venv check).

Cost: the user's suite below and the shipped examples run as ONE pytest session (``-n 2``, module-scoped
fixture ``outside_suite``), the examples' Monte Carlo with ``MC_SEEDS=3``: about 20 graph runs, the most
expensive fixture of the project's suite (its first test pays it)."""

import json
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

USER_SUITE = '''
import json, os, sys, time
from pathlib import Path
import pytest
from space_stable_ins.testing import GraphTestError

OUT = Path(os.environ["SSINS_PLUGIN_TEST_OUT"])
DIES = [sys.executable, "-c", "import sys; print('my_node: calibration file missing', flush=True); sys.exit(1)"]
SILENT = [sys.executable, "-c", "import time; print('my_node: loading', flush=True); time.sleep(120)"]
MUTE = [sys.executable, "-c", """
import rclpy
from geometry_msgs.msg import Vector3Stamped
rclpy.init()
node = rclpy.create_node("mute")
node.create_publisher(Vector3Stamped, "/my/out", 10)
print("mute: publisher up, publishing nothing", flush=True)
try:
    rclpy.spin(node)
except BaseException:
    pass
"""]


def _note(name, info, t0):
    (OUT / name).write_text(json.dumps({"text": str(info.value), "elapsed": time.monotonic() - t0}))


def test_fixtures_without_conftest(ros_domain, ssins_worker_domain, ssins_bag):
    assert os.environ["ROS_DOMAIN_ID"] == str(ros_domain)
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    (OUT / f"domain-{os.getpid()}.json").write_text(json.dumps(ssins_worker_domain.domains))


@pytest.mark.parametrize("i", [0, 1])
def test_graph(ssins_graph, ros_domain, i):
    run = ssins_graph({"seed": 3 + i}, hours=0.002)
    assert run.result.ok and run.counts["/ssins/imu"] == 1440 and len(run.nav) == 72
    assert run.nav.position_covariance.shape == (72, 9)
    (OUT / f"run{i}.json").write_text(json.dumps(
        {"domain": run.result.domain_id, "fixture_domain": ros_domain, "run_id": run.result.run_id,
         "scenario_seed": run.scenario.seed, "pid": os.getpid()}))


def test_a_node_that_dies(ssins_graph):
    t0 = time.monotonic()
    with pytest.raises(GraphTestError) as info:
        ssins_graph("default", hours=0.002, extra_nodes={"my_node": DIES}, lockstep_on=["/my/out"], timeout=20)
    _note("dies.json", info, t0)


def test_a_node_that_never_starts(ssins_graph):
    with pytest.raises(GraphTestError) as info:
        ssins_graph("default", hours=0.002, replace={"mechanization": ["/no/such/my_mech"]})
    _note("never_starts.json", info, time.monotonic())


def test_a_node_that_never_publishes(ssins_graph):
    t0 = time.monotonic()
    with pytest.raises(GraphTestError) as info:
        ssins_graph("default", hours=0.002, extra_nodes={"my_node": SILENT}, lockstep_on=["/my/out"], timeout=5)
    _note("never_publishes.json", info, t0)


def test_a_node_that_publishes_nothing(ssins_graph):
    t0 = time.monotonic()
    with pytest.raises(GraphTestError) as info:
        ssins_graph("default", hours=0.002, extra_nodes={"mute": MUTE}, lockstep_on=["/my/out"], timeout=5)
    _note("publishes_nothing.json", info, t0)


def test_a_replaced_node_that_never_acks(ssins_graph):
    t0 = time.monotonic()
    with pytest.raises(GraphTestError) as info:
        ssins_graph("default", hours=0.002, replace={"mechanization": SILENT}, timeout=4)
    _note("never_acks.json", info, t0)
'''


#: one worker runs the outside suite once (the module fixture would run on every worker that takes one of these)
pytestmark = pytest.mark.xdist_group("outside_suite")
MC_SEEDS = 3         # the examples' Monte Carlo here (8 by default): the 2x overconfident filter is still caught


@pytest.fixture(scope="module")
def outside_suite(tmp_path_factory):
    """The user's suite (test_user.py) and a copy of examples/ in one directory outside the project, no
    conftest, run once under xdist (-n 2) with -W error and a JUnit file; the captured output of each test in
    the JUnit file (the failure messages the examples print)."""
    from importlib.metadata import entry_points
    assert any(ep.value == "space_stable_ins.pytest_plugin" for ep in entry_points(group="pytest11"))
    suite = tmp_path_factory.mktemp("outside") / "my_nav_tests"
    shutil.copytree(ROOT / "examples", suite, ignore=shutil.ignore_patterns("__pycache__"))
    (suite / "test_user.py").write_text(USER_SUITE)
    out = suite.parent / "out"
    out.mkdir()
    assert not list(suite.glob("conftest.py"))
    junit = suite.parent / "junit.xml"
    env = dict(os.environ, SSINS_PLUGIN_TEST_OUT=str(out), MC_SEEDS=str(MC_SEEDS))
    r = _pytest(suite, env, "-n", "2", f"--junitxml={junit}", "-o", "junit_logging=system-out")
    cases = {(c.get("classname"), c.get("name")): c for c in ET.parse(junit).iter("testcase")}
    return {"run": r, "dir": suite, "env": env, "out": out, "cases": cases}


def _pytest(suite, env, *args):
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-W", "error", *args,
                           str(suite)], cwd=suite.parent, env=env, capture_output=True, text=True, timeout=1800)


def _failed(case):
    return [x.tag for x in case if x.tag in ("failure", "error", "skipped")]


def test_plugin_from_the_entry_point_in_a_suite_without_conftest(outside_suite):
    """Outside test/, no conftest, under xdist (-n 2): the fixtures come from the installed entry point; each
    worker has its own domains, taken in turn by its tests; failures come within the tests' timeouts,
    naming the node."""
    r, out, cases = outside_suite["run"], outside_suite["out"], outside_suite["cases"]
    assert "warning" not in r.stdout.lower(), r.stdout[-3000:]
    # ordinary items: one JUnit test case each, unique ids
    mine = {name: c for (cls, name), c in cases.items() if cls.rsplit(".", 1)[-1] == "test_user"}
    assert len(mine) == 8 and "test_graph[1]" in mine
    assert len(cases) == len(list(ET.parse(outside_suite["dir"].parent / "junit.xml").iter("testcase")))
    assert not {n: _failed(c) for n, c in mine.items() if _failed(c)}, r.stdout[-5000:]
    # each worker process its own domains (tests take them in turn); each run its own id
    domains = {int(p.stem.split("-")[1]): json.loads(p.read_text()) for p in out.glob("domain-*.json")}
    runs = [json.loads(p.read_text()) for p in sorted(out.glob("run?.json"))]
    assert len(runs) == 2 and runs[0]["run_id"] != runs[1]["run_id"]
    assert [r["scenario_seed"] for r in runs] == [3, 4]
    for run in runs:
        assert run["domain"] == run["fixture_domain"] and run["domain"] in domains.get(run["pid"], [run["domain"]])
    if runs[0]["pid"] != runs[1]["pid"] and len(domains) == 2:
        assert not set(domains[runs[0]["pid"]]) & set(domains[runs[1]["pid"]])
    notes = {p.stem: json.loads(p.read_text()) for p in out.glob("*.json") if p.stem[:3] not in ("dom", "run")}
    dies, never = notes["dies"], notes["never_starts"]
    assert re.search(r"^graph run failed: node 'my_node' died \(exit code 1\); node 'my_node' \(.*sys\.exit\(1\).*\) "
                     r"exit code 1\n--- last lines of .*my_node\.log ---\nmy_node: calibration file missing",
                     dies["text"]), dies
    assert never["text"] == "graph run not started: node 'mechanization': command '/no/such/my_mech' not found"
    silent = notes["never_publishes"]
    assert re.search(r"^graph run failed: node 'sensor_simulator' failed \(exit code 1\): consumers not ready after "
                     r"start_timeout_s = 5 s: lockstep:/my/out: nobody publishes /my/out.*; node 'my_node' \(.*\) .*"
                     r"exit code -?\d+.*\n--- last lines of .*\nmy_node: loading",
                     silent["text"]), silent
    mute = notes["publishes_nothing"]
    assert re.search(r"^graph run failed: stalled: sim time stuck at 1\.000 s \(sample 200\) for 5 s: waiting for the "
                     r"ack of sample 0 .* /my/out \(lockstep_on; last message at sample -1\); users' nodes: 'mute' "
                     r"\(running\); node 'mute' \(.*\) exit code 0 \(stopped by the launcher\)\n"
                     r"--- last lines of .*\nmute: publisher up, publishing nothing", mute["text"]), mute
    acks = notes["never_acks"]
    assert re.search(r"^graph run failed: node 'sensor_simulator' failed \(exit code 1\): consumers not ready after "
                     r"start_timeout_s = 4 s: mechanization: no publisher on /ssins/flow/ack.*node 'mechanization'",
                     acks["text"]), acks
    # within the test's timeout (+ start and teardown), not the 30-s default
    for note, timeout in ((silent, 5), (mute, 5), (acks, 4)):
        assert note["elapsed"] < timeout + 20, note


def test_k_selects_as_in_any_suite(outside_suite):
    r = _pytest(outside_suite["dir"], outside_suite["env"], "--collect-only", "-k", "never_starts or fixtures")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    picked = [x.rsplit("/", 1)[-1] for x in re.findall(r"^(\S+::\S+)$", r.stdout, re.M)]
    assert picked == ["test_user.py::test_fixtures_without_conftest", "test_user.py::test_a_node_that_never_starts"]
    assert re.search(rf"\b2/{len(outside_suite['cases'])} tests collected \({len(outside_suite['cases']) - 2} "
                     r"deselected\)", r.stdout), r.stdout[-2000:]


def test_the_fixtures_say_what_they_do():
    r = subprocess.run([sys.executable, "-m", "pytest", "--fixtures", "-p", "no:cacheprovider", "-q"],
                       cwd=ROOT / "examples", capture_output=True, text=True, timeout=300)
    text = r.stdout
    section = text[text.index("fixtures defined from space_stable_ins.pytest_plugin"):]
    for name in ("ros_domain", "ros_env", "ros_context", "ssins_node", "spin_until", "ssins_graph", "ssins_stepped",
                 "ssins_reference", "ssins_pool", "ssins_bag", "ssins_worker_domain"):
        m = re.search(rf"^{name}( \[session scope\])? -- .*\n((    .*\n)+)", section, re.M)
        assert m and "no docstring" not in m.group(2), (name, section[:3000])


def test_the_shipped_example_suite_passes(outside_suite):
    """examples/ copied outside the project: every example passes, the failures it provokes are clear."""
    r, cases = outside_suite["run"], outside_suite["cases"]
    examples = {name: c for (cls, name), c in cases.items() if cls.rsplit(".", 1)[-1] == "test_my_nodes"}
    assert len(examples) == 6 + MC_SEEDS, sorted(examples)
    assert not {n: _failed(c) for n, c in examples.items() if _failed(c)}, r.stdout[-5000:] + r.stderr[-3000:]
    assert r.returncode == 0 and re.search(rf"\b{len(cases)} passed\b", r.stdout), r.stdout[-3000:]

    def printed(name):
        return "".join(x.text or "" for x in examples[name].iter("system-out"))
    assert re.search(r"the deliberate bias is caught with:\n  navigation error of /ssins/error/position beyond the "
                     r"budget .* worst 2\.\d+x the budget", printed("test_a_deliberate_bias_is_caught"))
    assert re.search(r"the 2x overconfident covariance is caught with:\n  NEES of /my/fix_overconfident .* above "
                     r"its 95 % bounds .* overconfident", printed("test_pooled_nees_over_the_seeds"))
