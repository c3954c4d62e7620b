"""Statistical assertions on a navigation output against the simulated truth.

* :func:`assert_nees`: the normalised estimation error squared (NEES, Bar-Shalom et al., *Estimation with
  Applications to Tracking and Navigation*, 2001, Sect. 5.4) of a filter's output (NavSatFix with its
  ``position_covariance``, or PoseWithCovariance(Stamped) / Odometry in a local ENU frame about the
  scenario's start) against ``/ssins/truth/fix``, inside its chi-square bounds;
* :func:`assert_within_budget`: the navigation error inside n sigma of the covariance analysis
  (studies/covariance.py: the linear error model of Eq. 9 propagated for the scenario's error model);
* :func:`monte_carlo_scenario`: run i of the scenario's Monte Carlo (studies/montecarlo.py draws);
  :class:`RunPool`: runs of a parametrised test gathered across pytest-xdist workers for pooled statistics.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

TRUTH_FIX = "/ssins/truth/fix"
_ENU = {"horizontal": (0, 1), "3d": (0, 1, 2)}


# --------------------------------------------------------------------------- errors against the truth

def _fix_frame(data: Any) -> str:
    if "position_covariance" in data.fields:
        return "fix"
    if "pose.covariance" in data.fields and "pose.pose.position.x" in data.fields:
        return "pose"
    raise TypeError(f"{data.topic} ({data.msgtype}): no position with covariance (NavSatFix, "
                    "PoseWithCovariance(Stamped) or Odometry)")


def enu_errors(estimate: Any, truth: Any, start: Any = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps s, errors (n, 3) east north up m, covariances (n, 3, 3) ENU m^2) at the stamps both have.

    ``estimate``: TopicData of a NavSatFix (covariance ENU about the fix, REP 145) or of a pose with covariance
    (x east, y north, z up, m, from ``start``: the scenario's start position, as the ``map`` frame of REP 105).
    """
    from ..core.batch import position_errors_m
    kind = _fix_frame(estimate)
    common, i, j = np.intersect1d(np.round(estimate.stamps, 6), np.round(truth.stamps, 6), return_indices=True)
    tl = (np.radians(truth["latitude"][j]), np.radians(truth["longitude"][j]), truth["altitude"][j])
    if kind == "fix":
        n, e, u = position_errors_m((np.radians(estimate["latitude"][i]), np.radians(estimate["longitude"][i]),
                                     estimate["altitude"][i]), tl)
        cov = estimate["position_covariance"][i].reshape(-1, 3, 3)
    else:
        if start is None:
            raise TypeError("a pose with covariance needs the scenario's start position (its local ENU origin)")
        lat0, lon0, h0 = start
        tn, te, tu = position_errors_m(tl, (np.full(len(j), lat0), np.full(len(j), lon0), np.full(len(j), h0)))
        p = estimate.pose.pose.position
        e, n, u = p.x[i] - te, p.y[i] - tn, p.z[i] - tu
        cov = estimate["pose.covariance"][i].reshape(-1, 6, 6)[:, :3, :3]
    return common, np.column_stack([e, n, u]), cov


def _start(scn: Any) -> tuple[float, float, float]:
    raw = scn.raw.get("start", {})
    return (math.radians(raw.get("latitude_deg", 40.0)), math.radians(raw.get("longitude_deg", 0.0)),
            float(raw.get("altitude_m", 0.0)))


# --------------------------------------------------------------------------- NEES

@dataclass
class NeesResult:
    """What :func:`assert_nees` checked: ``t`` the check times (s), ``nees`` the NEES averaged over the runs
    there, ``bounds`` (low, high) of that average, ``runs``, ``dims``, ``confidence``, ``per_run`` (runs, t)."""
    t: np.ndarray
    nees: np.ndarray
    bounds: tuple[float, float]
    runs: int
    dims: int
    confidence: float
    per_run: np.ndarray

    @property
    def variance_ratio(self) -> float:
        """Mean NEES / dims: the actual error variance over the claimed one (1: consistent, > 1 overconfident)."""
        return float(np.mean(self.nees) / self.dims)


