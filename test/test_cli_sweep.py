"""Bad input to every ``ssins`` subcommand: one line on stderr, exit 2, before any work starts (docs/cli.md).

One sweep, subcommand x bad value (a few hundred cases), run in-process through
``space_stable_ins.cli.main(argv)`` with stdout/stderr captured as the real streams encode them.  A case
passes when main returns 2, stderr is one line ``ssins ...: error: ...``, stdout is empty, no exception
escapes, no work function ran (:data:`WORK`: the engines, the graph's domain lease, the Dask cluster ...),
nothing in the sandbox was created or changed, and it ends within :data:`CASE_TIMEOUT_S`.  A few cases
go through the console script in a subprocess for the real exit path.

``python test/test_cli_sweep.py [--observe]`` prints the totals by outcome; ``--observe`` lets the
batch engines run (as the old code did) so that a late traceback shows as a traceback, not as "work".
"""

import contextlib
import functools
import importlib
import io
import os
import random
import resource
import signal
import stat
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import yaml

from space_stable_ins import cli
from space_stable_ins.resources import config_path

CASE_TIMEOUT_S = float(os.environ.get("SSINS_SWEEP_TIMEOUT_S", "10"))
#: (module, function): reaching one of these means the command started its work
WORK = [("space_stable_ins.core.batch", "run"), ("space_stable_ins.core.batch", "run_platform"),
        ("space_stable_ins.core.batch_mc", "run_many"), ("space_stable_ins.studies.covariance", "propagate"),
        ("space_stable_ins.studies.budget", "run_budget"), ("space_stable_ins.studies.budget", "latitude_sweep"),
        ("space_stable_ins.studies.attribution", "attribute"),
        ("space_stable_ins.studies.bandwidth", "run_bandwidth_study"),
        ("space_stable_ins.studies.montecarlo", "run_dask"), ("space_stable_ins.studies.montecarlo", "run_inprocess"),
        ("space_stable_ins.graph.runner", "lease_domain"), ("space_stable_ins.nodes.bag_play", "main"),
        ("space_stable_ins.mainjob", "main_job"), ("space_stable_ins.reproduce", "run_table2"),
        ("space_stable_ins.reproduce", "infer_latitude"),
        ("space_stable_ins.bags.rawdata", "write_bag")]
#: what still runs with --observe (a real run of the graph, a node or the main job is minutes, not seconds)
HEAVY = {"lease_domain", "main", "main_job", "run_dask"}


class WorkStarted(BaseException):
    """A work function was called (BaseException: no command's ``except`` may swallow it)."""


class Hang(BaseException):
    """The case ran longer than CASE_TIMEOUT_S."""


# --------------------------------------------------------------------------- the bad inputs

