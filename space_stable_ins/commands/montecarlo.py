"""``ssins montecarlo``: Monte Carlo of a scenario (in-process or on Dask), statistics over time and PNGs."""

import argparse
import json
import sys
from pathlib import Path

from .. import checks
from ..cli import CommandError
from ..progress import Progress
from . import Subparsers


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser("montecarlo", help="Monte Carlo over the error model (in-process or on Dask)",
                       description="Draw the scenario's constant error terms per run (seeded by run index), "
                                   "realise its random processes, run them all; mean, RMS, 50/95 % radial error "
                                   "and CEP over time.  Small N runs in-process, large N on a dask.distributed "
                                   "LocalCluster, or on an existing cluster with --scheduler.")
    p.add_argument("--scenario", required=True, help="scenario YAML, or the name of a shipped one")
    p.add_argument("--runs", type=int, required=True, help="number of runs")
    p.add_argument("--hours", type=float, help="override duration_h")
    p.add_argument("--draw", choices=("normal", "sign", "fixed"), default="normal",
                   help="constant terms: normal with sigma = the scenario's value (default), random sign, or fixed")
    p.add_argument("--executor", choices=("auto", "inprocess", "dask"), default="auto",
                   help="auto: in-process up to 32 runs, else Dask")
    p.add_argument("--scheduler", metavar="ADDRESS", help="use an existing Dask scheduler (tcp://host:port)")
    p.add_argument("--workers", type=int, default=2, help="workers of the LocalCluster (default 2)")
    p.add_argument("--worker-timeout", type=float, default=60.0, metavar="S",
                   help="Dask: give up (exit 1) when the cluster has had no worker for this long (default 60 s)")
    p.add_argument("--nav-rate", type=float, help="navigation rate of the runs (Hz; default: the scenario's)")
    p.add_argument("--covariance", action="store_true", help="overlay the covariance analysis (normal draw)")
    p.add_argument("--json", metavar="FILE", help="write the study as JSON (kind 'montecarlo')")
    p.add_argument("--out", default="out", help="directory for the PNGs")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int | None:
    from ..core import scenario  # here, not at import (`ssins --help` imports every command's module)
    from ..report import plots
    from ..studies import covariance, montecarlo
    if args.runs < 1:
        raise CommandError(f"--runs must be >= 1, got {args.runs}")
    if args.hours is not None:
        checks.hours(args.hours, "--hours")
    if args.nav_rate is not None:
        checks.positive(args.nav_rate, "--nav-rate")
    if args.workers < 1:
        raise CommandError(f"--workers must be >= 1, got {args.workers}")
    checks.positive(args.worker_timeout, "--worker-timeout")
    if args.scheduler is not None and not montecarlo.is_scheduler_address(args.scheduler):
        raise CommandError(f"--scheduler {args.scheduler!r}: expected an address such as tcp://host:8786")
    checks.output_dir(args.out, "--out")
    if args.json is not None:
        checks.output_file(args.json, "--json")
    scn = scenario.load(args.scenario)
    if args.nav_rate is not None:
        scn = scn.with_changes(nav_rate_hz=args.nav_rate)
    checks.montecarlo_memory(scn, args.runs, args.hours)
    try:
        res, (t, lat, lon) = montecarlo.run_montecarlo(
            scn, args.runs, args.hours, args.draw, args.executor, args.scheduler, args.workers,
            progress=Progress(f"montecarlo {scn.name} ({args.runs} runs)"), worker_timeout=args.worker_timeout)
    except montecarlo.ClusterError as exc:
        print(f"ssins montecarlo: FAILED: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    except OSError as exc:
        raise CommandError(f"Dask scheduler {args.scheduler}: {exc}") from None
    print(montecarlo.format_summary(res))
    cov = None
    if args.covariance:
        run_scn = scn if args.hours is None else scn.with_changes(duration_h=args.hours)
        cov = covariance.propagate(run_scn, t, draw=args.draw)
        # the verdict's null is a zero-mean Gaussian: only the normal draw is one
        normal = args.draw == "normal"
        res["covariance"] = covariance.compare(res, cov, lat if normal else None, lon if normal else None)
        print(covariance.format_comparison(res["covariance"]))
        if not normal:
            print(f"no agreement verdict: with --draw {args.draw} the errors are not the zero-mean Gaussian the "
                  "covariance describes (use --draw normal)")
    out = Path(args.out)
    png = plots.percentile_bands(out / f"{scn.name}_montecarlo.png", t, montecarlo.statistics(lat, lon),
                                 f"{scn.name}: {args.runs} runs, {args.draw} draw", covariance=cov)
    res["plots"] = [png]
    print(f"wrote {png}")
    if args.json:
        res["errors"] = scn.raw.get("errors") or {}          # the input error model, for the report
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, default=float))
        print(f"wrote {args.json}")
    return None
