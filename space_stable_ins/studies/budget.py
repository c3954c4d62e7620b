"""Requirement allocation: which error magnitudes meet "N nmile in D days".

Every term's error is linear in its magnitude, so Eq. (12)/(14) give a
sensitivity k_i (max radial error over the mission per users' unit) and the
single-term limit target / k_i.  Each limit is checked by a batch simulation
(the engine is linear in the term too, so one run gives the simulated limit
exactly; accelerometer biases and initial tilts also excite the undamped
Schuler oscillation that Eq. (12) omits, so their simulated limits are lower).

Allocation of all terms together:
* worst case (signs aligned): x_i = limit_i / N; by the triangle inequality
  the error stays below the target whatever the signs;
* root-sum-square: x_i = limit_i / sqrt(N); sum (k_i x_i)^2 = target^2, a
  statistical allocation for independent terms of random sign - it can exceed
  the target for unlucky signs (we count how often).
The paper's requirement set (0.0001 deg/h, 1 ppm, 2 arcsec, 1 ug) is judged
against both, and over all the signs the paper leaves open.
"""

import itertools
from collections.abc import Callable, Iterable, Sequence
from typing import Any, cast

import numpy as np

from ..core import batch, scenario, units
from . import terms as T

DEFAULT_TERMS = T.GYRO_TERMS + T.ACCEL_TERMS + T.ATTITUDE_TERMS
SWEEP_DEFAULT = tuple(float(x) for x in range(0, 86, 5))


def time_grid(hours: float, step_s: float = 60.0) -> np.ndarray:
    return np.arange(0.0, hours * units.HOUR + 0.5 * step_s, step_s)


def max_radial(resp: np.ndarray, values: np.ndarray | list[float]) -> float:
    """Max over time of the radial error of sum_i values_i * resp_i; resp (n, 2, nt)."""
    e = np.tensordot(np.asarray(values, float), resp, axes=1)
    return float(np.max(np.hypot(e[0], e[1])))


def sensitivities(names: Sequence[str], hours: float, lat_deg: float, step_s: float = 60.0) -> dict[str, float]:
    """k_i: max radial error (nmile) over [0, hours] per users' unit of each term (Eq. 12/14)."""
    resp = T.response_matrix(names, time_grid(hours, step_s), np.radians(lat_deg))
    return {n: float(np.max(np.hypot(r[0], r[1]))) for n, r in zip(names, resp, strict=True)}


def sign_range(names: Sequence[str], values: Sequence[float], hours: float, lat_deg: float,
               step_s: float = 300.0) -> dict[str, Any]:
    """Min and max over all sign combinations of the max radial error (nmile); also the argmin/argmax signs.

    The overall sign does not change the radial error, so the first term's sign is fixed.
    """
    resp = T.response_matrix(names, time_grid(hours, step_s), np.radians(lat_deg))
    scaled = resp * np.asarray(values, float)[:, None, None]
    signs = np.array([(1, *s) for s in itertools.product((1, -1), repeat=len(names) - 1)], float)
    worst = np.empty(len(signs))
    for i in range(0, len(signs), 256):
        e = np.einsum("sn,nkt->skt", signs[i:i + 256], scaled)
        worst[i:i + 256] = np.max(np.hypot(e[:, 0], e[:, 1]), axis=1)
    lo, hi = int(np.argmin(worst)), int(np.argmax(worst))
    return {"min_nmi": float(worst[lo]), "max_nmi": float(worst[hi]),
            "signs_min": dict(zip(names, signs[lo].astype(int).tolist(), strict=True)),
            "signs_max": dict(zip(names, signs[hi].astype(int).tolist(), strict=True)),
            "fraction_of_signs": lambda target: float(np.mean(worst <= target)),
            "all_positive_nmi": float(worst[0])}


def check_scenario(values: dict[str, float], hours: float, lat_deg: float,
                   nav_rate: float = 10.0) -> scenario.Scenario:
    """The batch scenario of a budget check: still vehicle at the surface, no horizontal damping (paper)."""
    return scenario.from_mapping({
        "name": "budget_check", "start": {"latitude_deg": float(lat_deg), "longitude_deg": 116.3, "altitude_m": 0.0},
        "duration_h": float(hours), "imu_rate_hz": 200.0, "nav_rate_hz": float(nav_rate),
        "output_interval_s": 60.0, "errors": T.errors_mapping(values)})