def nees(run: Any, topic: str, truth: str = TRUTH_FIX, dims: str = "horizontal") -> tuple[np.ndarray, np.ndarray]:
    """(stamps s, NEES) of ``topic`` of one run against ``truth``: e^T P^-1 e over the ``dims`` components
    ("horizontal": east, north; "3d": and up); stamps whose covariance is not positive definite are left out."""
    if dims not in _ENU:
        raise ValueError(f"dims must be one of {list(_ENU)}, got {dims!r}")
    t, err, cov = enu_errors(run.topic(topic), run.topic(truth), _start(run.scenario))
    idx = list(_ENU[dims])
    e = err[:, idx]
    P = cov[:, idx][:, :, idx]
    ok = np.array([np.all(np.linalg.eigvalsh(p) > 0) for p in P], bool) if len(P) else np.zeros(0, bool)
    out = np.full(len(t), np.nan)
    if ok.any():
        out[ok] = np.einsum("ni,ni->n", e[ok], np.linalg.solve(P[ok], e[ok][:, :, None])[:, :, 0])
    return t[ok], out[ok]


def _check_times(t: np.ndarray, times: int | Any) -> np.ndarray:
    if np.ndim(times) == 0:
        k = int(times)
        if k < 1:
            raise ValueError(f"times must be >= 1, got {times}")
        idx = np.unique(np.round(np.linspace(0, len(t) - 1, k + 1)[1:]).astype(int))
        return t[idx]
    want = np.round(np.asarray(times, float), 6)
    missing = [x for x in want if x not in set(np.round(t, 6))]
    if missing:
        raise ValueError(f"no NEES sample at t = {missing[0]} s (the stamps both topics have)")
    return want


def assert_nees(runs: Any, topic: str, truth: str = TRUTH_FIX, confidence: float = 0.95, dims: str = "horizontal",
                times: int | Any = 5) -> NeesResult:
    """The NEES of ``topic`` is consistent with its covariance: at each check time the NEES averaged over the
    runs, times the number of runs M, is chi-square with M * d degrees of freedom (d = 2 horizontal, 3 "3d");
    it must lie inside the two-sided bounds at ``confidence``, Bonferroni-corrected over the check times (the
    errors of one run are correlated in time, an INS's strongly: only independent runs add degrees of
    freedom).  ``runs``: one GraphRun or several (seeds: :func:`monte_carlo_scenario`, :class:`RunPool`);
    ``times``: how many check times, evenly spread over the run (the last included), or the times (s).
    One run has M * d = 2: it finds gross inconsistencies only; over seeds the test is sharp.  Raises an
    AssertionError naming the time, the NEES, the bounds and whether the filter is over- or underconfident.
    """
    from scipy.stats import chi2
    runs = list(runs) if isinstance(runs, (list, tuple)) else [runs]
    if not runs:
        raise ValueError("assert_nees: no runs")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    samples = [nees(r, topic, truth, dims) for r in runs]
    common = samples[0][0]
    for t, _ in samples[1:]:
        common = np.intersect1d(np.round(common, 6), np.round(t, 6))
    if not len(common):
        raise AssertionError(f"assert_nees: {topic} and {truth} have no common stamps with a covariance in all "
                             f"{len(runs)} runs")
    check = _check_times(np.round(common, 6), times)
    per_run = np.array([e[np.searchsorted(np.round(t, 6), check)] for t, e in samples])
    m, d, j = len(runs), len(_ENU[dims]), len(check)
    alpha = (1.0 - confidence) / j
    lo, hi = chi2.ppf(alpha / 2, m * d) / m, chi2.ppf(1 - alpha / 2, m * d) / m
    mean = per_run.mean(axis=0)
    res = NeesResult(check, mean, (float(lo), float(hi)), m, d, confidence, per_run)
    bad = np.flatnonzero((mean < lo) | (mean > hi))
    if len(bad):
        worst = bad[np.argmax(np.abs(np.log(mean[bad] / d)))]
        above = mean[worst] > hi
        raise AssertionError(
            f"NEES of {topic} against {truth} ({dims}, {m} run{'s' * (m > 1)}) {mean[worst]:.3g} at t = "
            f"{check[worst]:.3f} s is {'above' if above else 'below'} its {100 * confidence:g} % bounds "
            f"[{lo:.3g}, {hi:.3g}] (chi-square, {m * d} degrees of freedom, over {j} check times): the filter is "
            f"{'overconfident' if above else 'underconfident'}, its errors "
            f"{math.sqrt(mean[worst] / d):.3g}x the sigma it claims; NEES at the check times: "
            + ", ".join(f"{x:.3g}" for x in mean))
    return res


