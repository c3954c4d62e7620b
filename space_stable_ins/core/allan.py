"""Overlapping Allan deviation of rate data and the IEEE-952 noise figures.

Used to characterise comagnetometer raw data (Sect. 5.2, Figure 5 of Cai et
al., Sensors 2018, 18, 670) and the records :mod:`rawdata` synthesises.

Overlapping Allan variance (NIST SP 1065, Eq. 11), rate samples y_k at
interval tau0, phase x_0 = 0, x_k = tau0 * sum_{j<k} (y_j - mean y):

    sigma^2(m tau0) = sum_{i=0}^{N-2m-1} (x_{i+2m} - 2 x_{i+m} + x_i)^2 / (2 (m tau0)^2 (N - 2m)),

N = n + 1 phase points, evaluated with cumulative sums and array slices (no
Python loop over samples).  Octave-spaced tau (m = 1, 2, 4, ...) up to
m <= n / 4 (the "stop ratio" 4 Stable32 uses for oadev).  Same definition and
mean removal as ``allantools.oadev(..., data_type='freq')``.

Noise figures read off the log-log plot (IEEE Std 952-1997, Annex C):

* angle random walk N: the slope -1/2 line sigma = N / sqrt(tau), fitted to
  the octaves where the local slope is -1/2 +- 0.15 (left of the minimum),
  read at tau = 1 s;
* bias instability B: the flat minimum sigma_min = B sqrt(2 ln 2 / pi)
  = 0.664 B;
* rate random walk K: the slope +1/2 line sigma = K sqrt(tau / 3), fitted to
  the octaves right of the minimum where the local slope is +1/2 +- 0.25,
  read at tau = 3 s.

A figure whose region is not present in the data is NaN (``notes`` says why).
SI inside (rad/s); :meth:`AllanFit.users_units` gives deg/sqrt(h), deg/h,
deg/h/sqrt(h).
"""

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import units as u

BI_FACTOR = float(np.sqrt(2.0 * np.log(2.0) / np.pi))     # 0.6643
STOP_RATIO = 4


@dataclass
class AllanResult:
    taus: np.ndarray          # s
    adev: np.ndarray          # rad/s (units of the input)
    n_terms: np.ndarray       # number of second differences per tau
    rate: float               # Hz
    n_samples: int

    def fit(self) -> "AllanFit":
        return fit(self)


@dataclass
class AllanFit:
    arw: float                # rad/sqrt(s)
    bias_instability: float   # rad/s
    tau_min: float            # s, where the minimum is
    rrw: float                # rad/s/sqrt(s)
    arw_taus: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rrw_taus: np.ndarray = field(default_factory=lambda: np.zeros(0))
    notes: list = field(default_factory=list)

    def users_units(self) -> dict[str, float]:
        return {"arw_deg_sqrt_h": self.arw / u.DEG_PER_SQRT_HOUR,
                "bias_instability_deg_h": self.bias_instability / u.DEG_PER_HOUR,
                "tau_min_s": self.tau_min,
                "rrw_deg_h_sqrt_h": self.rrw / u.DEG_PER_HOUR_SQRT_HOUR}

    def format(self) -> str:
        d = self.users_units()
        lines = [f"angle random walk   N = {d['arw_deg_sqrt_h']:.4g} deg/sqrt(h)   (slope -1/2, read at tau = 1 s)",
                 f"bias instability    B = {d['bias_instability_deg_h']:.4g} deg/h        "
                 f"(minimum {d['bias_instability_deg_h'] * BI_FACTOR:.4g} deg/h at tau = {self.tau_min:.4g} s, "
                 "/ 0.664)",
                 f"rate random walk    K = {d['rrw_deg_h_sqrt_h']:.4g} deg/h/sqrt(h) (slope +1/2, read at tau = 3 s)"]
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


