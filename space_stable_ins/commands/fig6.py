"""Figure 5 / Figure 6 of Cai et al. (Sensors 2018, 18, 670): the semi-physical simulation.

Sect. 5.2: the random error of 7 h of comagnetometer raw data (200 Hz,
Figure 5) is superimposed on the numerical simulation of the mathematical
model, (a) at its own level, mean-square error 0.01 deg/h, for 7 h
(Figure 6a, "1 nmile/4 h"), then (b) scaled proportionally to 0.0001 deg/h
and recycled for 168 h (Figure 6b, "1 nmile/7 days").

Here:

* raw data: ``--raw BAG`` (any bag with a rate topic, :mod:`core.replay`), or
  a 7-h, 200-Hz record synthesised on the fly into ``--out`` with the default
  model of :mod:`core.rawdata` (its RMS after removing mean and trend is
  0.0100 deg/h);
* mathematical model: the ``errors:`` of ``config/default.yaml`` (the paper's
  Sect. 5.1 budget: gyro biases 0.0001 deg/h, scale factor 1 ppm,
  misalignments xz = yz = 2", accelerometer biases 1 ug, plus that file's
  accelerometer white noise) with the gyro random terms (ARW, bias
  instability, RRW) removed, since the replayed comagnetometer random error
  replaces them (``--scenario`` to use another file);
* both runs go through :func:`core.batch.run` with
  :func:`bags.replay.make_extra_gyro_noise` (replay mapping
  ``{x: rate_x, y: rate_y, z: rate_x}``, z starting half a record later), and
  once more without the replay (the mathematical model alone) for reference;
* accuracy in the paper's terms from ``BatchResult.summary()['hours_per_nmile']``
  (run length / max radial error).

Outputs in ``--out``: ``fig5_raw.png``, ``fig6a.png``, ``fig6b.png``,
``fig6_summary.json``.  ``--quick`` shortens everything (0.2-h record, 0.2 h
and 1 h runs) for tests.

:func:`add_fig6_arguments` adds the options to a parser (and sets
``func=run_fig6``); the ``reproduce`` command wires it as ``ssins reproduce fig6``.
"""

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import numpy as np

from .. import checks

PAPER = {"a": "about 1 nmile per 4 h", "b": "about 1 nmile per 7 days (168 h)"}
FULL = {"raw_h": 7.0, "a_h": 7.0, "b_h": 168.0}
QUICK = {"raw_h": 0.2, "a_h": 0.2, "b_h": 1.0}
LEVEL_A, LEVEL_B = 0.01, 0.0001           # deg/h, Sect. 5.2
_GYRO_RANDOM = ("arw_deg_sqrt_h", "bias_instability_deg_h", "bias_instability_tau_s", "rrw_deg_h_sqrt_h")


def add_fig6_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("--out", default="out/fig6", help="output directory (default out/fig6)")
    parser.add_argument("--raw", default=None,
                        help="raw-data bag (default: synthesise a 7-h 200-Hz record into --out)")
    parser.add_argument("--topic", default="/comag/raw", help="raw-data topic (default /comag/raw)")
    parser.add_argument("--field", default=None,
                        help="one field for all gyro axes (default rate_x/rate_y/rate_x on x/y/z)")
    parser.add_argument("--scenario", default=None,
                        help="scenario whose errors form the mathematical model (default config/default.yaml)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the synthesised record (default 1)")
    parser.add_argument("--quick", action="store_true", help="short durations (tests)")
    parser.add_argument("--no-reference", action="store_true",
                        help="skip the runs of the mathematical model alone")
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    parser.set_defaults(func=run_fig6)
    return parser


