"""``ssins raw import``: lab logs (CSV/TSV, .npy/.npz, HDF5) into raw-data bags, with units, stamps and checks.

Every file is written here with known white noise, bias and gaps; the checks of
core/rawchecks.py are exercised class by class, on arrays and through the command line.
"""
import hashlib
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import yaml

from space_stable_ins import cli
from space_stable_ins.bags import reader
from space_stable_ins.bags import replay as replay_bag
from space_stable_ins.core import allan, rawchecks, replay
from space_stable_ins.core import units as u
from space_stable_ins.core.rawimport import (
    ImportOptionError,
    normalise_unit,
    rate_calibration,
    resolve_unit,
    split_header_unit,
)
from space_stable_ins.labdata.importer import IMPORT_KEY

RATE = 200.0
N = 72_000                          # 6 min at 200 Hz
SIGMA_DEG_H = (2.0, 1.0)            # white rate noise per sample, deg/h
BIAS_DEG_H = (0.05, -0.03)


def record(n=N, seed=1):
    """Time (s) and two rate channels (deg/h): bias + white noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    x = BIAS_DEG_H[0] + SIGMA_DEG_H[0] * rng.standard_normal(n)
    y = BIAS_DEG_H[1] + SIGMA_DEG_H[1] * rng.standard_normal(n)
    return t, x, y


def write_csv(path, cols, header, preamble="", delimiter=","):
    """Rows of ``cols`` with repr precision (exact float round trip), after a preamble and a header."""
    import pyarrow as pa
    import pyarrow.csv as pcsv
    tab = pa.table({f"c{i}": c for i, c in enumerate(cols)})
    body = pa.BufferOutputStream()
    pcsv.write_csv(tab, body, pcsv.WriteOptions(include_header=False, delimiter=delimiter))
    with open(path, "wb") as f:
        f.write(preamble.encode())
        if header:
            f.write((delimiter.join(header) + "\n").encode())
        f.write(body.getvalue().to_pybytes())


def run_cli(capsys, *argv):
    rc = cli.main(["raw", "import", *map(str, argv), "--quiet"])
    out, err = capsys.readouterr()
    return rc, out, err


def custom(path):
    return yaml.safe_load(reader.bag_info(path)[1][IMPORT_KEY])


# ---------------------------------------------------------------- units, calibration (pure)

def test_units_header_and_calibration():
    assert [normalise_unit(s) for s in ("°/h", "dph", "deg/hr", "rad/sec", "mv", "V", "msec", "µs", "furlong")] == \
        ["deg/h", "deg/h", "deg/h", "rad/s", "mV", "V", "ms", "us", None]
    assert split_header_unit("rate_x [deg/h]") == ("rate_x", "deg/h")
    assert split_header_unit("t (ms)") == ("t", "ms") and split_header_unit("gx") == ("gx", None)
    rates = ("rad/s", "deg/s", "deg/h", "V", "mV")
    assert resolve_unit("gx", "deg/h", None, allowed=rates, what="x") == ("deg/h", "header")
    assert resolve_unit("gx", "dph", "deg/h", allowed=rates, what="x") == ("deg/h", "header = option")
    with pytest.raises(ImportOptionError, match="the option says rad/s but the header of column 'gx' says deg/h"):
        resolve_unit("gx", "deg/h", "rad/s", allowed=rates, what="x")
    with pytest.raises(ImportOptionError, match="no unit for column 'gx'"):
        resolve_unit("gx", None, None, allowed=rates, what="x")
    with pytest.raises(ImportOptionError, match="not understood"):
        resolve_unit("gx", "a.u.", None, allowed=rates, what="x")
    assert resolve_unit("gx", "a.u.", "V", allowed=rates, what="x")[0] == "V"
    # V = K Omega + V0: K = 0.5 V/(deg/h), V0 = 0.1 V -> 0.6 V is 1 deg/h; in mV the same
    cal = rate_calibration("rate_x", "gx", "V", "option", scale=0.5, scale_unit="V/(deg/h)", offset=0.1)
    assert cal.convert(np.array([0.6]))[0] == pytest.approx(u.DEG_PER_HOUR, rel=1e-12)
    cal = rate_calibration("rate_x", "gx", "mV", "option", scale=0.5, scale_unit="V/(deg/h)", offset=100.0)
    assert cal.convert(np.array([600.0]))[0] == pytest.approx(u.DEG_PER_HOUR, rel=1e-12)
    with pytest.raises(ImportOptionError, match="give its scale factor"):
        rate_calibration("rate_x", "gx", "V", "option")
    with pytest.raises(ImportOptionError, match="--scale-unit"):
        rate_calibration("rate_x", "gx", "V", "option", scale=0.5)


# ---------------------------------------------------------------- checks on arrays (pure)

def _dirty_arrays():
    """500 rows at 200 Hz: NaN at 50, inf at 51, rows 100-104 missing, a repeat at 200, a step back at 300."""
    t = np.arange(505) * 5e6
    v = np.stack([np.arange(505.0), -np.arange(505.0)], -1)
    v[50, 0], v[51, 1] = np.nan, np.inf
    keep = np.ones(505, bool)
    keep[100:105] = False
    t, v = t[keep], v[keep]
    t[200] = t[199]
    t[300] = t[298]
    return np.arange(t.size) + 10, t, v


def _run(checker, pos, t, v, step):
    out = [checker.feed(pos[a:a + step], v[a:a + step], t[a:a + step]) for a in range(0, t.size, step)]
    out.append(checker.finish())
    return np.concatenate([o.t_ns for o in out]), np.concatenate([o.values for o in out])


def test_checks_count_and_act_the_same_in_any_chunking():
    pos, t, v = _dirty_arrays()
    acts = {"nonfinite": "fill", "nonmonotonic": "drop", "gap": "fill"}
    results = []
    for step in (t.size, 7, 64):
        ch = rawchecks.StreamChecker(["a", "b"], acts, rate_hz=RATE, rate_window=100)
        results.append((ch, *_run(ch, pos, t, v, step)))
    ch, tt, vv = results[0]
    for other, t2, v2 in results[1:]:
        assert np.array_equal(tt, t2) and np.array_equal(vv, v2)
        assert other.counts == ch.counts
    c = ch.counts
    assert (c["nonfinite"].count, c["nonfinite"].first, c["nonfinite"].done) == (2, 60, 2)
    assert c["nonfinite"].detail == {"a": 1, "b": 1}
    assert (c["nonmonotonic"].count, c["nonmonotonic"].first) == (2, 210)
    assert c["nonmonotonic"].detail == {"repeated": 1, "going back": 1}
    # the 5 missing rows, plus one each where the repeated and the stepped-back rows were dropped
    assert c["gap"].count == 3 and c["gap"].first == 110 and c["gap"].done == 7
    assert c["gap"].first_t_s == pytest.approx(0.525)
    assert not ch.refused and ch.measured_rate_hz == pytest.approx(RATE)
    # every 5 ms from 0 to 2.52 s: filled values are the line through the original ones
    assert np.array_equal(tt, np.arange(505) * 5_000_000)
    np.testing.assert_allclose(vv[:, 0], np.arange(505.0))
    np.testing.assert_allclose(vv[:, 1], -np.arange(505.0))


def test_checks_refuse_drop_keep_and_rate():
    pos, t, v = _dirty_arrays()
    ch = rawchecks.StreamChecker(["a", "b"], rate_hz=RATE, rate_window=100)      # the defaults
    tt, vv = _run(ch, pos, t, v, 50)
    # out stops at the chunk of the first refused row (the importer then leaves no bag); counting goes on
    assert ch.refused and tt[-1] <= t[199] and ch.counts["nonmonotonic"].action == "refuse"
    assert ch.counts["nonfinite"].done == 2 and ch.counts["gap"].detail["missing samples"] == 9
    ch = rawchecks.StreamChecker(["a", "b"], {"nonmonotonic": "drop"}, rate_hz=RATE, rate_window=100)
    tt, vv = _run(ch, pos, t, v, 50)
    assert not ch.refused and tt.size == 500 - 4 and np.isfinite(vv).all() and np.all(np.diff(tt) > 0)
    # a clock 0.5 % slow against --rate: every window off; refused by default, kept on request
    slow = np.arange(3000) * 5e6 * 1.005
    vals = np.zeros((3000, 2))
    ch = rawchecks.StreamChecker(["a", "b"], rate_hz=RATE, rate_window=1000)
    ch.feed(np.arange(3000), vals, slow)
    ch.finish()
    assert ch.refused and ch.counts["rate"].count == 3 and ch.counts["rate"].first == 1
    assert ch.measured_rate_hz == pytest.approx(RATE / 1.005, rel=1e-9)
    ch = rawchecks.StreamChecker(["a", "b"], {"rate": "keep"}, rate_hz=RATE, rate_window=1000)
    out = ch.feed(np.arange(3000), vals, slow)
    assert not ch.refused and len(out) == 3000
    # a bad row is counted from the parser's positions; a NaN at the very start cannot be filled
    ch = rawchecks.StreamChecker(["a"], {"nonfinite": "fill"}, rate_hz=RATE)
    ch.bad_rows([7, 9])
    out = ch.feed(np.arange(10), np.r_[np.nan, np.arange(9.0)][:, None], np.arange(10) * 5e6)
    assert ch.counts["bad_rows"].count == 2 and ch.counts["bad_rows"].first == 7
    assert len(out) == 9 and ch.counts["nonfinite"].detail["rows dropped (no finite neighbour)"] == 1
    with pytest.raises(ValueError, match="action 'fill' is not one of"):
        rawchecks.StreamChecker(["a"], {"nonmonotonic": "fill"})


# ---------------------------------------------------------------- formats

@pytest.fixture(scope="module")
def lab_csv(tmp_path_factory):
    """A lab CSV: comment preamble, header with units, 3 + 1 rows missing (gaps), white noise + bias."""
    d = tmp_path_factory.mktemp("lab")
    t, x, y = record()
    keep = np.ones(N, bool)
    keep[[1000, 1001, 1002, 5000]] = False
    path = d / "lab.csv"
    write_csv(path, [t[keep], x[keep], y[keep]], ["time [s]", "gyro_x [deg/h]", "gyro_y [deg/h]"],
              preamble="# comagnetometer prototype, 200 Hz DAQ\n# started by the lab\n\n")
    return path, (t, x, y)


def test_csv_import_allan_and_replay(lab_csv, tmp_path, capsys):
    """Gaps filled, values exact in rad/s, the Allan figures of the bag match the written noise,
    ``ssins allan`` and the replay loader take the bag, and its metadata names the source."""
    path, (t, x, y) = lab_csv
    out = tmp_path / "lab_bag"
    rc, text, err = run_cli(capsys, path, "--out", out, "--time", "time", "--rate", RATE, "--x", "gyro_x",
                            "--y", "3", "--on-gap", "fill")
    assert rc == 0, err
    assert "header line 4 (detected)" in text and "column 2 'gyro_x [deg/h]' in deg/h (header)" in text
    assert f"wrote {N} ComagnetometerSample messages" in text
    gap_line = next(ln for ln in text.splitlines() if ln.startswith("gaps > 1.5"))
    assert gap_line.split()[5:8] == ["2", "line", "1005,"] and "4 samples interpolated" in gap_line
    s = reader.read_series(out, "/comag/raw", ["rate_x", "rate_y", "probe_px"])
    assert len(s) == N and np.array_equal(s.t_ns, np.arange(N) * 5_000_000)
    keep = np.ones(N, bool)
    keep[[1000, 1001, 1002, 5000]] = False
    np.testing.assert_array_equal(s.values["rate_x"][keep], x[keep] * u.DEG_PER_HOUR)
    np.testing.assert_allclose(s.values["rate_y"][1000:1003] / u.DEG_PER_HOUR,
                               np.interp(t[1000:1003], t[[999, 1003]], y[[999, 1003]]), rtol=1e-12)
    assert np.isnan(s.values["probe_px"]).all()            # not measured
    # Allan: N = sigma sqrt(dt) (white rate noise); the bias is the mean
    for f, sigma, bias in zip(("rate_x", "rate_y"), SIGMA_DEG_H, BIAS_DEG_H, strict=True):
        fit = allan.oadev(s.values[f], RATE).fit()
        assert fit.arw / u.DEG_PER_SQRT_HOUR == pytest.approx(sigma * np.sqrt(1 / RATE) / 60, rel=0.08)
        assert s.values[f].mean() / u.DEG_PER_HOUR == pytest.approx(bias, abs=4 * sigma / np.sqrt(N))
    assert cli.main(["allan", str(out), "--channel", "y", "--quiet"]) == 0
    arw = float(capsys.readouterr().out.split("angle random walk   N = ")[1].split()[0])
    assert arw == pytest.approx(SIGMA_DEG_H[1] * np.sqrt(1 / RATE) / 60, rel=0.08)
    # the replay (batch engine, bag_replay, ssins graph) takes it like any raw-data bag
    replay_bag.check({"file": str(out)})
    noise = replay_bag.load({"file": str(out), "axes": {"x": "rate_x", "y": "rate_y"}, "level_deg_h": 0.01},
                            RATE, duration=600.0)
    assert noise.report.n_samples == N and noise.report.bag_rate_hz == pytest.approx(RATE)
    # the metadata: source name, size, SHA-256, the options, the checks
    meta = custom(out)
    assert meta["source"]["file"] == "lab.csv" and meta["source"]["size_bytes"] == path.stat().st_size
    assert meta["source"]["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert meta["options"]["axes"] == {"x": "gyro_x", "y": "3"} and meta["options"]["rate_hz"] == RATE
    assert meta["options"]["actions"]["gap"] == "fill" and meta["checks"]["gap"]["count"] == 2
    assert meta["columns"]["rate_x"]["unit"] == "deg/h" and meta["rows"]["written"] == N


def test_a_bag_with_an_unmeasured_field_is_refused_by_name(lab_csv, tmp_path, capsys):
    path, _ = lab_csv
    out = tmp_path / "x_only"
    assert run_cli(capsys, path, "--out", out, "--time", "1", "--x", "2")[0] == 0
    with pytest.raises(replay.ReplayError, match="rate_y: 71996 of 71996 values are NaN"):
        replay_bag.load({"file": str(out)}, RATE)
    assert cli.main(["allan", str(out), "--channel", "y", "--quiet"]) == 2
    assert "NaN or inf" in capsys.readouterr().err


def test_array_formats(tmp_path, capsys):
    """.npy (2-D, stamps from --rate), .npz (1-D members), HDF5 (a group of 1-D datasets with unit
    attributes; a 2-D dataset with named columns, as sensor_msgs/Imu with three axes)."""
    import h5py
    t, x, y = record(4000, seed=3)
    z = -x
    want_x, want_y = x * u.DEG_PER_HOUR, y * u.DEG_PER_HOUR
    np.save(tmp_path / "a.npy", np.stack([x, y], -1))
    np.savez(tmp_path / "b.npz", t_ms=t * 1e3, gx=x, gy=y)
    with h5py.File(tmp_path / "c.h5", "w") as f:
        g = f.create_group("run1")
        for name, v, unit in (("time", t, "s"), ("gx", x, "deg/h"), ("gy", y * u.DEG_PER_HOUR, "rad/s")):
            g.create_dataset(name, data=v).attrs["units"] = unit
        ds = f.create_dataset("imu", data=np.stack([t, x, y, z], -1))
        ds.attrs["columns"] = ["t", "wx", "wy", "wz"]
        ds.attrs["units"] = ["s", "deg/h", "deg/h", "deg/h"]
    cases = [("a.npy", ["--rate", RATE, "--x", "1", "--y", "2", "--unit", "deg/h"], "/comag/raw", ("rate_x", "rate_y")),
             ("b.npz", ["--time", "t_ms", "--time-unit", "ms", "--x", "gx", "--y", "gy", "--unit", "deg/h"],
              "/comag/raw", ("rate_x", "rate_y")),
             ("c.h5", ["--dataset", "run1", "--time", "time", "--x", "gx", "--y", "gy"], "/comag/raw",
              ("rate_x", "rate_y")),
             ("c.h5", ["--dataset", "imu", "--time", "t", "--x", "wx", "--y", "wy", "--z", "wz", "--type", "imu",
                       "--topic", "/lab/imu"], "/lab/imu",
              ("angular_velocity.x", "angular_velocity.y", "angular_velocity.z"))]
    for i, (name, opts, topic, fields) in enumerate(cases):
        out = tmp_path / f"bag{i}"
        rc, _text, err = run_cli(capsys, tmp_path / name, "--out", out, *opts)
        assert rc == 0, (name, err)
        s = reader.read_series(out, topic, list(fields))
        assert len(s) == 4000 and np.allclose(np.diff(s.t_ns), 5e6, atol=1)
        np.testing.assert_allclose(s.values[fields[0]], want_x, rtol=1e-12)
        np.testing.assert_allclose(s.values[fields[1]], want_y, rtol=1e-12)
        if len(fields) == 3:
            np.testing.assert_allclose(s.values[fields[2]], -want_x, rtol=1e-12)
        meta = custom(out)
        assert meta["source"]["sha256"] == hashlib.sha256((tmp_path / name).read_bytes()).hexdigest()
    rc, _text, err = run_cli(capsys, tmp_path / "c.h5", "--out", tmp_path / "bad", "--dataset", "run1",
                             "--time", "time", "--x", "gx", "--unit", "x=rad/s")
    assert rc == 2 and "the option says rad/s but the header of column 'gx' says deg/h" in err
    assert len(err.strip().splitlines()) == 1


# ---------------------------------------------------------------- each check class, through the command

DIRTY = textwrap.dedent("""\
    # lab log, comagnetometer prototype 2 (a deliberately dirty file)
    time [s],gx [deg/h],gy [V]
    0.000,0.011,0.520
    0.005,0.012,0.521
    0.010,0.010,0.522

    0.015,nan,0.519
    0.020,0.013
    0.025,0.014,0.517   # spike on the pump
    0.025,0.014,0.517
    0.030,0.015,inf
    0.050,0.016,0.515
    0.055,0.017,0.514,99
    0.060,0.017,0.513
    0.055,0.018,0.512
    0.065,0.019,0.511
    """)


def test_dirty_file_each_class_its_line_and_count(tmp_path, capsys):
    path = tmp_path / "dirty.csv"
    path.write_text(DIRTY)
    out = tmp_path / "dirty_bag"
    base = [path, "--out", out, "--time", "time", "--rate", RATE, "--x", "gx", "--y", "gy",
            "--scale", "y=0.5", "--offset", "y=0.5", "--scale-unit", "V/(deg/h)", "--gap-factor", "1.5"]
    rc, text, err = run_cli(capsys, *base)
    assert rc == 2 and not out.exists()
    table = {ln.split("  ")[0]: ln for ln in text.splitlines()}
    assert "2  line 8  " in table["rows with a wrong number of fields"]
    assert "2  line 7, t = 0.015 s" in table["rows with NaN / inf"]
    assert "2  line 10, t = 0.025 s" in table["non-monotonic or repeated stamps"]
    assert "REFUSED" in table["non-monotonic or repeated stamps"]
    assert table["gaps > 1.5 sample periods"].split()[5:7] == ["3", "line"]
    assert err.strip() == ("ssins raw: error: refused, no bag written: 2 non-monotonic or repeated stamps "
                           "(first at line 10, t = 0.025 s; --on-nonmonotonic drop)")
    rc, text, err = run_cli(capsys, *base, "--on-nonmonotonic", "drop", "--on-nonfinite", "fill",
                            "--on-gap", "fill", "--on-bad-rows", "drop")
    assert rc == 0, err
    table = {ln.split("  ")[0]: ln for ln in text.splitlines()}
    assert "2 rows dropped (1 repeated, 1 going back)" in table["non-monotonic or repeated stamps"]
    assert "2 values interpolated (rate_x 1, rate_y 1)" in table["rows with NaN / inf"]
    s = reader.read_series(out, "/comag/raw", ["rate_x", "rate_y"])
    assert np.array_equal(s.t_ns, np.arange(14) * 5_000_000)       # 0 .. 0.065 s, every 5 ms
    assert s.values["rate_y"][0] / u.DEG_PER_HOUR == pytest.approx((0.520 - 0.5) / 0.5)
    # the rate check: a 150-Hz log against --rate 200 is refused by its windows
    slow = tmp_path / "slow.tsv"
    write_csv(slow, [np.arange(3000) / 150.0, np.zeros(3000)], None, delimiter="\t")
    rc, text, err = run_cli(capsys, slow, "--out", tmp_path / "slow_bag", "--time", "1", "--rate", RATE,
                            "--x", "2", "--unit", "deg/h", "--gap-factor", "2")
    assert rc == 2 and "3 rate windows off --rate (first at line 2; --on-rate keep)" in err
    assert "delimiter 'tab' (detected), no header (detected)" in text


def test_whitespace_columns_volts_and_errors(tmp_path, capsys):
    t, x, _y = record(3000, seed=5)
    volts = 0.25 * x + 1.5                                 # V = K Omega + V0, K = 0.25 V/(deg/h)
    path = tmp_path / "ws.dat"
    lines = [f"  {a:.17g}   {b:.17g}\t{c:.17g} " for a, b, c in zip(t, volts, np.full(3000, 463.15), strict=True)]
    path.write_text("\n".join([*lines[:10], "   % hello", *lines[10:]]) + "\n")
    out = tmp_path / "ws_bag"
    rc, text, err = run_cli(capsys, path, "--out", out, "--rate", RATE, "--time", "1", "--x", "2", "--unit",
                            "V", "--scale", "0.25", "--offset", "1.5", "--scale-unit", "V/(deg/h)",
                            "--field", "cell_temperature=3", "--comment", "%")
    assert rc == 0, err
    assert "delimiter 'whitespace' (detected)" in text and "1 comment or empty lines skipped" in text
    s = reader.read_series(out, "/comag/raw", ["rate_x", "cell_temperature"])
    np.testing.assert_allclose(s.values["rate_x"] / u.DEG_PER_HOUR, x, rtol=1e-9, atol=1e-12)
    assert np.all(s.values["cell_temperature"] == 463.15)
    # one clear line each (exit 2), and an existing bag is not touched by a failed --force
    before = sorted(p.name for p in out.iterdir())
    bad = tmp_path / "bad.csv"
    bad.write_text("t,gx\n0,1\n0.005,abc\n")
    for argv, msg in (
            ([bad, "--out", out, "--force", "--time", "t", "--x", "gx", "--unit", "deg/h"],
             "bad.csv line 3, column 2 ('gx'): 'abc' is not a number"),
            ([path, "--out", tmp_path / "n", "--time", "1", "--x", "2"], "no unit for column '2'"),
            ([path, "--out", tmp_path / "n", "--time", "1", "--x", "9", "--unit", "deg/h"], "--x: no column '9'"),
            ([path, "--out", tmp_path / "n", "--x", "2", "--unit", "deg/h"], "give the time column with --time"),
            ([path, "--out", out, "--rate", RATE, "--x", "2", "--unit", "deg/h"], "exists already"),
            ([path, "--out", tmp_path / "n", "--rate", RATE, "--x", "2", "--z", "3", "--unit", "deg/h"],
             "has no z axis; use --type imu"),
            ([path, "--out", tmp_path / "n", "--rate", RATE, "--x", "2", "--unit", "V"], "give its scale factor")):
        rc, _, err = run_cli(capsys, *argv)
        assert rc == 2 and msg in err and len(err.strip().splitlines()) == 1, (msg, err)
    assert sorted(p.name for p in out.iterdir()) == before
    assert not (tmp_path / "n").exists() and not any(p.name.endswith(".importing") for p in tmp_path.iterdir())


# ---------------------------------------------------------------- bounded memory

MEMORY_PROBE = r"""
import json, sys
import numpy as np
from space_stable_ins.labdata import importer
def status(key):
    with open("/proc/self/status") as f:
        return next(int(ln.split()[1]) * 1024 for ln in f if ln.startswith(key + ":"))
