"""The package as a pytest plugin (issues 11, 16): loaded through its ``pytest11`` entry point by a suite
outside test/ with no conftest; one ROS domain per xdist worker, each test its own run; users' plain nodes
that die, never start, never publish or publish nothing fail the test within the timeout it sets, one line
naming the node, its exit code and its log tail; every test an ordinary pytest item (unique JUnit ids,
-k); the fixtures' docstrings in ``pytest --fixtures``; no warnings; the shipped examples (examples/, copied
outside the project) pass.  The pytest runs here use this environment's installed package (run from a
temporary directory: a fresh venv per test run would cost minutes of pip; docs/testing.md says how the
fresh-venv check was made)."""

import json
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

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


def test_fixtures_without_conftest(ros_domain, ssins_bag):
    assert os.environ["ROS_DOMAIN_ID"] == str(ros_domain)
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    (OUT / f"domain-{os.getpid()}.json").write_text(json.dumps(ros_domain))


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


def _run_suite(pytester, *args):
    return pytester.runpytest_subprocess("-p", "no:cacheprovider", "-W", "error", *args, timeout=900)


def test_plugin_from_the_entry_point_in_a_suite_without_conftest(pytester, monkeypatch):
    """Outside test/, no conftest, under xdist (-n 2): the fixtures come from the installed entry point; each
    worker has one domain for all its tests; failures come within the tests' timeouts, naming the node."""
    from importlib.metadata import entry_points
    assert any(ep.value == "space_stable_ins.pytest_plugin" for ep in entry_points(group="pytest11"))
    out = Path(pytester.path) / "out"
    out.mkdir()
    monkeypatch.setenv("SSINS_PLUGIN_TEST_OUT", str(out))
    pytester.makepyfile(test_user=USER_SUITE)
    assert not list(Path(pytester.path).glob("conftest.py"))
    junit = Path(pytester.path) / "junit.xml"
    res = _run_suite(pytester, "-n", "2", f"--junitxml={junit}")
    res.assert_outcomes(passed=8)
    assert "warning" not in res.stdout.str().lower()
    # ordinary items: one JUnit test case each, unique ids
    names = [(c.get("classname"), c.get("name")) for c in ET.parse(junit).iter("testcase")]
    assert len(names) == 8 == len(set(names)) and ("test_user", "test_graph[1]") in names
    # one domain per worker process, the same for all its tests; each run its own id
    domains = {int(p.stem.split("-")[1]): json.loads(p.read_text()) for p in out.glob("domain-*.json")}
    runs = [json.loads(p.read_text()) for p in sorted(out.glob("run?.json"))]
    assert len(runs) == 2 and runs[0]["run_id"] != runs[1]["run_id"]
    assert [r["scenario_seed"] for r in runs] == [3, 4]
    for r in runs:
        assert r["domain"] == r["fixture_domain"] == domains.get(r["pid"], r["domain"])
    if runs[0]["pid"] != runs[1]["pid"]:
        assert runs[0]["domain"] != runs[1]["domain"]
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
    # -k selects as in any suite
    res = _run_suite(pytester, "-k", "never_starts or fixtures")
    res.assert_outcomes(passed=2, deselected=6)


def test_the_fixtures_say_what_they_do():
    r = subprocess.run([sys.executable, "-m", "pytest", "--fixtures", "-p", "no:cacheprovider", "-q"],
                       cwd=ROOT / "examples", capture_output=True, text=True, timeout=300)
    text = r.stdout
    section = text[text.index("fixtures defined from space_stable_ins.pytest_plugin"):]
    for name in ("ros_domain", "ros_env", "ros_context", "ssins_node", "spin_until", "ssins_graph", "ssins_stepped",
                 "ssins_reference", "ssins_pool", "ssins_bag", "ssins_worker_domain"):
        m = re.search(rf"^{name}( \[session scope\])? -- .*\n((    .*\n)+)", section, re.M)
        assert m and "no docstring" not in m.group(2), (name, section[:3000])


def test_the_shipped_example_suite_passes(tmp_path):
    """examples/ copied outside the project: every example passes, the failures it provokes are clear."""
    suite = tmp_path / "my_nav_tests"
    shutil.copytree(ROOT / "examples", suite, ignore=shutil.ignore_patterns("__pycache__"))
    assert not list(suite.glob("conftest.py"))
    r = subprocess.run([sys.executable, "-m", "pytest", "-n", "2", "-q", "-s", "-p", "no:cacheprovider", "-W", "error",
                        str(suite)], cwd=tmp_path, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout[-5000:] + r.stderr[-3000:]
    assert re.search(r"\b14 passed\b", r.stdout), r.stdout[-3000:]
    assert re.search(r"the deliberate bias is caught with:\n  navigation error of /ssins/error/position beyond the "
                     r"budget .* worst 2\.\d+x the budget", r.stdout), r.stdout[-3000:]
    assert re.search(r"the 2x overconfident covariance is caught with:\n  NEES of /my/fix_overconfident .* above "
                     r"its 95 % bounds .* overconfident", r.stdout), r.stdout[-3000:]
