"""``ssins run SCENARIO``: the batch engine on a scenario file, with a summary, CSV and PNG."""

from pathlib import Path

import numpy as np

from ..core import batch, scenario, units
from ..progress import Progress


def add_parser(sub):
    p = sub.add_parser("run", help="run a scenario through the batch engine")
    p.add_argument("scenario", help="scenario YAML file (see config/)")
    p.add_argument("--hours", type=float, help="override duration_h")
    p.add_argument("--seed", type=int, help="override the random seed")
    p.add_argument("--horizontal-damping", action="store_true", help="switch on level velocity damping")
    p.add_argument("--out", default="out", help="output directory (CSV, PNG)")
    p.set_defaults(func=run)


def run(args):
    scn = scenario.load(args.scenario)
    changes = {}
    if args.hours is not None:
        changes["duration_h"] = args.hours
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.horizontal_damping:
        changes["damping"] = dict(scn.raw.get("damping") or {}, horizontal=True)
    if changes:
        scn = scn.with_changes(**changes)
    n = scn.n_nav * scn.samples_per_nav
    print(f"scenario {scn.name}: {scn.duration / units.HOUR:g} h, IMU {scn.imu_rate:g} Hz "
          f"({n / 1e6:.1f} M samples per channel), navigation {scn.nav_rate:g} Hz")
    res = batch.run(scn, progress=Progress(f"batch {scn.name}"))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    csv = out / f"{scn.name}_errors.csv"
    np.savetxt(csv, np.column_stack([res.t, res.lat_err_nmi, res.lon_err_nmi,
                                     res.analytic_lat_nmi, res.analytic_lon_nmi]),
               delimiter=",", header="t_s,lat_err_nmi,east_err_nmi,analytic_lat_nmi,analytic_east_nmi",
               comments="")
    from ..plots import plot_errors
    png = plot_errors(out / f"{scn.name}_errors.png", res.t, res.lat_err_nmi, res.lon_err_nmi,
                      analytic=(res.analytic_lat_nmi, res.analytic_lon_nmi),
                      title=f"{scn.name}: position error (batch engine)")
    print(format_summary(res.summary()))
    print(f"wrote {csv}\nwrote {png}")


def format_summary(s):
    return (f"after {s['duration_h']:.2f} h: max |latitude error| {s['max_lat_nmi']:.4f} nmile, "
            f"max |longitude (east) error| {s['max_lon_nmi']:.4f} nmile, max radial {s['max_radial_nmi']:.4f} "
            f"nmile -> accuracy 1 nmile per {s['hours_per_nmile']:.1f} h")
