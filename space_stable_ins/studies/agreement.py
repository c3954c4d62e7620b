"""Monte Carlo against the covariance analysis: one verdict with a known false-alarm rate.

Null hypothesis: the N runs are independent draws of a zero-mean Gaussian
(latitude, east) error whose 2 x 2 covariance at time t is the covariance
analysis' P(t).  At K epochs spread evenly from ``skip_s`` to the end
(default 4: with 12 h and skip_s 1 h, at 3.75, 6.5, 9.25 and 12 h), the
statistic

    T_j = sum_i e_i(t_j)^T P(t_j)^-1 e_i(t_j)

is chi-square with 2N degrees of freedom under the null (N r with a rank-r
P), whatever the correlation in time.  Each epoch is tested two-sided at
alpha / K; by Bonferroni's inequality the chance of any false alarm is then
<= alpha (default 1 %) for any correlation between the epochs.  Measured
(test_agreement.py, 20,000 null trials of 200 runs drawn from the exact joint
law of full_random's errors at the epochs): 0.66 %; a sigma 15 % off is found
in 97 % of the trials.  The earlier criterion, the largest of the sigma
deviations over all output times against 3 standard errors, false-alarms in
7 % of null trials on 48 and 10 % on 144 of a 12-h run's 720 times (more on
longer runs): the maximum over many correlated times is no 3-sigma test.
T_j tests the second moment about zero, so a wrong sigma, a wrong latitude /
east correlation and a mean (bias) all move it; sqrt(T_j / 2N), the RMS of
the normalised errors (1 under the null), says by how much.
"""

import math

import numpy as np
from scipy.stats import chi2

from ..core import units

DEFAULT_ALPHA = 0.01
DEFAULT_EPOCHS = 4


def epoch_indices(t: np.ndarray, epochs: int = DEFAULT_EPOCHS, skip_s: float = units.HOUR) -> list:
    """K indices into the uniform times ``t``: evenly spaced from ``skip_s`` (at most half the run) to the end."""
    t = np.asarray(t, float)
    start = min(skip_s, 0.5 * t[-1])
    targets = start + (t[-1] - start) * np.arange(1, epochs + 1) / epochs
    idx = sorted(set(int(i) for i in np.clip(np.searchsorted(t, targets - 1e-9), 0, len(t) - 1)))
    return idx


def epoch_covariances(cov: dict, idx: list) -> np.ndarray:
    """The covariance analysis' 2 x 2 (latitude, east) covariance (nmile^2) at the indices ``idx``."""
    sl, so, rho = (np.asarray(cov[k], float)[idx] for k in ("lat_sigma", "lon_sigma", "lat_lon_corr"))
    return np.stack([np.stack([sl * sl, rho * sl * so], -1), np.stack([rho * sl * so, so * so], -1)], -2)


def statistics(errors: np.ndarray, P: np.ndarray) -> tuple:
    """Chi-square statistic and degrees of freedom per epoch.

    errors (..., N, K, 2) nmile (latitude, east), P (K, 2, 2): T (..., K), dof (K,).  A singular P (one
    error channel) is used on its range, with that rank's degrees of freedom."""
    vals, vecs = np.linalg.eigh(P)
    keep = vals > 1e-12 * np.max(vals, axis=-1, keepdims=True)
    inv = np.where(keep, 1.0 / np.where(keep, vals, 1.0), 0.0)
    W = np.einsum("kai,ki,kbi->kab", vecs, inv, vecs)                  # P^-1 on P's range
    a, b = errors[..., 0], errors[..., 1]                              # (..., N, K)
    T = W[:, 0, 0] * np.sum(a * a, -2) + 2.0 * W[:, 0, 1] * np.sum(a * b, -2) + W[:, 1, 1] * np.sum(b * b, -2)
    return T, errors.shape[-3] * keep.sum(-1)


def p_values(T: np.ndarray, dof: np.ndarray) -> np.ndarray:
    """Two-sided p-value of T against chi-square(dof)."""
    return np.minimum(1.0, 2.0 * np.minimum(chi2.cdf(T, dof), chi2.sf(T, dof)))


