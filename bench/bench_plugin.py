"""How long a minimal graph test takes through the pytest plugin (target: <= 3 s median on an idle 2-core machine).

A test directory outside the project, no conftest: ``N`` (default 10) parametrised tests, each
``ssins_graph("default", hours=0.003)`` (the four nodes and the recorder, 2,160 IMU samples, 108 fixes),
run by ``python -m pytest`` in a subprocess.  Each test's wall time (setup + call + teardown, from the JUnit
XML) and CPU seconds (this process and its children, around the test) are printed, then the median of
the ``N`` and the first (it pays the imports: numpy, scipy, rclpy, the numba cache).  The machine's load
average is printed before and after: the wall times mean little on a loaded machine, the CPU seconds less
so.  ``--multiprocess``: the same tests with every node its own process (``inprocess=False``, the
``ssins graph`` path) for comparison.

Usage: python bench/bench_plugin.py [--tests 10] [--multiprocess] [--keep]
"""

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

TESTS = '''
import json, os, resource, time
import pytest

def _cpu():
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

@pytest.fixture(autouse=True)
def measured(request):
    c0, t0 = _cpu(), time.perf_counter()
    yield
    with open(os.environ["BENCH_PLUGIN_OUT"], "a") as fh:
        fh.write(json.dumps({"test": request.node.name, "cpu_s": _cpu() - c0,
                             "wall_s": time.perf_counter() - t0}) + "\\n")

@pytest.mark.parametrize("i", range(@TESTS@))
def test_minimal_graph(ssins_graph, i):
    run = ssins_graph("default", hours=0.003, inprocess=@INPROCESS@)
    assert run.counts["/ssins/nav/fix"] == 108 and len(run.errors) == 108
'''


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tests", type=int, default=10)
    ap.add_argument("--multiprocess", action="store_true", help="every node its own process (inprocess=False)")
    ap.add_argument("--keep", action="store_true", help="keep the test directory")
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench_plugin_"))
    (root / "test_minimal.py").write_text(TESTS.replace("@TESTS@", str(args.tests))
                                          .replace("@INPROCESS@", str(not args.multiprocess)))
    out = root / "measured.jsonl"
    env = dict(os.environ, BENCH_PLUGIN_OUT=str(out), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-W", "error",
                        f"--junitxml={root / 'junit.xml'}", str(root)], cwd=root, env=env, capture_output=True,
                       text=True)
    session = time.perf_counter() - t0
    load1 = os.getloadavg()
    if r.returncode != 0:
        print(r.stdout[-4000:], r.stderr[-2000:])
        raise SystemExit(f"bench_plugin: pytest exited {r.returncode}")
    junit = {c.get("name"): float(c.get("time")) for c in ET.parse(root / "junit.xml").iter("testcase")}
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    mode = "every node its own process" if args.multiprocess else "the project's nodes in-process"
    print(f"minimal graph test (default scenario, 0.003 h, four nodes + recorder; {mode}), {len(rows)} tests, "
          f"{os.cpu_count()} CPUs")
    for row in rows:
        print(f"  {row['test']:<26} wall {junit.get(row['test'], row['wall_s']):6.2f} s   CPU {row['cpu_s']:6.2f} s")
    walls = [junit.get(x["test"], x["wall_s"]) for x in rows]
    cpus = [x["cpu_s"] for x in rows]
    print(f"median of {len(rows)}: wall {statistics.median(walls):.2f} s, CPU {statistics.median(cpus):.2f} s "
          f"(first test {walls[0]:.2f} s / {cpus[0]:.2f} s CPU: imports); pytest session {session:.1f} s")
    print(f"machine load average (1, 5, 15 min) before {load0[0]:.1f} {load0[1]:.1f} {load0[2]:.1f}, after "
          f"{load1[0]:.1f} {load1[1]:.1f} {load1[2]:.1f}")
    if args.keep:
        print(f"kept {root}")
    else:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