def make_inputs(d: Path) -> dict:
    """Write the sweep's input files under ``d``; returns name -> path (str)."""
    rnd = random.Random(18)
    d.mkdir(parents=True, exist_ok=True)
    p = {}

    def put(name, data):
        path = d / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data if isinstance(data, bytes) else data.encode())
        p[name] = str(path)
        return path

    def sparse(name, header, size=60 << 20):
        path = put(name, header)
        with open(path, "r+b") as fh:
            fh.truncate(size)

    def fifo(name):
        path = d / name
        os.mkfifo(path)
        p[name] = str(path)

    raw = yaml.safe_load(config_path("default.yaml").read_text())
    good = yaml.safe_dump(dict(raw, duration_h=0.01))
    put("good.yaml", good)
    binary = bytes(rnd.randrange(256) for _ in range(4096))
    put("binary.yaml", binary)
    put("latin1.yaml", (good + "description: caf\xe9 cr\xe8me\n").encode("latin-1"))
    put("utf16.yaml", good.encode("utf-16"))
    put("empty.yaml", "")
    sparse("huge.yaml", "name: big\ndescription: |\n  ")
    put("broken.yaml", "start: {latitude_deg: [unclosed\n")
    put("list.yaml", "- 1\n- 2\n")
    put("deep.yaml", "[" * 200_000)
    laughs = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    laughs += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 9)]
    put("laughs.yaml", "\n".join(laughs) + "\n")
    put("badkey.yaml", good + "bogus: 1\n")
    put("nan.yaml", yaml.safe_dump(dict(raw, duration_h=float("nan"))))
    fifo("fifo.yaml")
    (d / "adir").mkdir()
    p["adir"] = str(d / "adir")
    loop = d / "loop.yaml"
    os.symlink(loop, loop)
    p["loop.yaml"] = str(loop)
    put("afile", "a file\n")
    # bags
    put("binary.mcap", binary)
    put("binary.db3", binary)
    put("binary.bag", binary)
    put("text.mcap", "hello\n")
    put("zero.mcap", b"\0" * 4096)
    (d / "emptybag").mkdir()
    p["emptybag"] = str(d / "emptybag")
    latin1_meta = "rosbag2_bagfile_information: {storage_identifier: caf\xe9}\n".encode("latin-1")
    for name, meta in (("binmeta", binary), ("brokenmeta", b"rosbag2_bagfile_information: [unclosed\n"),
                       ("latin1meta", latin1_meta)):
        put(f"{name}/metadata.yaml", meta)
        put(f"{name}/{name}_0.mcap", binary)
        p[name] = str(d / name)
    sparse("hugemeta/metadata.yaml", "rosbag2_bagfile_information:\n  version: 5\n")
    p["hugemeta"] = str(d / "hugemeta")
    fifo("fifo.mcap")
    put("notbag/readme.txt", "not a bag\n")
    p["notbag"] = str(d / "notbag")
    # JSON (ssins report)
    put("binary.json", binary)
    put("latin1.json", '{"kind": "caf\xe9", "rows": [], "plots": []}'.encode("latin-1"))
    put("broken.json", '{"kind": ')
    put("list.json", "[1, 2]")
    sparse("huge.json", '{"kind": "budget", "rows": [], "plots": [], "pad": "')
    fifo("fifo.json")
    # Fast DDS profiles
    put("binary.xml", binary)
    put("notxml.xml", "hello, not XML\n")
    put("broken.xml", "<profiles><publisher>\n")
    put("wrongroot.xml", "<html><body/></html>\n")
    put("latin1.xml", "<profiles><!-- caf\xe9 --></profiles>\n".encode("latin-1"))
    sparse("huge.xml", "<profiles>")
    fifo("fifo.xml")
    p.update(missing=str(d / "missing.yaml"), longname=str(d / ("x" * 300)),
             surrogate=str(d / "caf\udce9.yaml"), proc="/proc/ssins-sweep/x", devzero="/dev/zero",
             devnull="/dev/null", under_file=str(d / "afile" / "x"))
    return p