# --------------------------------------------------------------------------- budget

@dataclass
class BudgetResult:
    """What :func:`assert_within_budget` checked: ``t`` (s), ``error`` (n, 2) north, east (m), ``sigma``
    (n, 2) of the covariance analysis (m), ``n_sigma``; ``ratio`` = |error| / (n_sigma sigma), worst first."""
    t: np.ndarray
    error: np.ndarray
    sigma: np.ndarray
    n_sigma: float

    @property
    def ratio(self) -> np.ndarray:
        return np.abs(self.error) / (self.n_sigma * self.sigma)

    @property
    def max_ratio(self) -> float:
        return float(np.max(self.ratio)) if self.ratio.size else 0.0


def budget_sigma(scn: Any, t: np.ndarray, draw: str = "normal") -> np.ndarray:
    """(n, 2) 1-sigma north and east position error (m) the covariance analysis gives for ``scn``'s error model
    at the times ``t`` (s): studies/covariance.py propagate on the navigation grid, taken at ``t``."""
    from ..core import units
    from ..studies import covariance
    step = 1.0 / scn.nav_rate
    grid = np.arange(1, math.ceil(float(np.max(t)) / step - 1e-9) + 1) * step
    try:
        cov = covariance.propagate(scn, grid, draw)
    except ValueError as exc:
        raise ValueError(f"the budget of scenario '{scn.name}': {exc}") from None
    lat = np.interp(t, grid, cov["lat_sigma"]) * units.NMILE
    lon = np.interp(t, grid, cov["lon_sigma"]) * units.NMILE
    return np.column_stack([lat, lon])


def assert_within_budget(run: Any, n_sigma: float = 3.0, budget: Any = None, topic: str | None = None,
                         truth: str = TRUTH_FIX, draw: str = "normal") -> BudgetResult:
    """The navigation error of ``run`` stays within ``n_sigma`` sigma of the covariance analysis at every fix:
    north and east each against the north and east sigma that studies/covariance.py propagates for the error
    model of ``budget`` (a scenario, its name or a dict of overrides; default the run's own), its constant
    terms drawn ``draw`` ("normal": each term's value is its sigma, as the Monte Carlo draws it).  The error is
    /ssins/error/position (the project's error monitor), or that of ``topic`` (a NavSatFix, e.g. a user's
    filter) against ``truth``.  Raises an AssertionError naming the first time beyond the budget and the
    worst ratio (error / budget).  Every fix is checked: a run of a consistent error model goes beyond 3 sigma
    somewhere more often than 0.27 % (its random walks wander; measured: 1 of 8 Monte Carlo seeds of the
    default scenario over 0.003 h); ``n_sigma=4`` keeps such false alarms rare."""
    from ..core import units
    scn = _budget_scenario(budget, run.scenario)
    if topic is None:
        err = run.errors
        if err is None:
            raise AssertionError(f"{run}: no /ssins/error/position recorded (no error_monitor?); give topic=")
        t, error = err.stamps, np.column_stack([err["vector.x"], err["vector.y"]])
    else:
        t, enu, _ = enu_errors(run.topic(topic), run.topic(truth), _start(run.scenario))
        error = enu[:, [1, 0]]
    keep = t > 0
    t, error = t[keep], error[keep]
    res = BudgetResult(t, error, budget_sigma(scn, t, draw), float(n_sigma))
    ratio = res.ratio
    if ratio.size and res.max_ratio > 1.0:
        first = int(np.flatnonzero(ratio.max(axis=1) > 1.0)[0])
        w = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        axis = ("north", "east")
        where = topic or "/ssins/error/position"
        raise AssertionError(
            f"navigation error of {where} beyond the budget ({n_sigma:g} sigma of the covariance analysis of "
            f"scenario '{scn.name}', {draw} draw): first at t = {t[first]:.3f} s, worst {res.max_ratio:.3g}x the "
            f"budget at t = {t[w[0]]:.3f} s ({axis[w[1]]} {error[w]:.4g} m, budget {n_sigma * res.sigma[w]:.4g} m "
            f"= {n_sigma:g} x {res.sigma[w]:.4g} m; {units.to_nmile(abs(error[w])):.3g} nmile)")
    return res


