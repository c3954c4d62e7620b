"""``ssins budget``: requirement allocation for "N nmile in D days" (and, with --physics, its atomic parameters)."""

import argparse
import json
from pathlib import Path

import numpy as np

from .. import checks
from ..cli import CommandError
from ..progress import Progress
from . import Subparsers


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser("budget", help="error budget: the largest error terms that meet a navigation target",
                       description="Single-term limits (Eq. 12/14, checked by batch simulation), worst-case and "
                                   "RSS allocations, the paper's requirement set against them; --physics carries "
                                   "the allocation to the comagnetometer's field, light-shift and pump stability.")
    p.add_argument("--target-nmi", type=float, default=1.0, help="max radial error allowed (nmile)")
    p.add_argument("--days", type=float, default=7.0, help="mission length (days)")
    p.add_argument("--lat", default="40", help="latitude (deg): a value, a list 20,40,60 or a sweep START:STOP:STEP")
    p.add_argument("--no-check", action="store_true", help="skip the batch simulation of every limit")
    p.add_argument("--nav-rate", type=float, default=10.0, help="navigation rate of the check simulations (Hz)")
    p.add_argument("--physics", action="store_true", help="also the physics-level requirements (Eq. 3/4)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="override a comagnetometer parameter of --physics (SI units, see README)")
    p.add_argument("--json", metavar="FILE", help="write the study as JSON (kind 'budget' / 'physics')")
    p.add_argument("--out", default="out", help="directory for the PNGs")
    p.set_defaults(func=run)


#: a latitude sweep START:STOP:STEP has at most this many values (the plot's resolution is far coarser)
MAX_LATITUDES = 1000


def parse_latitudes(text: str) -> list[float]:
    """'40' | '20,40,60' | '0:80:10' -> list of floats, each in [-89, 89]."""
    try:
        if ":" in text:
            start, stop, step = (float(x) for x in text.split(":"))
            if not step > 0:
                raise ValueError
            count = (stop - start) / step + 1
            if not 1 <= count <= MAX_LATITUDES:
                raise CommandError(f"--lat {text!r}: {count:.4g} latitudes; give 1 to {MAX_LATITUDES}")
            lats = list(np.arange(start, stop + 0.5 * step, step))
        else:
            lats = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise CommandError(f"--lat {text!r}: expected a number, a list a,b,c or START:STOP:STEP") from None
    if not lats or any(not np.isfinite(x) or abs(x) > 89.0 for x in lats):
        raise CommandError(f"--lat {text!r}: latitudes must be finite and within [-89, 89] deg")
    return [float(x) for x in lats]


def run(args: argparse.Namespace) -> None:
    from ..report import plots
    from ..studies import budget, terms
    checks.positive(args.target_nmi, "--target-nmi")
    checks.positive(args.days, "--days")
    checks.positive(args.nav_rate, "--nav-rate")
    lats = parse_latitudes(args.lat)
    checks.budget_memory(args.days)
    if not args.no_check:
        from ..studies.budget import check_scenario
        checks.batch_memory(check_scenario({}, 24.0 * args.days, lats[0], args.nav_rate),
                            what=f"the check simulations over {args.days:g} days")
    checks.output_dir(args.out, "--out")
    if args.json is not None:
        checks.output_file(args.json, "--json")
        if args.physics:
            checks.output_file(Path(args.json).with_name(Path(args.json).stem + "_physics.json"), "--json")
    params = None
    if args.physics:
        from ..studies import physics
        try:
            params = physics.parse_overrides(args.param)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
    out = Path(args.out)
    results = []
    for lat in lats:
        prog = None if args.no_check else Progress(f"budget checks at {lat:g} deg")
        res = budget.run_budget(args.target_nmi, args.days, lat, check=not args.no_check,
                                nav_rate=args.nav_rate, progress=prog)
        print(budget.format_table(res))
        print()
        results.append(res)
    result = dict(results[0])
    if len(lats) > 1:
        result["by_latitude"] = [{"latitude_deg": r["latitude_deg"], "single_term_limits": r["single_term_limits"],
                                  "paper_set_max_radial_nmi_range": r["paper_set"]["max_radial_nmi_range"]}
                                 for r in results]
    sweep_lats = lats if len(lats) > 1 else budget.SWEEP_DEFAULT
    sweep = budget.latitude_sweep(args.target_nmi, args.days, sweep_lats)
    png = plots.budget_vs_latitude(out / "budget_latitude.png", sweep, args.target_nmi, args.days,
                                   result["units"], paper={n: terms.TERMS[n].paper for n in result["units"]})
    result["latitude_sweep"] = sweep
    result["plots"] = [png]
    print(f"wrote {png}")
    if args.physics:
        phys = physics.run_physics(result, params)
        print(physics.format_table(phys))
        phys["plots"] = [plots.physics_requirements(out / "physics_requirements.png", phys["rows"],
                                                    f"Comagnetometer stability for {args.target_nmi:g} nmile in "
                                                    f"{args.days:g} days")]
        print(f"wrote {phys['plots'][0]}")
        result["physics"] = phys
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        doc = result if not args.physics else dict(result, kind="budget")
        Path(args.json).write_text(json.dumps(doc, indent=2, default=float))
        print(f"wrote {args.json}")
        if args.physics:
            pj = Path(args.json).with_name(Path(args.json).stem + "_physics.json")
            pj.write_text(json.dumps(result["physics"], indent=2, default=float))
            print(f"wrote {pj}")