def cases(p: dict) -> list:
    """(label, argv) of every bad input, each a command line that must be refused with exit 2."""
    good = p["good.yaml"]
    scenario_bad = [p[k] for k in ("missing", "adir", "binary.yaml", "latin1.yaml", "utf16.yaml", "empty.yaml",
                                   "huge.yaml", "broken.yaml", "list.yaml", "deep.yaml", "laughs.yaml", "badkey.yaml",
                                   "nan.yaml", "fifo.yaml", "loop.yaml", "longname", "surrogate", "devzero",
                                   "devnull")] + ["no_such_scenario"]
    bag_bad = [p[k] for k in ("missing", "binary.mcap", "binary.db3", "binary.bag", "text.mcap", "zero.mcap",
                              "emptybag", "binmeta", "brokenmeta", "latin1meta", "hugemeta", "fifo.mcap", "notbag",
                              "longname", "surrogate", "devzero", "good.yaml")]
    json_bad = [p[k] for k in ("missing", "binary.json", "latin1.json", "broken.json", "list.json", "huge.json",
                               "fifo.json", "emptybag", "longname", "devzero")]
    xml_bad = [p[k] for k in ("missing", "binary.xml", "notxml.xml", "broken.xml", "wrongroot.xml", "latin1.xml",
                              "huge.xml", "fifo.xml", "adir", "devzero", "longname")]
    out_file_bad = [p[k] for k in ("adir", "under_file", "proc", "longname", "fifo.json")] + [""]
    out_dir_bad = [p[k] for k in ("afile", "under_file", "proc", "longname", "fifo.json")] + [""]
    bag_out_bad = [p[k] for k in ("afile", "notbag", "under_file", "proc", "longname")] + [""]
    durations = ["nan", "inf", "-inf", "0", "-1", "1e12", "1e300", "1e308", "abc", ""]
    rates = ["nan", "inf", "0", "-5", "abc"]
    ints = ["-1", "abc", "1.5", ""]
    out = []

    def add(label, argv):
        out.append((label, [str(a) for a in argv]))

    def vary(name, base, option, values, tail=()):
        for v in values:
            argv = list(base) + ([option, v] if option else [v]) + list(tail)
            add(f"{name} {option or 'ARG'} {v!r}", argv)

    # ssins run
    vary("run", ["run"], None, scenario_bad)
    vary("run", ["run", good], "--hours", durations)
    vary("run", ["run", good], "--seed", ints)
    vary("run", ["run", good], "--out", out_dir_bad)
    vary("run", ["run", good], "--record", bag_out_bad)
    add("run --storage bogus", ["run", good, "--storage", "bogus"])
    add("run no scenario", ["run"])
    # ssins run-default
    vary("run-default", ["run-default"], "--out", out_dir_bad)
    vary("run-default", ["run-default"], "--hours", durations)
    vary("run-default", ["run-default"], "--graph-hours", durations)
    vary("run-default", ["run-default"], "--domain-id", ["-1", "233", "abc"])
    # ssins reproduce
    for what in ("table1", "table2"):
        vary(f"reproduce {what}", ["reproduce", what], "--hours", durations)
        vary(f"reproduce {what}", ["reproduce", what], "--nav-rate", rates)
        vary(f"reproduce {what}", ["reproduce", what], "--json", out_file_bad)
    vary("reproduce table2", ["reproduce", "table2"], "--plots", out_dir_bad)
    vary("reproduce fig6", ["reproduce", "fig6", "--quick"], "--scenario", scenario_bad)
    vary("reproduce fig6", ["reproduce", "fig6", "--quick"], "--raw", bag_bad)
    vary("reproduce fig6", ["reproduce", "fig6", "--quick"], "--out", out_dir_bad)
    # ssins graph
    g = ["graph", "--scenario", good, "--record", str(Path(p["adir"]) / "new_bag")]
    vary("graph", ["graph", "--record", str(Path(p["adir"]) / "new_bag")], "--scenario", scenario_bad)
    vary("graph", ["graph", "--scenario", good], "--record", bag_out_bad)
    vary("graph", g, "--hours", durations)
    vary("graph", g, "--imu-rate", [*rates, "1e306"])        # 1e306: its 600-s sample count overflows
    vary("graph", g, "--nav-rate", rates)
    vary("graph", [*g, "--pacing", "realtime"], "--real-time-factor", ["nan", "inf", "0", "-1", "1e9"])
    vary("graph", g, "--stall-timeout", ["nan", "0", "-1", "abc"])
    vary("graph", g, "--domain-id", ["-1", "233", "abc"])
    vary("graph", g, "--plot", out_file_bad)
    vary("graph", g, "--summary", out_file_bad)
    vary("graph", g, "--log-dir", out_dir_bad)
    vary("graph", g, "--dds-profile", xml_bad)
    vary("graph", g, "--play", bag_bad)
    vary("graph", g, "--param", ["nodot=1", "mechanization.x", "=1", "mechanization.max_gap_samples=[unclosed"])
    # ssins raw
    vary("raw synth", ["raw", "synth"], "--out", bag_out_bad)
    s = ["raw", "synth", "--out", str(Path(p["adir"]) / "synth_bag")]
    vary("raw synth", s, "--hours", durations)
    vary("raw synth", s, "--rate", [*rates, "1e306"])
    vary("raw synth", s, "--arw", ["nan", "-1", "inf"])
    vary("raw synth", s, "--bandwidth", ["nan", "-1"])
    vary("raw info", ["raw", "info"], None, bag_bad)
    # ssins allan
    vary("allan", ["allan"], None, bag_bad)
    # ssins bag
    vary("bag info", ["bag", "info"], None, bag_bad)
    vary("bag repair", ["bag", "repair"], None, bag_bad)
    vary("bag play", ["bag", "play"], None, bag_bad)
    vary("bag play", ["bag", "play", p["emptybag"]], "--rate", ["nan", "-1", "abc"])
    vary("bag play", ["bag", "play", p["emptybag"]], "--domain-id", ["-1", "233"])
    # ssins compare
    vary("compare", ["compare"], None, bag_bad)
    vary("compare", ["compare", p["binmeta"]], "--fail-above", ["nan", "-1"])
    # ssins budget
    b = ["budget", "--no-check"]
    vary("budget", b, "--days", durations)
    vary("budget", b, "--target-nmi", ["nan", "inf", "0", "-1", "abc"])
    vary("budget", b, "--lat", ["abc", "100", "nan", "0:80:0", "1:2", "", "0:1e12:1e-9"])
    vary("budget", b, "--nav-rate", rates)
    vary("budget", [*b, "--physics"], "--param", ["bogus=1", "novalue", "=3"])
    vary("budget", b, "--json", out_file_bad)
    vary("budget", b, "--out", out_dir_bad)
    # ssins montecarlo
    m = ["montecarlo", "--scenario", good, "--runs", "4"]
    vary("montecarlo", ["montecarlo", "--runs", "4"], "--scenario", scenario_bad)
    vary("montecarlo", ["montecarlo", "--scenario", good], "--runs", ["0", "-1", "abc", "1000000000"])
    vary("montecarlo", m, "--hours", durations)
    vary("montecarlo", m, "--workers", ["0", "-1", "abc"])
    vary("montecarlo", m, "--nav-rate", rates)
    vary("montecarlo", m, "--json", out_file_bad)
    vary("montecarlo", m, "--out", out_dir_bad)
    vary("montecarlo", m, "--scheduler", ["not an address", "tcp://", "http://x:y"])
    # ssins covariance
    vary("covariance", ["covariance"], "--scenario", scenario_bad)
    c = ["covariance", "--scenario", good]
    vary("covariance", c, "--hours", durations)
    vary("covariance", c, "--json", out_file_bad)
    vary("covariance", c, "--out", out_dir_bad)
    # ssins attribute
    vary("attribute", ["attribute"], None, scenario_bad + bag_bad[1:-1])      # not good.yaml: a scenario
    a = ["attribute", good]
    vary("attribute", a, "--hours", durations)
    vary("attribute", a, "--json", out_file_bad)
    vary("attribute", a, "--out", out_dir_bad)
    # ssins report
    vary("report", ["report"], None, json_bad)
    vary("report", ["report", p["missing"]], "--out", out_file_bad)
    # ssins study bandwidth
    vary("study bandwidth", ["study", "bandwidth"], "--scenario", scenario_bad)
    st = ["study", "bandwidth", "--scenario", good]
    vary("study bandwidth", st, "--bandwidths", ["abc", "-1", "", "nan", "0"])
    vary("study bandwidth", st, "--modes", ["", "bogus"])
    vary("study bandwidth", st, "--hours", durations)
    vary("study bandwidth", st, "--window-s", ["nan", "0", "-1"])
    vary("study bandwidth", st, "--json", out_file_bad)
    vary("study bandwidth", st, "--plots", out_dir_bad)
    # the parser itself
    for argv in (["bogus"], ["run", "--bogus"], ["graph", "--scenario"], ["bag"], ["study"], ["reproduce"]):
        add(f"parser {' '.join(argv)}", argv)
    return out