def _budget_scenario(budget: Any, default: Any) -> Any:
    if budget is None:
        return default
    from ..core import scenario as scenario_mod
    if isinstance(budget, scenario_mod.Scenario):
        return budget
    import tempfile

    from .graphs import scenario_file
    with tempfile.TemporaryDirectory() as d:
        return scenario_mod.load(scenario_file(budget, d))


# --------------------------------------------------------------------------- Monte Carlo

def monte_carlo_scenario(scenario: Any, index: int, draw: str = "normal") -> Any:
    """Run ``index`` of the scenario's Monte Carlo (``ssins montecarlo``'s draws, studies/montecarlo.py): the
    constant error terms drawn around their values (``normal``: the value is the sigma), its own noise seed.
    ``scenario``: a path, a shipped scenario's name or a dict of overrides on the default scenario."""
    import tempfile

    from ..core import scenario as scenario_mod
    from ..studies import montecarlo
    from .graphs import scenario_file
    if not isinstance(scenario, scenario_mod.Scenario):
        with tempfile.TemporaryDirectory() as d:
            scenario = scenario_mod.load(scenario_file(scenario, d))
    return montecarlo.run_scenario(scenario, int(index), draw)


class RunPool:
    """Runs gathered across the tests of a session, under pytest-xdist across its workers too (the
    ``ssins_pool`` fixture): :meth:`add` a run in each parametrised test, :meth:`runs` in the test of the
    pooled statistics (it waits for the others; mark it ``@pytest.mark.ssins_pooled`` so that it runs last)."""

    def __init__(self, directory: str | Path, name: str) -> None:
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
        self.name = name
        self.dir = Path(directory) / safe
        self.dir.mkdir(parents=True, exist_ok=True)

    def _path(self, key: str | None, suffix: str) -> Path:
        key = key or os.environ.get("PYTEST_CURRENT_TEST", "run").split(" ")[0]
        return self.dir / ("".join(c if c.isalnum() or c in "-_." else "_" for c in key) + suffix)

    def _write(self, path: Path, data: dict) -> None:
        tmp = path.with_name("." + path.name + ".tmp")
        tmp.write_text(json.dumps(data))
        tmp.replace(path)

    def add(self, run: Any, key: str | None = None) -> None:
        """Keep ``run`` (its bag) in the pool, under ``key`` (default: the current test's id)."""
        path = self._path(key, ".json")
        self._write(path, {"key": key or path.stem, "bag": str(Path(run.bag).resolve())})

    def failed(self, key: str, why: str) -> None:
        """A test that was to add to the pool failed before it did (the plugin says so): no waiting for it."""
        if not self._path(key, ".json").exists():
            self._write(self._path(key, ".failed"), {"key": key, "why": why})

    def keys(self) -> list[str]:
        return sorted(json.loads(p.read_text())["key"] for p in self.dir.glob("*.json"))

    def runs(self, expected: int, timeout: float = 600.0) -> list[Any]:
        """The pool's runs once it holds ``expected``: waits up to ``timeout`` s for the other tests, fails at
        once when one of them failed."""
        from .graphs import GraphRun
        deadline = time.monotonic() + timeout
        while True:
            entries = sorted(self.dir.glob("*.json"))
            if len(entries) >= expected:
                break
            failed = [json.loads(p.read_text()) for p in sorted(self.dir.glob("*.failed"))]
            if failed and len(entries) + len(failed) >= expected:
                raise AssertionError(f"pool '{self.name}' holds {len(entries)} of {expected} runs: "
                                     + "; ".join(f"{f['key']} {f['why']}" for f in failed))
            if time.monotonic() > deadline:
                raise AssertionError(f"pool '{self.name}' holds {len(entries)} of {expected} runs after {timeout:g} s "
                                     f"({', '.join(self.keys()) or 'none'}): the tests that add to it were not "
                                     "selected?")
            time.sleep(0.2)
        return [GraphRun.from_bag(json.loads(p.read_text())["bag"]) for p in entries[:expected]]