def octave_ms(n: int, stop_ratio: float = STOP_RATIO) -> np.ndarray:
    """Averaging factors 1, 2, 4, ... <= n / stop_ratio (at least [1] when n >= 2)."""
    top = max(1, n // stop_ratio)
    return 2 ** np.arange(int(np.floor(np.log2(top))) + 1)


def oadev(y: np.ndarray, rate: float, taus: np.ndarray | None = None, ms: np.ndarray | None = None) -> AllanResult:
    """Overlapping Allan deviation of rate samples ``y`` at ``rate`` Hz.

    ``taus`` (s, rounded to whole samples) or ``ms`` (averaging factors) select
    the taus; default octave spacing.  Returns :class:`AllanResult`.
    """
    y = np.asarray(y, dtype=np.float64)
    if y.ndim != 1:
        raise ValueError("y must be one-dimensional")
    n = y.shape[0]
    if n < 3:
        raise ValueError(f"need at least 3 samples for an Allan deviation, got {n}")
    if not np.all(np.isfinite(y)):
        raise ValueError("y contains NaN or infinite values")
    dt = 1.0 / float(rate)
    if ms is None:
        ms = octave_ms(n) if taus is None else np.unique(np.round(np.asarray(taus, float) * rate).astype(np.int64))
    ms = np.asarray(ms, np.int64)
    ms = ms[(ms >= 1) & (2 * ms <= n)]
    x = np.empty(n + 1)
    x[0] = 0.0
    np.cumsum((y - y.mean()) * dt, out=x[1:])
    N = n + 1
    adev = np.empty(len(ms))
    terms = np.empty(len(ms), np.int64)
    for j, m in enumerate(ms):
        m = int(m)
        d = x[2 * m:] - 2.0 * x[m:N - m] + x[:N - 2 * m]
        terms[j] = d.shape[0]
        adev[j] = np.sqrt(np.dot(d, d) / (2.0 * (m * dt) ** 2 * d.shape[0]))
    return AllanResult(taus=ms * dt, adev=adev, n_terms=terms, rate=float(rate), n_samples=n)


def _local_slopes(taus, adev):
    lt, la = np.log(taus), np.log(adev)
    s = np.diff(la) / np.diff(lt)
    left = np.concatenate([[np.nan], s])
    right = np.concatenate([s, [np.nan]])
    return left, right


def _in_band(left, right, target, tol):
    ok_l = np.isnan(left) | (np.abs(left - target) <= tol)
    ok_r = np.isnan(right) | (np.abs(right - target) <= tol)
    both_nan = np.isnan(left) & np.isnan(right)
    return ok_l & ok_r & ~both_nan


def fit(res: AllanResult, arw_tol: float = 0.15, rrw_tol: float = 0.25) -> AllanFit:
    """ARW, bias instability and RRW of an :class:`AllanResult` (see module docstring)."""
    taus, adev = res.taus, res.adev
    notes = []
    good = adev > 0
    taus, adev = taus[good], adev[good]
    if len(taus) < 2:
        return AllanFit(np.nan, np.nan, np.nan, np.nan, notes=["fewer than 2 taus"])
    # a band-limited instrument (Eq. 2) makes the deviation rise at the shortest
    # taus; skip that part (up to the first local maximum)
    i0 = 0
    while i0 + 1 < len(adev) and adev[i0 + 1] > adev[i0]:
        i0 += 1
    if i0 == len(adev) - 1:
        i0 = 0
    elif i0 > 0:
        notes.append(f"deviation rises up to tau = {taus[i0]:.3g} s (instrument bandwidth); "
                     f"shorter taus ignored")
    i_min = i0 + int(np.argmin(adev[i0:]))
    sigma_min, tau_min = float(adev[i_min]), float(taus[i_min])
    if i_min == len(adev) - 1:
        notes.append("the Allan deviation still falls at the longest tau: the bias-instability "
                     "floor is not reached (B is an upper bound)")
    left, right = _local_slopes(taus, adev)
    idx = np.arange(len(taus))
    sel = _in_band(left, right, -0.5, arw_tol) & (idx >= i0) & (idx <= i_min)
    if np.any(sel):
        arw = float(np.exp(np.mean(np.log(adev[sel]) + 0.5 * np.log(taus[sel]))))
    else:
        arw = np.nan
        notes.append("no slope -1/2 region: ARW not identified")
    sel_r = _in_band(left, right, 0.5, rrw_tol) & (idx > i_min)
    if np.any(sel_r):
        rrw = float(np.exp(np.mean(np.log(adev[sel_r]) - 0.5 * np.log(taus[sel_r] / 3.0))))
    else:
        rrw = np.nan
        notes.append("no slope +1/2 region right of the minimum: RRW not identified")
    return AllanFit(arw=arw, bias_instability=sigma_min / BI_FACTOR, tau_min=tau_min, rrw=rrw,
                    arw_taus=taus[sel], rrw_taus=taus[sel_r], notes=notes)


def plot(res: AllanResult, path: str | Path, fit_: AllanFit | None = None, title: str | None = None,
         label: str | None = None) -> str | Path:
    """Log-log Allan deviation plot (deg/h vs s) with the fitted lines; PNG at ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fit_ = fit_ or fit(res)
    fig, ax = plt.subplots(figsize=(7, 5))
    ax.loglog(res.taus, res.adev / u.DEG_PER_HOUR, "o-", ms=3, label=label or "overlapping ADEV")
    t = np.logspace(np.log10(res.taus[0]), np.log10(res.taus[-1]), 50)
    if np.isfinite(fit_.arw):
        ax.loglog(t, fit_.arw / np.sqrt(t) / u.DEG_PER_HOUR, "--",
                  label=f"N = {fit_.arw / u.DEG_PER_SQRT_HOUR:.3g} deg/sqrt(h)")
    if np.isfinite(fit_.bias_instability):
        ax.axhline(fit_.bias_instability * BI_FACTOR / u.DEG_PER_HOUR, ls=":", color="k",
                   label=f"B = {fit_.bias_instability / u.DEG_PER_HOUR:.3g} deg/h (0.664 B)")
    if np.isfinite(fit_.rrw):
        ax.loglog(t, fit_.rrw * np.sqrt(t / 3.0) / u.DEG_PER_HOUR, "-.",
                  label=f"K = {fit_.rrw / u.DEG_PER_HOUR_SQRT_HOUR:.3g} deg/h/sqrt(h)")
    ax.set_xlabel("averaging time tau (s)")
    ax.set_ylabel("Allan deviation (deg/h)")
    ax.set_title(title or "Overlapping Allan deviation")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    lo = np.nanmin(res.adev) / u.DEG_PER_HOUR
    hi = np.nanmax(res.adev) / u.DEG_PER_HOUR
    ax.set_ylim(lo / 3, hi * 3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