def _model_scenario(args, hours):
    from ..core import scenario as scenario_mod
    from ..resources import config_path
    path = args.scenario or str(config_path("default.yaml"))
    base = scenario_mod.load(path)
    raw = copy.deepcopy(base.raw)
    errors = raw.get("errors") or {}
    gyro = dict(errors.get("gyro") or {})
    for k in _GYRO_RANDOM:
        gyro.pop(k, None)
    errors = dict(errors, gyro=gyro)
    raw.update(duration_h=hours, errors=errors, output_interval_s=60.0, name=f"fig6-{hours:g}h")
    raw.pop("replay", None)
    return scenario_mod.from_mapping(raw), path


def _replay_cfg(args, bag, level):
    cfg = {"file": str(bag), "topic": args.topic, "level_deg_h": level, "recycle": "mirror"}
    if args.field:
        cfg["field"] = args.field
    return cfg


def _run(scn, noise, label, quiet):
    from ..core import batch
    from .raw import Progress
    t0 = time.perf_counter()
    res = batch.run(scn, progress=Progress(label, 0.25, enabled=not quiet), extra_gyro_noise=noise)
    return res, time.perf_counter() - t0


def _accuracy_text(s):
    h = s["hours_per_nmile"]
    if not np.isfinite(h):
        return "no position error"
    days = f" = {h / 24:.3g} days" if h >= 48 else ""
    return f"1 nmile per {h:.3g} h{days}"


def run_fig6(args: argparse.Namespace) -> int:
    from ..bags import replay as replay_bag
    from ..bags.reader import read_series
    from ..core import rawdata
    from ..core import units as u
    from .raw import Progress

    d = QUICK if args.quick else FULL
    out = checks.output_dir(args.out, "--out")
    if args.raw is not None:
        checks.input_path(args.raw, "--raw")
        from ..bags.reader import bag_topics
        bag_topics(args.raw)              # a bag that does not open: BagError now, not after the synthesis
    scn_a, model_path = _model_scenario(args, d["a_h"])
    scn_b, _ = _model_scenario(args, d["b_h"])
    checks.batch_memory(scn_b, runs=2)
    out.mkdir(parents=True, exist_ok=True)
    quiet = args.quiet
    # --- raw data (Figure 5)
    if args.raw is not None:
        bag = Path(args.raw)
        synth = None
    else:
        bag = out / f"raw_{d['raw_h']:g}h"
        print(f"synthesising {d['raw_h']:g} h of raw data at 200 Hz -> {bag}", file=sys.stderr)
        from ..bags import rawdata as rawbag
        synth = rawbag.write_bag(bag, rawdata.RawModel(), 200.0, d["raw_h"], args.seed, overwrite=True,
                                  progress=Progress("synth", 0.25, enabled=not quiet))
    noise_a = replay_bag.make_extra_gyro_noise(_replay_cfg(args, bag, LEVEL_A), scn_a.imu_rate, scn_a.duration)
    noise_b = replay_bag.make_extra_gyro_noise(_replay_cfg(args, bag, LEVEL_B), scn_b.imu_rate, scn_b.duration)
    report = noise_a.report
    assert report is not None               # bags.replay.load gives its ReplayNoise a report
    print(report.format())
    fields = sorted({f for f, _ in report.axes.values()})
    series = read_series(bag, args.topic, fields)
    _plot_raw(series, out / "fig5_raw.png", u)
    # --- runs
    results = {}
    res_a, el_a = _run(scn_a, noise_a, f"(a) {d['a_h']:g} h", quiet)
    res_b, el_b = _run(scn_b, noise_b, f"(b) {d['b_h']:g} h", quiet)
    ref_a = ref_b = None
    if not args.no_reference:
        ref_a, _ = _run(scn_a, None, "(a) model only", quiet)
        ref_b, _ = _run(scn_b, None, "(b) model only", quiet)
    for key, res, ref, level, el in (("a", res_a, ref_a, LEVEL_A, el_a), ("b", res_b, ref_b, LEVEL_B, el_b)):
        s = res.summary()
        results[key] = {"duration_h": s["duration_h"], "random_error_rms_deg_h": level,
                        "max_lat_nmi": s["max_lat_nmi"], "max_lon_nmi": s["max_lon_nmi"],
                        "max_radial_nmi": s["max_radial_nmi"], "hours_per_nmile": s["hours_per_nmile"],
                        "paper": PAPER[key], "run_s": el}
        if ref is not None:
            results[key]["model_only"] = ref.summary()
        _plot_fig6(res, ref, out / f"fig6{key}.png", key, level, s)
    print()
    print(f"mathematical model: errors of {model_path} without gyro random terms; "
          f"random error replayed from {bag} ({args.topic})")
    for key, res in results.items():
        line = (f"Fig. 6{key}: {res['duration_h']:g} h, random error {res['random_error_rms_deg_h']:g} deg/h: "
                f"max |lat| {res['max_lat_nmi']:.3g} nmile, max |lon| {res['max_lon_nmi']:.3g} nmile, "
                f"max radial {res['max_radial_nmi']:.3g} nmile -> {_accuracy_text(res)} "
                f"(paper: {res['paper']})")
        print(line)
        if "model_only" in res:
            print(f"          model alone: max radial {res['model_only']['max_radial_nmi']:.3g} nmile -> "
                  f"{_accuracy_text(res['model_only'])}")
    summary = {"raw_bag": str(bag), "topic": args.topic, "synthesised": synth,
               "model_scenario": model_path, "quick": bool(args.quick), "results": results,
               "replay_a": _jsonable(noise_a.report), "replay_b": _jsonable(noise_b.report)}
    (out / "fig6_summary.json").write_text(json.dumps(summary, indent=2, default=float))
    print(f"wrote {out / 'fig5_raw.png'}, {out / 'fig6a.png'}, {out / 'fig6b.png'}, {out / 'fig6_summary.json'}")
    return 0