# --------------------------------------------------------------------------- one case

def _snapshot(root: Path) -> dict:
    snap = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            path = Path(dirpath) / name
            st = path.lstat()          # a directory's mtime changes with a write check's probe file: not compared
            snap[str(path)] = (st.st_mode, 0, 0) if stat.S_ISDIR(st.st_mode) else (st.st_mode, st.st_size,
                                                                                  st.st_mtime_ns)
    return snap


@contextlib.contextmanager
def _work_sentinels(observe: bool):
    saved = []
    for mod_name, fn in WORK:
        if observe and fn not in HEAVY:
            continue
        mod = importlib.import_module(mod_name)

        def sentinel(*_a, _what=f"{mod_name}.{fn}", **_k):
            raise WorkStarted(_what)
        saved.append((mod, fn, getattr(mod, fn)))
        setattr(mod, fn, sentinel)
    try:
        yield
    finally:
        for mod, fn, orig in saved:
            setattr(mod, fn, orig)


def _raise_hang(_signum, _frame):
    raise Hang()


def run_case(argv: list, root: Path, cwd: Path, observe: bool = False) -> tuple:
    """(outcome, detail, seconds) of ``ssins ARGV`` in-process; outcome 'ok' or what went wrong."""
    out_b, err_b = io.BytesIO(), io.BytesIO()
    out = io.TextIOWrapper(out_b, encoding="utf-8", errors="strict", write_through=True)
    err = io.TextIOWrapper(err_b, encoding="utf-8", errors="backslashreplace", write_through=True)
    before = _snapshot(root)
    old_cwd = os.getcwd()
    old_handler = signal.signal(signal.SIGALRM, _raise_hang)
    t0 = time.monotonic()
    rc = exc = None
    try:
        os.chdir(cwd)
        with _work_sentinels(observe), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            signal.setitimer(signal.ITIMER_REAL, CASE_TIMEOUT_S)
            try:
                rc = cli.main(argv)
            except SystemExit as e:         # argparse
                rc = e.code
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
    except BaseException as e:          # noqa: BLE001 - anything escaping main is what the sweep counts
        exc = e
    finally:
        signal.signal(signal.SIGALRM, old_handler)
        os.chdir(old_cwd)
    seconds = time.monotonic() - t0
    stdout = out_b.getvalue().decode("utf-8", "replace")
    stderr = err_b.getvalue().decode("utf-8", "replace")
    lines = [x for x in stderr.splitlines() if x.strip()]
    changed = sorted(set(_snapshot(root).items()) ^ set(before.items()))
    if isinstance(exc, Hang):
        return "hang", f"still running after {CASE_TIMEOUT_S:g} s", seconds
    if isinstance(exc, WorkStarted):
        return "work", f"started {exc} before refusing", seconds
    if exc is not None or "Traceback" in stderr or "internal error" in stderr:
        what = f"{type(exc).__name__}: {str(exc)[:200]}" if exc is not None else lines[-1][:200]
        return "traceback", what, seconds
    if rc != 2:
        return "code", f"exit {rc}; stderr {stderr.strip()[-300:]!r}", seconds
    if len(lines) != 1 or not lines[0].startswith("ssins") or "error" not in lines[0]:
        return "lines", f"stderr {stderr[-400:]!r}", seconds
    if stdout.strip():
        return "stdout", f"stdout {stdout[-300:]!r}", seconds
    if changed:
        return "files", f"changed {[c[0] for c in changed][:4]}", seconds
    return "ok", lines[0], seconds