def simulate_max_radial(values: dict[str, float], hours: float, lat_deg: float, nav_rate: float = 10.0) -> float:
    res = batch.run(check_scenario(values, hours, lat_deg, nav_rate))
    return float(np.max(np.hypot(res.lat_err_nmi, res.lon_err_nmi)))


def run_budget(target_nmi: float = 1.0, days: float = 7.0, lat_deg: float = 40.0,
               names: Sequence[str] = DEFAULT_TERMS, check: bool = True, nav_rate: float = 10.0,
               progress: Callable[[float], None] | None = None) -> dict:
    """The full requirement allocation at one latitude; returns a JSON-ready dict (kind "budget")."""
    if not target_nmi > 0 or not days > 0:
        raise ValueError("target and days must be > 0")
    hours = 24.0 * days
    names = tuple(names)
    k = sensitivities(names, hours, lat_deg)
    limits_eq = {n: target_nmi / k[n] for n in names}
    n_checks = len(names) + 2 if check else 0
    done = 0
    rows: list[dict[str, Any]] = []
    limits: dict[str, float] = {}
    for n in names:
        term = T.TERMS[n]
        row: dict[str, Any] = {"term": n, "unit": term.unit, "nmi_per_unit_eq14": k[n], "limit_eq14": limits_eq[n]}
        if check:
            sim = simulate_max_radial({n: limits_eq[n]}, hours, lat_deg, nav_rate)
            done += 1
            if progress:
                progress(done / n_checks)
            row["sim_max_radial_at_limit_nmi"] = sim
            row["limit_simulated"] = limits_eq[n] * target_nmi / sim
            limits[n] = row["limit_simulated"]
        else:
            limits[n] = limits_eq[n]
        row["limit"] = limits[n]
        if term.paper is not None:
            alone = k[n] * term.paper
            row.update(paper=term.paper, paper_alone_nmi_eq14=alone, limit_over_paper=limits[n] / term.paper,
                       paper_holds_alone=bool(term.paper <= limits[n]))
        rows.append(row)
    N = len(names)
    alloc_wc = {n: limits[n] / N for n in names}
    alloc_rss = {n: limits[n] / np.sqrt(N) for n in names}
    vals_rss = [alloc_rss[n] for n in names]
    rss_signs = sign_range(names, vals_rss, hours, lat_deg)
    wc_signs = sign_range(names, [alloc_wc[n] for n in names], hours, lat_deg)
    for row in rows:
        n = row["term"]
        row["alloc_worst_case"] = alloc_wc[n]
        row["alloc_rss"] = alloc_rss[n]
        if "paper" in row:
            row["paper_holds_worst_case"] = bool(row["paper"] <= alloc_wc[n])
            row["paper_holds_rss"] = bool(row["paper"] <= alloc_rss[n])
    # the paper's combined set: its magnitudes with every sign it leaves open
    pnames = T.PAPER_SET
    pvals = cast(list[float], [T.TERMS[n].paper for n in pnames])     # every term of the set has its value
    prange = sign_range(pnames, pvals, hours, lat_deg)
    paper_set = {"terms": dict(zip(pnames, pvals, strict=True)),
                 "max_radial_nmi_range": [prange["min_nmi"], prange["max_nmi"]],
                 "all_positive_nmi_eq14": prange["all_positive_nmi"], "signs_min": prange["signs_min"],
                 "signs_max": prange["signs_max"],
                 "fraction_of_signs_meeting_target": prange["fraction_of_signs"](target_nmi),
                 "scale_to_meet_target_every_sign": target_nmi / prange["max_nmi"]}
    if check:
        for key, signs in (("sim_min_nmi", prange["signs_min"]), ("sim_max_nmi", prange["signs_max"])):
            paper_set[key] = simulate_max_radial({n: s * T.TERMS[n].paper for n, s in signs.items()},
                                                 hours, lat_deg, nav_rate)
            done += 1
            if progress:
                progress(done / n_checks)
        paper_set["max_radial_nmi_range_simulated"] = [paper_set["sim_min_nmi"], paper_set["sim_max_nmi"]]
    return {
        "kind": "budget", "target_nmi": target_nmi, "days": days, "hours": hours, "latitude_deg": lat_deg,
        "checked_by_simulation": bool(check), "nav_rate_hz": nav_rate,
        "units": {n: T.TERMS[n].unit for n in names},
        "single_term_limits": limits, "single_term_limits_eq14": limits_eq,
        "allocation": {
            "worst_case": {"method": "signs aligned: x_i = limit_i / N, sum k_i x_i = target (guaranteed)",
                           "values": alloc_wc, "max_radial_nmi_over_signs": wc_signs["max_nmi"]},
            "rss": {"method": "root-sum-square: x_i = limit_i / sqrt(N), sum (k_i x_i)^2 = target^2 "
                              "(independent random signs; not guaranteed)",
                    "values": alloc_rss, "max_radial_nmi_over_signs": rss_signs["max_nmi"],
                    "min_radial_nmi_over_signs": rss_signs["min_nmi"],
                    "fraction_of_signs_meeting_target": rss_signs["fraction_of_signs"](target_nmi)}},
        "paper_set": paper_set,
        "rows": rows, "plots": [],
    }