def rejects(errors: np.ndarray, P: np.ndarray, alpha: float = DEFAULT_ALPHA) -> np.ndarray:
    """True where any epoch's p-value is below alpha / K (errors (..., N, K, 2)): the verdict of :func:`check`."""
    T, dof = statistics(errors, P)
    return np.any(p_values(T, dof) < alpha / P.shape[0], axis=-1)


def check(t: np.ndarray, lat: np.ndarray, lon: np.ndarray, cov: dict, alpha: float = DEFAULT_ALPHA,
          epochs: int = DEFAULT_EPOCHS, skip_s: float = units.HOUR) -> dict:
    """The verdict for Monte Carlo runs lat, lon (N, n) nmile at times ``t`` against ``cov``
    (covariance.propagate at the same times): a JSON-ready dict with ``agree`` and the reason in words."""
    lat, lon = np.asarray(lat, float), np.asarray(lon, float)
    if len(cov["lat_sigma"]) != lat.shape[1]:
        raise ValueError("agreement: the covariance is not on the Monte Carlo's time grid")
    idx = epoch_indices(t, epochs, skip_s)
    P = epoch_covariances(cov, idx)
    errors = np.stack([lat[:, idx], lon[:, idx]], -1)
    T, dof = statistics(errors, P)
    p = p_values(T, dof)
    level = alpha / len(idx)
    n = lat.shape[0]
    rows = []
    for j, i in enumerate(idx):
        rows.append({"time_h": float(t[i] / units.HOUR), "statistic": float(T[j]), "dof": int(dof[j]),
                     "spread_ratio": float(math.sqrt(T[j] / dof[j])),
                     "lat_sigma_ratio": float(np.sqrt(np.mean(lat[:, i] ** 2)) / math.sqrt(P[j, 0, 0])),
                     "east_sigma_ratio": float(np.sqrt(np.mean(lon[:, i] ** 2)) / math.sqrt(P[j, 1, 1])),
                     "p_value": float(p[j]), "rejected": bool(p[j] < level)})
    agree = not any(r["rejected"] for r in rows)
    return {"agree": agree, "alpha": alpha, "epochs": len(idx), "level_per_epoch": level, "runs": n,
            "method": f"chi-square of the {n} runs' (latitude, east) errors against the covariance at "
                      f"{len(idx)} epochs, each tested two-sided at {100 * level:.3g} % (Bonferroni): "
                      f"false-alarm probability <= {100 * alpha:g} % whatever the time correlation",
            "verdict": describe(agree, rows, alpha, level, n), "rows": rows}


def describe(agree: bool, rows: list, alpha: float, level: float, n: int) -> str:
    """The verdict in words."""
    when = ", ".join(f"{r['time_h']:.3g}" for r in rows)
    worst = min(rows, key=lambda r: r["p_value"])
    if agree:
        return (f"Monte Carlo and covariance agree: at each of the {len(rows)} epochs ({when} h) the spread of the "
                f"{n} runs about zero is what the covariance predicts (spread ratio "
                f"{min(r['spread_ratio'] for r in rows):.3f} ... {max(r['spread_ratio'] for r in rows):.3f}; "
                f"smallest two-sided p-value {worst['p_value']:.3g} against the {100 * level:.3g} % each epoch is "
                f"tested at). Were they the same model, this test would cry wolf at most {100 * alpha:g} % of the "
                "time.")
    bad = [r for r in rows if r["rejected"]]
    return (f"Monte Carlo and covariance DISAGREE at {len(bad)} of {len(rows)} epochs: at "
            + "; ".join(f"{r['time_h']:.3g} h the runs spread {r['spread_ratio']:.3f} x the covariance "
                        f"(latitude {r['lat_sigma_ratio']:.3f}, east {r['east_sigma_ratio']:.3f}; p = "
                        f"{r['p_value']:.2g} < {100 * level:.3g} %)" for r in bad)
            + f". A false alarm has probability <= {100 * alpha:g} %: look for a modelling difference (a term the "
              "covariance leaves out, a non-Gaussian draw, a moving vehicle).")


def format_verdict(a: dict) -> str:
    return f"agreement test ({a['method']}):\n  {a['verdict']}"
