"""Reproductions of the paper's results (Sect. 5.1): Table 1, Table 2, Figure 3.

The paper does not state the latitude of its simulations.  Table 2's
longitude entries fix it: with Eq. (14) the max longitude error of eps_x,
eps_y, eps_z, alpha_xz, alpha_yz depends on L only, and a least-squares fit
of log(analytic / paper) over those five entries gives L = 40.3 deg
(:func:`infer_latitude`); we run at 40.0 deg N (Beijing, where the authors
work).  The dS_z entry is left out of the fit: 1 ppm gives 0.117 nmile by
Eq. (14), the paper prints 1.18 nmile (a factor ten: 10 ppm would give
1.16) - a misprint we report and do not tune to.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .core import analytic, batch, scenario, units

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable, Mapping

    from .core.batch import BatchResult
    from .core.scenario import Scenario

LATITUDE_DEG = 40.0
DURATION_H = 168.0

# Sect. 5.1 single-error cases: (scenario errors mapping, paper Table 2 (lat, lon) nmile or None)
CASES = {
    "eps_x":    ({"gyro": {"bias_deg_h": [1e-4, 0, 0]}}, (0.98, 0.65)),
    "eps_y":    ({"gyro": {"bias_deg_h": [0, 1e-4, 0]}}, (1.01, 0.65)),
    "eps_z":    ({"gyro": {"bias_deg_h": [0, 0, 1e-4]}}, (0.02, 0.8)),
    "alpha_xz": ({"gyro": {"misalignment_arcsec": {"xz": 2.0}}}, (1.41, 0.95)),
    "alpha_yz": ({"gyro": {"misalignment_arcsec": {"yz": 2.0}}}, (1.45, 0.92)),
    "dS_z":     ({"gyro": {"scale_factor_ppm": [0, 0, 1.0]}}, (0.02, 1.18)),
    "acc_x":    ({"accel": {"bias_ug": [1.0, 0, 0]}}, None),
    "acc_y":    ({"accel": {"bias_ug": [0, 1.0, 0]}}, None),
    "acc_z":    ({"accel": {"bias_ug": [0, 0, 1.0]}}, None),
}
TABLE1_TERMS = ("eps_x", "eps_y", "eps_z", "alpha_xz", "alpha_yz", "dS_z")
_MAGNITUDE = {"eps_x": 1e-4 * units.DEG_PER_HOUR, "eps_y": 1e-4 * units.DEG_PER_HOUR,
              "eps_z": 1e-4 * units.DEG_PER_HOUR, "alpha_xz": 2.0 * units.ARCSEC,
              "alpha_yz": 2.0 * units.ARCSEC, "dS_z": 1e-6}


def case_scenario(case: str, hours: float = DURATION_H, nav_rate: float = 10.0, horizontal_damping: bool = False,
                  latitude_deg: float = LATITUDE_DEG) -> Scenario:
    errors, _ = CASES[case]
    return scenario.from_mapping({
        "name": f"table2_{case}", "start": {"latitude_deg": latitude_deg, "longitude_deg": 116.3,
                                            "altitude_m": 0.0},
        "duration_h": hours, "imu_rate_hz": 200.0, "nav_rate_hz": nav_rate, "output_interval_s": 60.0,
        "damping": {"vertical": True, "horizontal": bool(horizontal_damping)}, "errors": errors})


def analytic_max(term: str, L: float, hours: float = DURATION_H, n: int = 200001) -> tuple[float, float]:
    """Max |lat|, |east| error (nmile) of Eq. (14) over [0, hours] for the Sect. 5.1 magnitude."""
    t = np.linspace(0.0, hours * units.HOUR, n)
    dL, dE = analytic.table1_law(term, t, L)
    lat, lon = analytic.to_nmile(dL * _MAGNITUDE[term], dE * _MAGNITUDE[term], L)
    return float(np.max(np.abs(lat))), float(np.max(np.abs(lon)))


def infer_latitude(terms: Iterable[str] = ("eps_x", "eps_y", "eps_z", "alpha_xz", "alpha_yz")) -> float:
    """Latitude (deg) that best explains Table 2's longitude column under Eq. (14)."""
    grid = np.arange(20.0, 60.0001, 0.1)
    # a narrow contract, not a gap for its callers: ``terms`` must be Table 2 cases (the acc_* cases have no
    # paper entry, None: a TypeError)
    cost = [sum(np.log(analytic_max(k, np.radians(Ld), n=20001)[1] / CASES[k][1][1]) ** 2 for k in terms)  # type: ignore[index]
            for Ld in grid]
    return float(grid[int(np.argmin(cost))])


def run_table2(hours: float = DURATION_H, nav_rate: float = 10.0, horizontal_damping: bool = False,
               progress: Callable[[str], Callable[[float], None]] | None = None
               ) -> tuple[dict[str, Any], dict[str, BatchResult]]:
    """Run every Sect. 5.1 case; returns the Table-2 dict (see README for the JSON layout)."""
    out: dict[str, Any] = {"latitude_deg": LATITUDE_DEG, "duration_h": hours, "nav_rate_hz": nav_rate,
                           "horizontal_damping": bool(horizontal_damping), "lon_convention": batch.LON_CONVENTION,
                           "cases": {}}
    results = {}
    for case, (_, paper) in CASES.items():
        scn = case_scenario(case, hours, nav_rate, horizontal_damping)
        res = batch.run(scn, progress=progress(case) if progress else None)
        results[case] = res
        out["cases"][case] = {
            "paper": None if paper is None else {"lat_nmi": paper[0], "lon_nmi": paper[1]},
            "analytic": {"lat_nmi": float(np.max(np.abs(res.analytic_lat_nmi))),
                         "lon_nmi": float(np.max(np.abs(res.analytic_lon_nmi)))},
            "simulation": {"lat_nmi": float(np.max(np.abs(res.lat_err_nmi))),
                           "lon_nmi": float(np.max(np.abs(res.lon_err_nmi)))},
            "max_abs_sim_minus_analytic": {
                "lat_nmi": float(np.max(np.abs(res.lat_err_nmi - res.analytic_lat_nmi))),
                "lon_nmi": float(np.max(np.abs(res.lon_err_nmi - res.analytic_lon_nmi)))},
        }
    return out, results


