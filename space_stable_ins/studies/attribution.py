"""Error attribution: a run's position error split into the contribution of each error source.

Method ``sim``: every non-zero source of the scenario alone through the batch
engine, with the same seed (the random streams do not depend on which
channels are switched on, so each single-source run holds exactly that
source's share of the full run's realisation); the residual full - sum of
parts is what does not superpose: the geometric nonlinearity of the
mechanization, of relative order |dr| / R (0.05 % of the paper budget's
3.6 nmile in 168 h).  Method ``eq14``: the constant terms through Eq. (12)/(14)
instead; the residual then holds everything Eq. (14) leaves out (random
terms, Schuler oscillations, couplings).

Shares add up: with e the full error and c_i the parts, sum_t |e|^2 =
sum_i sum_t c_i . e + sum_t r . e, so share_i = sum_t c_i . e / sum_t |e|^2
("which term eats the budget"; a negative share cancels others).
"""

import copy
from collections.abc import Callable
from typing import Any

import numpy as np

from ..core import analytic, batch, scenario, sensors, units

_AXES = "xyz"
_MIS = ("xy", "xz", "yx", "yz", "zx", "zy")
_RANDOM = (("gyro", "arw_deg_sqrt_h", "gyro_arw"), ("gyro", "bias_instability_deg_h", "gyro_bias_instability"),
           ("gyro", "rrw_deg_h_sqrt_h", "gyro_rrw"), ("accel", "vrw_ug_sqrt_hz", "accel_vrw"),
           ("accel", "bias_instability_ug", "accel_bias_instability"), ("accel", "rrw_ug_sqrt_s", "accel_rrw"))
_KEEP = ("bias_instability_tau_s",)
_NAMES = {("gyro", "bias_deg_h"): "eps_", ("gyro", "scale_factor_ppm"): "dS_",
          ("accel", "bias_ug"): "acc_", ("accel", "scale_factor_ppm"): "acc_sf_"}


def _vec(value):
    return np.broadcast_to(np.asarray(value, float), (3,))


def _base(raw_errors):
    """An errors mapping with every source off (input model and time constants kept)."""
    base = {"input_model": raw_errors.get("input_model", "paper"), "gyro": {}, "accel": {}}
    for sec in ("gyro", "accel"):
        for key in _KEEP:
            if key in (raw_errors.get(sec) or {}):
                base[sec][key] = raw_errors[sec][key]
    return base


def sources(raw_errors: dict | None) -> dict[str, dict]:
    """{source name: single-source errors mapping} for every non-zero source of ``raw_errors``."""
    raw_errors = raw_errors or {}
    out = {}
    for (sec, key), prefix in _NAMES.items():
        val = (raw_errors.get(sec) or {}).get(key)
        if val is None:
            continue
        for i, v in enumerate(_vec(val)):
            if v != 0.0:
                e = _base(raw_errors)
                e[sec][key] = [v if j == i else 0.0 for j in range(3)]
                out[f"{prefix}{_AXES[i]}"] = e
    for sec, prefix in (("gyro", "alpha_"), ("accel", "acc_mis_")):
        for k, v in ((raw_errors.get(sec) or {}).get("misalignment_arcsec") or {}).items():
            if v:
                e = _base(raw_errors)
                e[sec]["misalignment_arcsec"] = {k: v}
                out[f"{prefix}{k}"] = e
    if "initial_attitude_arcsec" in raw_errors:
        for i, v in enumerate(_vec(raw_errors["initial_attitude_arcsec"])):
            if v != 0.0:
                e = _base(raw_errors)
                e["initial_attitude_arcsec"] = [v if j == i else 0.0 for j in range(3)]
                out[f"psi_{_AXES[i]}"] = e
    for sec, key, name in _RANDOM:
        val = (raw_errors.get(sec) or {}).get(key)
        if val is not None and np.any(_vec(val) != 0.0):
            e = _base(raw_errors)
            e[sec][key] = copy.deepcopy(val)
            out[name] = e
    return out


def _eq12_part(scn, errors_raw, t):
    from ..core import errors as errmod
    m = errmod.from_config(errors_raw)
    L = scn.trajectory.L0
    dL, dE = analytic.position_error(t, L, psi0=m.psi0, d_omega=sensors.drift_rate(m), d_f=m.accel.bias)
    return np.stack(analytic.to_nmile(dL, dE, L, scn.trajectory.h0))


