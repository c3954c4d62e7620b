"""``ssins reproduce table1|table2|fig6``: the paper's results, computed."""

from .. import checks
from ..progress import Progress
from . import Subparsers


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser("reproduce", help="reproduce the paper's Table 1, Table 2 / Figure 3, Figure 6")
    what = p.add_subparsers(dest="what", required=True)
    for name, helptext in (("table2", "Sect. 5.1 single-error cases, 168 h: Table 2 (+ Figure 3 plots)"),
                           ("table1", "Table 1 error laws, each checked against simulation")):
        q = what.add_parser(name, help=helptext)
        q.add_argument("--hours", type=float, default=None, help="run length, h (default: the paper's 168 h)")
        q.add_argument("--nav-rate", type=float, default=10.0, help="navigation rate, Hz")
        q.add_argument("--horizontal-damping", action="store_true",
                       help="damp Schuler/Foucault oscillations with a zero-velocity reference")
        q.add_argument("--json", metavar="FILE", help="write the numbers as JSON")
        if name == "table2":
            q.add_argument("--plots", metavar="DIR", help="write Figure-3-like PNGs into DIR")
        q.set_defaults(func=_run_table2 if name == "table2" else _run_table1)
    try:
        from . import fig6
    except ImportError:
        return
    q = what.add_parser("fig6", help="Sect. 5.2 semi-physical simulation: Figure 6a/6b")
    fig6.add_fig6_arguments(q)
    q.set_defaults(func=fig6.run_fig6)


def _progress(case):
    return Progress(f"  {case:9s}")


def _check(args):
    """Options of table1 / table2, checked before the first run: numbers, outputs, the memory of every case."""
    from .. import reproduce  # here, not at import (`ssins --help` imports every command's module)
    if args.hours is None:
        args.hours = reproduce.DURATION_H
    checks.hours(args.hours, "--hours")
    checks.positive(args.nav_rate, "--nav-rate")
    if args.json is not None:
        checks.output_file(args.json, "--json")
    if getattr(args, "plots", None) is not None:
        checks.output_dir(args.plots, "--plots")
    first = next(iter(reproduce.CASES))
    scn = reproduce.case_scenario(first, args.hours, args.nav_rate, args.horizontal_damping)
    checks.batch_memory(scn, runs=len(reproduce.CASES),
                        what=f"the {len(reproduce.CASES)} {args.hours:g}-h runs of Table 2 (all kept for the table)")


def _run_table2(args):
    from .. import reproduce
    _check(args)
    print(f"latitude inferred from Table 2 (Eq. 14 fit of its longitude column): "
          f"{reproduce.infer_latitude():.1f} deg; running at {reproduce.LATITUDE_DEG} deg N")
    table, results = reproduce.run_table2(args.hours, args.nav_rate, args.horizontal_damping, _progress)
    print(reproduce.format_table2(table))
    if args.json:
        reproduce.write_json(table, args.json)
        print(f"wrote {args.json}")
    if args.plots:
        for path in reproduce.write_fig3(results, args.plots):
            print(f"wrote {path}")


def _run_table1(args):
    from .. import reproduce
    _check(args)
    _, results = reproduce.run_table2(args.hours, args.nav_rate, args.horizontal_damping, _progress)
    rows = reproduce.table1_check(results)
    print(reproduce.format_table1(rows))
    if args.json:
        reproduce.write_json({"latitude_deg": reproduce.LATITUDE_DEG, "terms": rows}, args.json)
        print(f"wrote {args.json}")