def format_table2(table: Mapping[str, Any]) -> str:
    rows = [f"Table 2 at L = {table['latitude_deg']:.1f} deg N, {table['duration_h']:g} h, "
            f"longitude error as {table['lon_convention']}; "
            f"horizontal damping {'on' if table['horizontal_damping'] else 'off'}",
            f"{'case':9s} | {'':3s} | {'paper':>6s} | {'Eq.14':>7s} | {'simul.':>7s} | "
            f"{'sim-Eq14':>9s} | {'sim-paper':>9s}  [nmile]"]
    for case, c in table["cases"].items():
        for axis, key in (("lat", "lat_nmi"), ("lon", "lon_nmi")):
            paper = c["paper"][key] if c["paper"] else None
            p = f"{paper:6.2f}" if paper is not None else "     -"
            dp = f"{c['simulation'][key] - paper:+9.3f}" if paper is not None else "        -"
            rows.append(f"{case if axis == 'lat' else '':9s} | {axis} | {p} | {c['analytic'][key]:7.3f} | "
                        f"{c['simulation'][key]:7.3f} | {c['simulation'][key] - c['analytic'][key]:+9.4f} | {dp}")
    return "\n".join(rows)


def write_fig3(results: Mapping[str, BatchResult], directory: str | Path) -> list[str | Path]:
    """PNGs like Figure 3a-h: one per case, plus a grid of all of them."""
    import matplotlib.pyplot as plt

    from . import plots
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for case, res in results.items():
        paths.append(plots.plot_errors(directory / f"fig3_{case}.png", res.t, res.lat_err_nmi, res.lon_err_nmi,
                                       analytic=(res.analytic_lat_nmi, res.analytic_lon_nmi),
                                       title=f"Single error {case} (Fig. 3 style), L = {LATITUDE_DEG} deg"))
    fig, axes = plt.subplots(len(results), 2, figsize=(11, 2.0 * len(results)), sharex=True)
    for row, (case, res) in zip(axes, results.items(), strict=True):
        h = res.t / units.HOUR
        for ax, sim, ana, name in ((row[0], res.lat_err_nmi, res.analytic_lat_nmi, "lat"),
                                   (row[1], res.lon_err_nmi, res.analytic_lon_nmi, "lon")):
            ax.plot(h, sim, lw=1, label="simulation")
            ax.plot(h, ana, "--", lw=0.8, label="Eq. (14)")
            ax.set_ylabel(f"{case} {name} [nmi]", fontsize=8)
            ax.grid(True, alpha=0.3)
    axes[0][0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time [h]")
    fig.tight_layout()
    grid = directory / "fig3.png"
    fig.savefig(grid, dpi=90)
    plt.close(fig)
    return [*paths, grid]


def table1_check(results: Mapping[str, BatchResult]) -> list[dict[str, Any]]:
    """Fit each Table-1 law to the simulation: k = <sim, law> / <law, law>; expect k = error magnitude."""
    rows = []
    for term in TABLE1_TERMS:
        res = results[term]
        L = res.scenario.trajectory.L0
        dL, dE = analytic.table1_law(term, res.t, L)
        lat_law, lon_law = analytic.to_nmile(dL, dE, L)
        entry: dict[str, Any] = {"term": term, "lat_law": analytic.TABLE1[term][0], "lon_law": analytic.TABLE1[term][1]}
        for name, sim, law in (("lat", res.lat_err_nmi, lat_law), ("lon", res.lon_err_nmi, lon_law)):
            if np.allclose(law, 0.0):
                entry[f"{name}_ratio"] = None
                entry[f"{name}_residual_nmi"] = float(np.max(np.abs(sim)))
            else:
                k = float(np.dot(sim, law) / np.dot(law, law))
                entry[f"{name}_ratio"] = k / _MAGNITUDE[term]
                entry[f"{name}_residual_nmi"] = float(np.max(np.abs(sim - k * law)))
        rows.append(entry)
    return rows


def format_table1(rows: Iterable[Mapping[str, Any]]) -> str:
    lines = ["Table 1 error laws (w = omega_ie), checked against 168-h single-error simulations:",
             "fitted amplitude / configured error (1.000 = the law holds), and max residual [nmile]",
             f"{'term':9s} | {'latitude law':18s} | {'longitude law':20s} | {'lat fit':>8s} | "
             f"{'lon fit':>8s} | {'lat res':>8s} | {'lon res':>8s}"]
    for r in rows:
        lf = f"{r['lat_ratio']:8.4f}" if r["lat_ratio"] is not None else "       -"
        of = f"{r['lon_ratio']:8.4f}" if r["lon_ratio"] is not None else "       -"
        lines.append(f"{r['term']:9s} | {r['lat_law']:18s} | {r['lon_law']:20s} | {lf} | {of} | "
                     f"{r['lat_residual_nmi']:8.4f} | {r['lon_residual_nmi']:8.4f}")
    return "\n".join(lines)


def write_json(obj: Any, path: str | Path) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(obj, indent=2))
