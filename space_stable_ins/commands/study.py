"""``ssins study bandwidth``: comagnetometer bandwidth and measurement mode vs platform and navigation (Sect. 3.2)."""

import argparse
import json
import os
import time
from pathlib import Path

from .. import checks, cli
from ..progress import Progress
from ..resources import config_path
from . import Subparsers


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser("study", help="studies of the paper's open questions")
    what = p.add_subparsers(dest="study", required=True)
    q = what.add_parser("bandwidth", help="Sect. 3.2: comagnetometer bandwidth and measurement mode vs the "
                                          "platform servo, isolation, drift and navigation error")
    q.add_argument("--scenario", default=None,
                   help="base scenario with a platform: section, a file or a shipped one's name "
                        "(default: platform_sea_state)")
    q.add_argument("--bandwidths", default="1,3,10,30,100,300,1000", help="comma-separated, Hz")
    q.add_argument("--modes", default="rate,angle", help="comma-separated: rate, angle")
    q.add_argument("--hours", type=float, default=168.0, help="navigation duration (h)")
    q.add_argument("--method", choices=("window", "full"), default="window",
                   help="window (default, minutes for the whole table): the servo on for --window-s, extended as "
                        "a drift + random walk; full: the servo on for the whole duration (slow: about 20 min of "
                        "CPU per row for 168 h; the estimate is printed first)")
    q.add_argument("--window-s", type=float, default=3600.0, help="servo-on window of --method window (s)")
    q.add_argument("--computation-delay", type=int, default=1, metavar="SAMPLES",
                   help="samples between the measurement a command is computed from and the sample it is applied "
                        "at, besides the zero-order hold (default 1: a digital servo reads at one tick and writes "
                        "at the next)")
    q.add_argument("--workers", type=int, default=2, help="rows run in parallel (threads; default 2)")
    q.add_argument("--json", metavar="FILE", help="write the study as JSON (kind 'bandwidth', for ssins report); "
                                                  "its plots go next to it unless --plots is given")
    q.add_argument("--plots", metavar="DIR", help="write bode.png, isolation.png, error_growth.png into DIR")
    q.set_defaults(func=run_bandwidth)


def _floats(text, what):
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise cli.CommandError(f"--{what}: expected comma-separated numbers, got {text!r}") from None
    if not vals or any(not v > 0 for v in vals):
        raise cli.CommandError(f"--{what}: expected numbers > 0, got {text!r}")
    return vals


def run_bandwidth(args: argparse.Namespace) -> None:
    from ..core import scenario  # here, not at import (`ssins --help` imports every command's module)
    from ..studies import bandwidth
    modes = tuple(m.strip() for m in args.modes.split(",") if m.strip())
    bad = [m for m in modes if m not in ("rate", "angle")]
    if bad or not modes:
        raise cli.CommandError(f"--modes: {args.modes!r}: use rate and/or angle")
    checks.positive(args.window_s, "--window-s")
    checks.hours(args.hours, "--hours")
    if args.computation_delay < 0:
        raise cli.CommandError(f"--computation-delay: must be >= 0 samples, got {args.computation_delay}")
    if args.workers < 1:
        raise cli.CommandError(f"--workers: must be >= 1, got {args.workers}")
    bandwidths = _floats(args.bandwidths, "bandwidths")
    if args.json is not None:
        checks.output_file(args.json, "--json")
    if args.plots is not None:
        checks.output_dir(args.plots, "--plots")
    scn = scenario.load(args.scenario or config_path("platform_sea_state.yaml"))
    checks.batch_memory(scn, hours=args.hours if args.method == "full" else args.window_s / 3600.0)
    if args.method != "full":           # the window method then navigates --hours at the navigation rate
        rate = bandwidth.StudyOptions.nav_rate_hz
        checks.batch_memory(scn.with_changes(platform=None, imu_rate_hz=rate, nav_rate_hz=rate), hours=args.hours,
                            what=f"the navigation of {args.hours:g} h at {rate:g} Hz")
    options = bandwidth.StudyOptions(bandwidths=bandwidths, modes=modes,
                                     window_s=args.window_s, hours=args.hours, full=args.method == "full",
                                     computation_delay_samples=args.computation_delay, workers=args.workers)
    bandwidth.check_span(scn, options)
    n_rows = len(modes) * len(options.bandwidths)
    est = bandwidth.estimate_seconds(scn, options)
    print(f"study bandwidth: {n_rows} rows, method {args.method}, {args.workers} worker(s): estimated "
          f"{_duration(est)} on an idle 2-core machine (the progress line shows the time left as measured)",
          flush=True)
    bar = Progress("study bandwidth")

    def progress(label, fraction):
        elapsed = time.perf_counter() - bar.t0
        left = f", about {_duration(elapsed * (1 - fraction) / fraction)} left" if 0.02 < fraction < 1 else ""
        bar.label = f"study bandwidth ({label}{left})"
        bar(fraction)

    result = bandwidth.run_bandwidth_study(scn, options, progress)
    print(bandwidth.format_table(result))
    print(f"study bandwidth: {_duration(result.seconds)} wall (estimate {_duration(est)})")
    doc = result.as_dict()
    plot_dir = args.plots or (str(Path(args.json).parent) if args.json else None)
    if plot_dir:
        from ..report.platform_plots import write_study_plots
        written = write_study_plots(result, plot_dir)
        for path in written:
            print(f"wrote {path}")
        # relative to the JSON's directory, where ssins report looks first
        doc["plots"] = [os.path.relpath(p, Path(args.json).parent) if args.json else p for p in written]
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(doc, indent=1))
        print(f"wrote {args.json}")


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"