# --------------------------------------------------------------------------- the tests

#: cases that still fail in code outside the command line (label -> where); each must keep failing, so that
#: a fix elsewhere is noticed and the case joins the others
KNOWN_ELSEWHERE: dict[str, str] = {}


def test_every_bad_input_is_one_line_exit_2_before_any_work(sandbox):
    root, inputs = sandbox
    known = {k.replace("{in}", str(root / "in")): v for k, v in KNOWN_ELSEWHERE.items()}
    results = [(label, *run_case(argv, root, root / "cwd")) for label, argv in cases(inputs)]
    bad = [f"{label}: {outcome}: {detail}" for label, outcome, detail, _ in results
           if outcome != "ok" and label not in known]
    fixed = [label for label, outcome, *_ in results if outcome == "ok" and label in known]
    assert len(results) >= 600
    assert not bad, f"{len(bad)} of {len(results)} cases failed:\n" + "\n".join(bad)
    assert not fixed, f"fixed elsewhere, remove from KNOWN_ELSEWHERE: {fixed}"
    slow = [(label, round(sec, 2)) for label, _, _, sec in results if sec > 3.0]
    assert not slow, f"a refusal must not take seconds: {slow}"


def test_the_real_exit_path(sandbox, ros_env):
    """The console scripts, not main(): exit status 2 and one line, for the CLI and for a node whose
    scenario_file is binary (a parameter error, not an internal error) or names no shipped scenario."""
    root, p = sandbox
    bindir = Path(sys.executable).parent
    runs = {
        "run binary": ([bindir / "ssins", "run", p["binary.yaml"]], "binary data"),
        "graph summary dir": ([bindir / "ssins", "graph", "--scenario", "default", "--record",
                               str(root / "cwd" / "g"), "--summary", p["adir"]], "is a directory"),
        "covariance 1e12 h": ([bindir / "ssins", "covariance", "--scenario", "default", "--hours", "1e12"],
                              "PiB of memory"),
        "node binary scenario": ([bindir / "sensor_simulator", "--ros-args", "-p",
                                  f"scenario_file:={p['binary.yaml']}"], "parameter error"),
        "node unknown name": ([bindir / "mechanization", "--ros-args", "-p", "scenario_file:=no_such_scenario"],
                              "paper_168h"),
    }
    procs = {k: subprocess.Popen([str(a) for a in argv], cwd=root / "cwd", env=ros_env, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True) for k, (argv, _) in runs.items()}
    for k, proc in procs.items():
        out, err = proc.communicate(timeout=120)
        text = out + err
        assert proc.returncode == 2 and runs[k][1] in text and "Traceback" not in text, (k, text)
        if not k.startswith("node"):
            assert not out and len(err.strip().splitlines()) == 1, (k, text)
        else:
            assert "internal error" not in text, (k, text)


