"""``ssins study bandwidth``: comagnetometer bandwidth and measurement mode vs platform and navigation (Sect. 3.2)."""

import json
from pathlib import Path

from .. import checks, cli
from ..core import scenario
from ..progress import Progress
from ..resources import config_path


def add_parser(sub):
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
    q.add_argument("--method", choices=("full", "window"), default="full",
                   help="full: the servo on for the whole duration (default; minutes per row); window: the servo "
                        "on for --window-s, extended as a drift + random walk (fast, approximate)")
    q.add_argument("--window-s", type=float, default=3600.0, help="servo-on window of --method window (s)")
    q.add_argument("--json", metavar="FILE", help="write the rows as JSON")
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


def run_bandwidth(args):
    from ..studies import bandwidth
    modes = tuple(m.strip() for m in args.modes.split(",") if m.strip())
    bad = [m for m in modes if m not in ("rate", "angle")]
    if bad or not modes:
        raise cli.CommandError(f"--modes: {args.modes!r}: use rate and/or angle")
    for name in ("window_s", "hours"):
        checks.positive(getattr(args, name), f"--{name.replace('_', '-')}")
    bandwidths = _floats(args.bandwidths, "bandwidths")
    if args.json is not None:
        checks.output_file(args.json, "--json")
    if args.plots is not None:
        checks.output_dir(args.plots, "--plots")
    scn = scenario.load(args.scenario or config_path("platform_sea_state.yaml"))
    checks.batch_memory(scn, hours=args.hours if args.method == "full" else args.window_s / 3600.0)
    options = bandwidth.StudyOptions(bandwidths=bandwidths, modes=modes,
                                     window_s=args.window_s, hours=args.hours, full=args.method == "full")
    bar = Progress("study bandwidth")

    def progress(label, fraction):
        bar.label = f"study bandwidth ({label})"
        bar(fraction)

    result = bandwidth.run_bandwidth_study(scn, options, progress)
    print(bandwidth.format_table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result.as_dict(), indent=1))
        print(f"wrote {args.json}")
    if args.plots:
        from ..report.platform_plots import write_study_plots
        for path in write_study_plots(result, args.plots):
            print(f"wrote {path}")