def attribute(scn: scenario.Scenario, method: str = "sim", full: tuple | None = None,
              progress: Callable[[float], None] | None = None) -> tuple[dict, np.ndarray, dict, np.ndarray, np.ndarray]:
    """Split the position error of scenario ``scn``; ``full`` = (t, lat, lon) of a recorded run, else batch.run.

    Returns a JSON-ready dict (kind "attribution") and the parts {name: (2, n)}.
    """
    if method not in ("sim", "eq14"):
        raise ValueError(f"method {method!r}: use sim or eq14")
    raw_errors = scn.raw.get("errors") or {}
    src = sources(raw_errors)
    if scn.replay:
        src["replay"] = _base(raw_errors)
    n_jobs = len(src) + 1
    ref = batch.run(scn)
    t = ref.t
    if full is None:
        e_full = np.stack([ref.lat_err_nmi, ref.lon_err_nmi])
        full_from = "batch engine"
    else:
        tf, lat, lon = full
        if tf[-1] < t[-1] - 1e-6:
            t_keep = t <= tf[-1] + 1e-6
            t = t[t_keep]
        e_full = np.stack([np.interp(t, tf, lat), np.interp(t, tf, lon)])
        full_from = "recorded run"
    if progress:
        progress(1 / n_jobs)
    parts = {}
    for k, (name, errs) in enumerate(src.items(), 2):
        replay = scn.replay if name == "replay" else None
        single = scn.with_changes(errors=errs, replay=replay)
        if method == "eq14" and name not in ("replay",) and not name.startswith(("gyro_", "accel_")):
            parts[name] = _eq12_part(scn, errs, t)
        else:
            r = batch.run(single)
            parts[name] = np.stack([r.lat_err_nmi, r.lon_err_nmi])[:, :len(t)]
        if progress:
            progress(k / n_jobs)
    total = sum(parts.values()) if parts else np.zeros_like(e_full)
    residual = e_full - total
    ms = float(np.sum(e_full ** 2))
    radial_full = np.hypot(*e_full)
    rows: list[dict[str, Any]] = []
    for name, c in parts.items():
        rows.append({"source": name, "share_of_ms_radial": float(np.sum(c * e_full) / ms) if ms > 0 else 0.0,
                     "max_lat_nmi": float(np.max(np.abs(c[0]))), "max_lon_nmi": float(np.max(np.abs(c[1]))),
                     "max_radial_nmi": float(np.max(np.hypot(*c))),
                     "final_lat_nmi": float(c[0, -1]), "final_lon_nmi": float(c[1, -1])})
    rows.sort(key=lambda r: -r["share_of_ms_radial"])
    res_share = float(np.sum(residual * e_full) / ms) if ms > 0 else 0.0
    rows.append({"source": "residual", "share_of_ms_radial": res_share,
                 "max_lat_nmi": float(np.max(np.abs(residual[0]))), "max_lon_nmi": float(np.max(np.abs(residual[1]))),
                 "max_radial_nmi": float(np.max(np.hypot(*residual))),
                 "final_lat_nmi": float(residual[0, -1]), "final_lon_nmi": float(residual[1, -1])})
    result = {"kind": "attribution", "scenario": scn.name, "method": method, "full_from": full_from,
              "errors": scn.raw.get("errors") or {}, "seed": scn.seed,
              "hours": float(t[-1] / units.HOUR), "max_radial_full_nmi": float(np.max(radial_full)),
              "final_radial_full_nmi": float(radial_full[-1]),
              "residual_max_radial_nmi": float(np.max(np.hypot(*residual))),
              "residual_relative": float(np.max(np.hypot(*residual)) / max(np.max(radial_full), 1e-300)),
              "sum_of_shares": float(sum(r["share_of_ms_radial"] for r in rows)),
              "rows": rows, "plots": []}
    return result, t, parts, e_full, residual


def format_table(res: dict) -> str:
    lines = [f"Attribution of {res['scenario']} ({res['method']}; full run from the {res['full_from']}, "
             f"{res['hours']:g} h, max radial {res['max_radial_full_nmi']:.4f} nmile): which term eats the budget",
             f"{'source':24s} {'share':>8s} {'max lat':>9s} {'max east':>9s} {'max rad':>9s}  [nmile]"]
    for r in res["rows"]:
        lines.append(f"{r['source']:24s} {100 * r['share_of_ms_radial']:7.2f}% {r['max_lat_nmi']:9.4g} "
                     f"{r['max_lon_nmi']:9.4g} {r['max_radial_nmi']:9.4g}")
    lines.append(f"parts add up to the full run: residual max {res['residual_max_radial_nmi']:.3g} nmile "
                 f"({100 * res['residual_relative']:.3g} % of the max radial error); shares sum to "
                 f"{100 * res['sum_of_shares']:.2f} %")
    return "\n".join(lines)