def test_shipped_scenarios_by_name(tmp_path, capsys):
    from space_stable_ins.commands import graph
    from space_stable_ins.core import scenario
    from space_stable_ins.resources import shipped_scenarios
    names = shipped_scenarios()
    expected = {x.stem for x in config_path("default.yaml").parent.glob("*.yaml")} - {"nodes"}
    assert set(names) == expected and {"default", "paper_168h", "platform_sea_state", "full_random"} <= expected
    for name, path in names.items():
        assert scenario.load(name).raw == scenario.load(path).raw == scenario.load(f"{name}.yaml").raw
    with pytest.raises(scenario.ScenarioError, match="shipped scenarios, by name: " + ", ".join(sorted(names))):
        scenario.load("no_such_scenario")
    (tmp_path / "default").write_text(yaml.safe_dump(dict(scenario.load("default").raw, name="mine")))
    os.chdir(tmp_path)                 # a file of that name here wins over the shipped one
    assert scenario.load("default").name == "mine"
    os.chdir(Path(__file__).parent)
    # the command line: a name runs, and ssins graph hands its nodes the file, not the name
    assert cli.main(["covariance", "--scenario", "paper_168h", "--hours", "2", "--out", str(tmp_path)]) == 0
    assert "covariance paper_168h" in capsys.readouterr().out
    args = cli.build_parser().parse_args(["graph", "--scenario", "platform_sea_state", "--record", "x"])
    assert graph.options_from_args(args).scenario_file == str(names["platform_sea_state"])