def _jsonable(report):
    from dataclasses import asdict
    d = asdict(report)
    return json.loads(json.dumps(d, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _block_mean(y, m):
    n = (len(y) // m) * m
    return y[:n].reshape(-1, m).mean(axis=1) if n else y[:0]


def _plot_raw(series, path, u):
    """Figure-5-like: rate vs time over the record (1-s and 60-s means of the 200-Hz samples)."""
    plt = _plt()
    t = (series.t_ns - series.t_ns[0]) * 1e-9
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    m1 = max(1, round(1.0 / dt))
    m60 = max(1, round(60.0 / dt))
    names = list(series.values)
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 2.6 * len(names) + 0.8), sharex=True, squeeze=False)
    for ax, name in zip(axes[:, 0], names, strict=True):
        y = series.values[name] / u.DEG_PER_HOUR
        ax.plot(_block_mean(t, m1) / 3600, _block_mean(y, m1), lw=0.3, color="0.6", label="1-s mean")
        ax.plot(_block_mean(t, m60) / 3600, _block_mean(y, m60), lw=1.0, color="C0", label="60-s mean")
        ax.set_ylabel(f"{name} (deg/h)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time (h)")
    fig.suptitle(f"Raw data of the comagnetometer ({series.topic}, {len(t)} samples at {1 / dt:.4g} Hz)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_fig6(res, ref, path, key, level, s):
    plt = _plt()
    h = res.t / 3600.0
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for ax, y, yr, name in ((a1, res.lat_err_nmi, None if ref is None else ref.lat_err_nmi, "latitude"),
                            (a2, res.lon_err_nmi, None if ref is None else ref.lon_err_nmi, "longitude")):
        ax.plot(h, y, lw=1.0, label=f"model + random error {level:g} deg/h")
        if yr is not None:
            ax.plot(ref.t / 3600.0, yr, "--", lw=0.8, color="0.5", label="model alone")
        ax.set_ylabel(f"{name} error (nmile)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    a2.set_xlabel("time (h)")
    fig.suptitle(f"Fig. 6{key}: position error, semi-physical data ({s['duration_h']:g} h): "
                 f"{_accuracy_text(s)}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
