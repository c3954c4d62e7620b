"""``ssins covariance``: the linear error model propagated as a covariance (the fast answer, well under a second)."""

import argparse
import json
from pathlib import Path

from .. import checks
from ..cli import CommandError
from . import Subparsers


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser("covariance", help="covariance analysis of a scenario's random error model (Eq. 9)",
                       description="1-sigma latitude / east envelopes of the linear error model with the "
                                   "scenario's random terms as process noise and its constant terms as random "
                                   "constants (normal / sign draw) - what ssins montecarlo estimates by sampling.")
    p.add_argument("--scenario", required=True, help="scenario YAML, or a shipped one's name (a vehicle at rest)")
    p.add_argument("--hours", type=float, help="override duration_h")
    p.add_argument("--draw", choices=("normal", "sign", "fixed"), default="normal",
                   help="how the constant terms are drawn (as ssins montecarlo --draw)")
    p.add_argument("--json", metavar="FILE", help="write the study as JSON (kind 'covariance')")
    p.add_argument("--out", default="out", help="directory for the PNG")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> None:
    from ..core import scenario  # here, not at import (`ssins --help` imports every command's module)
    from ..report import plots
    from ..studies import covariance
    if args.hours is not None:
        checks.hours(args.hours, "--hours")
    checks.output_dir(args.out, "--out")
    if args.json is not None:
        checks.output_file(args.json, "--json")
    scn = scenario.load(args.scenario)
    checks.covariance_memory(scn, args.hours)
    try:
        res, cov = covariance.run_covariance(scn, args.hours, draw=args.draw)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    last = res["rows"][-1]
    print(f"covariance {scn.name}: {res['hours']:g} h in {res['seconds']:.2f} s; at the end 1-sigma latitude "
          f"{last['lat_sigma_nmi']:.3f}, east {last['lon_sigma_nmi']:.3f}, radial RMS {last['radial_rms_nmi']:.3f} "
          f"nmile")
    res["plots"] = [plots.covariance_envelope(Path(args.out) / f"{scn.name}_covariance.png", cov["t_s"], cov,
                                              f"{scn.name}: covariance 1-sigma envelopes ({args.draw} draw)")]
    print(f"wrote {res['plots'][0]}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, default=float))
        print(f"wrote {args.json}")