def test_ctrl_c_in_every_command_is_one_line_and_130(sandbox, tmp_path, monkeypatch):
    """A KeyboardInterrupt where each command's work starts: 'ssins CMD: interrupted', status 130."""
    _root, p = sandbox
    out = str(tmp_path / "o")
    argvs = [["run", p["good.yaml"], "--out", out], ["run-default", "--out", out],
             ["reproduce", "table2", "--hours", "1"], ["reproduce", "fig6", "--quick", "--out", out],
             ["graph", "--scenario", p["good.yaml"], "--record", str(tmp_path / "g")],
             ["raw", "synth", "--out", str(tmp_path / "r"), "--hours", "0.01"],
             ["budget", "--out", out], ["montecarlo", "--scenario", p["good.yaml"], "--runs", "2", "--out", out],
             ["covariance", "--scenario", p["good.yaml"], "--out", out], ["attribute", p["good.yaml"], "--out", out],
             ["study", "bandwidth", "--scenario", p["good.yaml"], "--plots", out]]

    def interrupt(*_a, **_k):
        raise KeyboardInterrupt
    for mod_name, fn in WORK:
        monkeypatch.setattr(importlib.import_module(mod_name), fn, interrupt)
    for argv in argvs:
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = cli.main(argv)
        assert rc == 130 and err.getvalue().strip().splitlines()[-1] == f"ssins {argv[0]}: interrupted", \
            (argv, err.getvalue())


def _peak_bytes(fn) -> int:
    import tracemalloc
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_memory_estimates_bound_the_measured_peak():
    """checks.py's estimates against tracemalloc: from a run to one twice as long, the growth of the measured
    peak is at most the growth of the estimate (never under-estimated) and at least an eighth of it."""
    from space_stable_ins import checks
    from space_stable_ins.core import batch, scenario
    from space_stable_ins.studies import montecarlo
    base = scenario.load("default").with_changes(output_interval_s=0.1)
    runs = 4
    # (run, estimate, scenario, hours of the short run): the runs long enough that the rows outweigh the
    # fixed buffers (the 600-s chunks); the long run is twice as long
    # (the covariance's rows outweigh its set-up only past ~10,000 of them: a minute under tracemalloc)
    cases_ = {"batch": (batch.run, checks.batch_bytes, base, 0.4),
              "montecarlo": (lambda s: montecarlo.run_montecarlo(s, runs, executor="inprocess"),
                             lambda s: checks.montecarlo_bytes(s, runs), base, 0.4)}
    for name, (run, estimate, scn, hours) in cases_.items():
        short, long_ = scn.with_changes(duration_h=hours), scn.with_changes(duration_h=2 * hours)
        run(scn.with_changes(duration_h=0.05))                      # compiled, caches warm
        ratio = (_peak_bytes(functools.partial(run, long_)) - _peak_bytes(functools.partial(run, short))) / (
            estimate(long_) - estimate(short))
        assert 1 / 8 <= ratio <= 1, (name, ratio)


def _main(argv: list) -> int:
    import tempfile
    observe = "--observe" in argv
    resource.setrlimit(resource.RLIMIT_AS, (8 << 30, 8 << 30))     # an engine that allocates fails, not the machine
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        inputs = make_inputs(root / "in")
        (root / "cwd").mkdir()
        totals = Counter()
        t0 = time.monotonic()
        for label, argv_ in cases(inputs):
            outcome, detail, seconds = run_case(argv_, root, root / "cwd", observe)
            totals[outcome] += 1
            if outcome != "ok":
                print(f"{outcome:9s} {seconds:6.2f} s  {label}: {detail}", flush=True)
        wall = time.monotonic() - t0
    print(f"\n{sum(totals.values())} cases in {wall:.1f} s: " + ", ".join(f"{k} {v}" for k, v in totals.most_common()))
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
