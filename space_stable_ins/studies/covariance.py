"""Covariance analysis: the linear error model of Eq. (9) (core/covariance.py) propagated as a covariance
(the fast answer), in nmile at uniform output times, against the Monte Carlo.
"""

import time

import numpy as np

from ..core import units
from ..core.covariance import (
    N_STATES,
    R_,
    Propagator,
    horizontal_covariances,
    lat_east_matrix,
    sigmas_and_correlation,
    system,
)
from ..core.scenario import Scenario

__all__ = ["compare", "format_comparison", "joint_epoch_covariance", "propagate", "run_covariance", "system"]


def _uniform_step(t: np.ndarray) -> float:
    dt = float(t[0])
    if not np.allclose(np.diff(t), dt, rtol=1e-9, atol=1e-6):
        raise ValueError("covariance.propagate needs uniform times dt, 2 dt, ...")
    return dt


def propagate(scn: Scenario, t: np.ndarray, draw: str = "normal") -> dict:
    """1-sigma latitude / east envelopes (nmile) of the linear model at the uniform times ``t`` (s)."""
    t = np.asarray(t, float)
    t0 = time.perf_counter()
    lat, lon, rho = sigmas_and_correlation(horizontal_covariances(scn, _uniform_step(t), len(t), draw))
    return {"t_s": t, "lat_sigma": units.to_nmile(lat), "lon_sigma": units.to_nmile(lon),
            "radial_rms": units.to_nmile(np.hypot(lat, lon)), "lat_lon_corr": rho,
            "seconds": time.perf_counter() - t0}


def joint_epoch_covariance(scn: Scenario, t: np.ndarray, epochs: list, draw: str = "normal") -> np.ndarray:
    """Joint covariance (nmile^2, 2K x 2K; order latitude, east per epoch) of the errors at ``t[epochs]``
    (K ascending indices into the uniform times ``t``): Cov(x_j, x_i) = Phi^(j - i) P_i for i <= j, since
    the process noise after t_i is independent of x(t_i)."""
    epochs = list(epochs)
    t = np.asarray(t, float)
    prop = Propagator(scn, draw)
    dt = _uniform_step(t)
    Phi = prop.transition(dt)[0]
    kept = [P for k, P in enumerate(prop.steps(dt, epochs[-1] + 1)) if k in epochs]
    H = np.zeros((2, N_STATES))
    H[:, R_] = units.to_nmile(lat_east_matrix(scn))
    out = np.zeros((2 * len(epochs), 2 * len(epochs)))
    for i, (ki, Pi) in enumerate(zip(epochs, kept, strict=True)):
        for j in range(i, len(epochs)):
            block = H @ np.linalg.matrix_power(Phi, epochs[j] - ki) @ Pi @ H.T
            out[2 * j:2 * j + 2, 2 * i:2 * i + 2] = block
            out[2 * i:2 * i + 2, 2 * j:2 * j + 2] = block.T
    return out


def compare(mc_result: dict, cov: dict, lat: np.ndarray | None = None, lon: np.ndarray | None = None,
            skip_h: float = 1.0) -> dict:
    """Monte Carlo 1-sigma vs covariance 1-sigma over time, in units of the sampling error of a sigma
    (diagnostics: their maximum over ~1,000 correlated times is no test), and, given the runs' errors
    ``lat``, ``lon`` (N, n) nmile, the verdict of studies.agreement (known false-alarm rate)."""
    n = mc_result["runs"]
    se = 1.0 / np.sqrt(2.0 * max(n - 1, 1))          # relative standard error of a sample std (normal)
    t = np.asarray(mc_result["t_s"])
    keep = t >= min(skip_h * units.HOUR, 0.5 * t[-1])     # sigmas start at zero: skip the first hour
    out = {"runs": n, "relative_sampling_error_of_sigma": se, "covariance_seconds": cov["seconds"]}
    for key in ("lat", "lon"):
        mc = np.asarray(mc_result["stats"][f"{key}_std"])[keep]
        cv = np.asarray(cov[f"{key}_sigma"])[keep]
        ratio = mc / cv
        out[f"{key}_ratio_mean"] = float(np.mean(ratio))
        out[f"{key}_ratio_min"] = float(np.min(ratio))
        out[f"{key}_ratio_max"] = float(np.max(ratio))
        out[f"{key}_max_abs_dev_in_se"] = float(np.max(np.abs(ratio - 1.0)) / se)
        out[f"{key}_final_ratio"] = float(ratio[-1])
        mean = np.asarray(mc_result["stats"][f"{key}_mean"])[keep]
        out[f"{key}_max_abs_mean_in_se"] = float(np.max(np.abs(mean) / (cv / np.sqrt(n))))
    if lat is not None and lon is not None:
        from . import agreement
        out["agreement"] = agreement.check(t, lat, lon, cov)
    return out


def format_comparison(c: dict) -> str:
    text = (f"covariance ({c['covariance_seconds']:.2f} s) vs Monte Carlo ({c['runs']} runs, sampling error of a "
            f"sigma {100 * c['relative_sampling_error_of_sigma']:.1f} %): sigma ratio MC/cov latitude "
            f"{c['lat_ratio_min']:.3f}..{c['lat_ratio_max']:.3f}, east "
            f"{c['lon_ratio_min']:.3f}..{c['lon_ratio_max']:.3f} over time")
    if "agreement" in c:
        from . import agreement
        text += "\n" + agreement.format_verdict(c["agreement"])
    return text


def run_covariance(scn: Scenario, hours: float | None = None, step_s: float | None = None,
                   draw: str = "normal") -> tuple:
    """Covariance study of a scenario (kind "covariance")."""
    if hours is not None:
        scn = scn.with_changes(duration_h=float(hours))
    step = float(step_s or scn.output_interval)
    t = np.arange(1, round(scn.duration / step) + 1) * step
    cov = propagate(scn, t, draw)
    hours_ = t / units.HOUR
    marks = sorted(set(np.searchsorted(hours_, np.arange(24.0, hours_[-1] + 1e-9, 24.0)).tolist()) | {len(t) - 1})
    rows = [{"time_h": round(float(hours_[min(i, len(t) - 1)]), 3),
             "lat_sigma_nmi": float(cov["lat_sigma"][min(i, len(t) - 1)]),
             "lon_sigma_nmi": float(cov["lon_sigma"][min(i, len(t) - 1)]),
             "radial_rms_nmi": float(cov["radial_rms"][min(i, len(t) - 1)])} for i in marks]
    return {"kind": "covariance", "scenario": scn.name, "hours": scn.duration / units.HOUR, "draw": draw,
            "errors": scn.raw.get("errors") or {},
            "seconds": cov["seconds"], "t_s": t.tolist(),
            "lat_sigma": cov["lat_sigma"].tolist(), "lon_sigma": cov["lon_sigma"].tolist(),
            "radial_rms": cov["radial_rms"].tolist(), "rows": rows, "plots": []}, cov