def reset_peak():
    # Linux: "5" resets VmHWM (peak RSS) to the current RSS; ru_maxrss cannot be reset
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
    return status("VmRSS")
d = sys.argv[1]
# warm up: every module and one small import of each kind, so the growth below is the streaming's
np.save(d + "/small.npy", np.random.default_rng(0).standard_normal((2000, 2)))
importer.run_import(importer.ImportOptions(file=d + "/small.npy", out=d + "/small_bag", rate_hz=200.0,
                                           axes={"x": "1", "y": "2"}, units={"*": "deg/h"}))
importer.run_import(importer.ImportOptions(file=d + "/small.csv", rate_hz=200.0, dry_run=True))
base = reset_peak()
csv = importer.run_import(importer.ImportOptions(file=d + "/big.csv", rate_hz=200.0, dry_run=True))
csv_peak = status("VmHWM")
base_h5 = reset_peak()
h5 = importer.run_import(importer.ImportOptions(file=d + "/big.h5", out=d + "/h5_bag", rate_hz=200.0))
print(json.dumps({"csv_growth": csv_peak - base, "h5_growth": status("VmHWM") - base_h5,
                  "csv_rows": csv.checker.rows_in, "h5_written": h5.written}))
"""


def test_a_10M_row_csv_and_an_hdf5_file_stream_in_bounded_memory(tmp_path):
    """Peak RSS growth of one process after a warm-up import (Linux VmHWM, reset before each step):
    a 10-M-row CSV (checked, --dry-run) and a 3-M-row HDF5 file imported into a bag.  Held whole,
    the CSV's two columns alone are 160 MB and the HDF5 import's serialised messages 290 MB; the
    limit is 64 MiB."""
    import h5py
    rng = np.random.default_rng(1)
    block = "\n".join(f"{a:.3f},{b:.3f}" for a, b in rng.standard_normal((100_000, 2)).tolist()) + "\n"
    with open(tmp_path / "big.csv", "w") as f:
        f.write("rate_x [deg/h],rate_y [deg/h]\n")
        for _ in range(100):
            f.write(block)
    (tmp_path / "small.csv").write_text("rate_x [deg/h],rate_y [deg/h]\n" + block[:200_000].rsplit("\n", 1)[0] + "\n")
    n = 3_000_000
    with h5py.File(tmp_path / "big.h5", "w") as f:
        for name in ("rate_x", "rate_y"):
            ds = f.create_dataset(name, (n,), "f8")
            ds.attrs["units"] = "deg/h"
            for a in range(0, n, 1 << 20):
                ds[a:a + (1 << 20)] = rng.standard_normal(min(1 << 20, n - a))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(p) for p in sys.path if p]))
    proc = subprocess.run([sys.executable, "-c", MEMORY_PROBE, str(tmp_path)], capture_output=True, text=True,
                          env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["csv_rows"] == 10_000_000 and r["h5_written"] == n
    assert 0 < r["csv_growth"] < 64 * 2**20, r           # measured 40 MiB (2-MiB text blocks)
    assert 0 < r["h5_growth"] < 64 * 2**20, r            # measured 33 MiB