def latitude_sweep(target_nmi: float, days: float, lats: Iterable[float],
                   names: Sequence[str] = DEFAULT_TERMS) -> dict[str, list[float]]:
    """Eq. (12)/(14) single-term limits at every latitude: {"latitudes": [...], term: [limits]}."""
    hours = 24.0 * days
    out = {"latitudes": [float(x) for x in lats]}
    for lat in lats:
        k = sensitivities(names, hours, lat)
        for n in names:
            out.setdefault(n, []).append(target_nmi / k[n] if k[n] > 0 else float("inf"))
    return out


def verdicts(result: dict) -> list[str]:
    """Plain sentences, with numbers, on where the paper's requirements hold and where they do not."""
    lines = []
    tgt, d = result["target_nmi"], result["days"]
    for row in result["rows"]:
        if "paper" not in row:
            continue
        alone = "holds alone" if row["paper_holds_alone"] else "does NOT hold even alone"
        lines.append(f"{row['term']}: paper {row['paper']:g} {row['unit']} gives {row['paper_alone_nmi_eq14']:.3f} "
                     f"nmile alone; limit {row['limit']:.4g} {row['unit']} ({row['limit_over_paper']:.2f}x the paper) "
                     f"-> {alone}; in the worst-case allocation ({row['alloc_worst_case']:.3g}) it "
                     f"{'holds' if row['paper_holds_worst_case'] else 'does not hold'}, in the RSS allocation "
                     f"({row['alloc_rss']:.3g}) it {'holds' if row['paper_holds_rss'] else 'does not hold'}")
    ps = result["paper_set"]
    lo, hi = ps["max_radial_nmi_range"]
    lines.append(f"paper set combined: max radial error over {d:g} days {lo:.2f} .. {hi:.2f} nmile over the open "
                 f"signs ({100 * ps['fraction_of_signs_meeting_target']:.0f} % of sign combinations meet {tgt:g} "
                 f"nmile); all positive {ps['all_positive_nmi_eq14']:.2f} nmile; scale every term by "
                 f"{ps['scale_to_meet_target_every_sign']:.3f} to meet {tgt:g} nmile whatever the signs")
    return lines


def format_table(result: dict) -> str:
    hdr = (f"Requirement allocation: {result['target_nmi']:g} nmile in {result['days']:g} days at "
           f"{result['latitude_deg']:g} deg (max radial error, Eq. 12/14"
           f"{', each limit checked by a batch simulation' if result['checked_by_simulation'] else ''})")
    cols = f"{'term':9s} {'unit':7s} {'paper':>8s} {'limit Eq14':>11s} {'limit sim':>11s} " \
           f"{'sim@lim':>8s} {'worst-case':>11s} {'RSS':>11s}"
    lines = [hdr, cols]
    for r in result["rows"]:
        paper = f"{r['paper']:8.4g}" if "paper" in r else "       -"
        sim = f"{r['limit_simulated']:11.4g}" if "limit_simulated" in r else "          -"
        at = f"{r['sim_max_radial_at_limit_nmi']:8.3f}" if "sim_max_radial_at_limit_nmi" in r else "       -"
        lines.append(f"{r['term']:9s} {r['unit']:7s} {paper} {r['limit_eq14']:11.4g} {sim} {at} "
                     f"{r['alloc_worst_case']:11.4g} {r['alloc_rss']:11.4g}")
    a = result["allocation"]
    lines.append(f"worst case = {a['worst_case']['method']}; over all signs its max radial error is "
                 f"{a['worst_case']['max_radial_nmi_over_signs']:.3f} nmile")
    lines.append(f"RSS = {a['rss']['method']}; over all signs {a['rss']['min_radial_nmi_over_signs']:.3f} .. "
                 f"{a['rss']['max_radial_nmi_over_signs']:.3f} nmile, "
                 f"{100 * a['rss']['fraction_of_signs_meeting_target']:.0f} % of sign combinations meet the target")
    return "\n".join(lines + verdicts(result))
