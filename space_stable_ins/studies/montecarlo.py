"""Monte Carlo over the error model: seeded per run index, in-process or on Dask, statistics over time.

Run i of a scenario with seed s draws its constant error terms from
SeedSequence([s, i, 0]) and its random processes from the noise seed
SeedSequence([s, i, 1]); the result of run i does not depend on how runs are
blocked or where they run.  Constant terms (biases, scale factors,
misalignments, initial attitude) are drawn with the scenario's value as
* ``normal``: zero-mean normal with sigma = the value (the paper gives magnitudes only),
* ``sign``:   the value with a random sign,
* ``fixed``:  the value itself (only the random processes vary).
The runs go through the batch engine's Monte Carlo fast path
(``core.batch_mc``, one draw per navigation step) in blocks; the same block
function runs in this process or as Dask tasks (a LocalCluster, or an existing
scheduler), with no distribution code of our own.
"""

import contextlib
import copy
import math
import re
import signal
import sys
import threading
import time
from collections.abc import Callable

import numpy as np

from ..core import batch_mc, scenario, units

DRAWS = ("normal", "sign", "fixed")
_VECTOR_KEYS = {"gyro": ("bias_deg_h", "scale_factor_ppm"), "accel": ("bias_ug", "scale_factor_ppm")}
PERCENTILES = (5, 25, 50, 75, 95)


def noise_seed(base_seed: int, index: int) -> int:
    return int(np.random.SeedSequence([int(base_seed), int(index), 1]).generate_state(1)[0])


def draw_errors(raw_errors: dict | None, base_seed: int, index: int, draw: str = "normal") -> dict:
    """The ``errors:`` mapping of run ``index``: constant terms drawn around the scenario's values."""
    if draw not in DRAWS:
        raise ValueError(f"draw {draw!r} is not one of {DRAWS}")
    raw = copy.deepcopy(raw_errors or {})
    if draw == "fixed":
        return raw
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(base_seed), int(index), 0])))

    def factor(n):
        return rng.standard_normal(n) if draw == "normal" else rng.choice((-1.0, 1.0), n)

    for section, keys in _VECTOR_KEYS.items():
        sec = raw.get(section) or {}
        for key in keys:
            if key in sec:
                vec = np.broadcast_to(np.asarray(sec[key], float), (3,))
                sec[key] = (vec * factor(3)).tolist()
        mis = sec.get("misalignment_arcsec") or {}
        for k in sorted(mis):
            mis[k] = float(mis[k] * factor(1)[0])
        if sec:
            raw[section] = sec
    if "initial_attitude_arcsec" in raw:
        vec = np.broadcast_to(np.asarray(raw["initial_attitude_arcsec"], float), (3,))
        raw["initial_attitude_arcsec"] = (vec * factor(3)).tolist()
    return raw


def run_scenario(scn: scenario.Scenario, index: int, draw: str = "normal") -> scenario.Scenario:
    """Scenario of run ``index`` (validated)."""
    raw = scn.raw
    return scn.with_changes(errors=draw_errors(raw.get("errors"), scn.seed, index, draw),
                            seed=noise_seed(scn.seed, index))


def run_block(raw: dict, indices: list[int], draw: str = "normal") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs ``indices`` of the scenario mapping ``raw``: (t (n,), lat (k, n), lon (k, n)) float32 nmile.

    Pure function of its arguments: this is what Dask workers execute.
    """
    scn = scenario.from_mapping(raw)
    t, lat, lon = batch_mc.errors_many([run_scenario(scn, i, draw) for i in indices])
    return t, lat.astype(np.float32), lon.astype(np.float32)


def blocks(n_runs: int, n_workers: int) -> list[list[int]]:
    size = max(1, min(16, math.ceil(n_runs / (4 * max(1, n_workers)))))
    return [list(range(i, min(i + size, n_runs))) for i in range(0, n_runs, size)]


def run_inprocess(raw: dict, n_runs: int, draw: str = "normal",
                  progress: Callable[[float], None] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    parts = []
    bl = blocks(n_runs, 1)
    for k, idx in enumerate(bl):
        parts.append(run_block(raw, idx, draw))
        if progress:
            progress((k + 1) / len(bl))
    return _stack(parts)


class ClusterError(RuntimeError):
    """The Dask cluster cannot finish the runs (no worker left, a block's workers killed): a runtime failure."""


#: how long a cluster may have no worker before the Monte Carlo gives up (``--worker-timeout``)
WORKER_TIMEOUT_S = 60.0
_RESULT_TIMEOUT_S = 10.0  # fetching a finished block's arrays from its worker (well under 1 s on a LAN)
_POLL_S = 0.25
_SCHEDULER_ADDRESS = re.compile(r"^((tcp|tls|ws|wss|ucx|inproc)://)?[^\s/:]+(:\d{1,5})?$")


def is_scheduler_address(text: str | None) -> bool:
    """``tcp://host:port``, ``tls://...`` or ``host:port``: what ``dask.distributed.Client`` connects to."""
    return bool(_SCHEDULER_ADDRESS.match(text or ""))


@contextlib.contextmanager
def _sigint_blocked():
    """SIGINT blocked in this thread while the cluster starts: its loop thread, and the worker processes
    that thread spawns, inherit the mask.  A Ctrl-C to the process group then reaches this process only
    (KeyboardInterrupt here, the cluster closed in order), not every worker with a traceback of its own;
    one that comes during the start is delivered when this block ends."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    # multiprocessing starts its resource tracker with SIGINT blocked and then *unblocks* it in the thread
    # that asked (the cluster's loop thread): start it here first, so that it is never started there
    from multiprocessing import resource_tracker
    resource_tracker.ensure_running()
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _quiet_dask():
    """After a Ctrl-C: the cluster's teardown messages (connections closed, tasks cancelled) are noise."""
    import logging
    for name in ("distributed", "tornado", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


def run_dask(raw: dict, n_runs: int, draw: str = "normal", scheduler: str | None = None, n_workers: int = 2,
             progress: Callable[[float], None] | None = None,
             worker_timeout: float = WORKER_TIMEOUT_S) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The same blocks as Dask tasks: on ``scheduler`` (an address) or on a new LocalCluster of n_workers.

    Raises :class:`ClusterError` when the cluster has had no worker for ``worker_timeout`` s, or a block's
    workers were killed (distributed's KilledWorker).
    """
    from dask.distributed import Client, LocalCluster
    cluster = client = None
    try:
        if scheduler:
            client = Client(scheduler, timeout="5s")
            where = f"scheduler {scheduler}"
        else:
            with _sigint_blocked():
                cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, worker_dashboard_address=None,
                                       # no dashboard, and its HTTP server on a free loopback port (else it
                                       # takes 8787, or warns that another cluster has it)
                                       scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                                       silence_logs=50)   # CRITICAL: a worker losing its scheduler at Ctrl-C logs ERROR
            client = Client(cluster)
            where = f"the LocalCluster ({n_workers} workers)"
            print(f"montecarlo: Dask LocalCluster of {n_workers} worker{'s' if n_workers > 1 else ''} at "
                  f"{cluster.scheduler_address}", file=sys.stderr, flush=True)
        bl = blocks(n_runs, max(1, len(client.nthreads())))
        futures = [client.submit(run_block, raw, idx, draw, pure=False) for idx in bl]
        return _stack(_gather(client, futures, where, worker_timeout, progress))
    except KeyboardInterrupt:
        _quiet_dask()
        raise
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def _gather(client, futures, where, worker_timeout, progress=None):
    """The futures' results in order, watching the cluster: no worker for ``worker_timeout`` s -> ClusterError.

    Polls (``Future.done`` is local) rather than blocking in distributed's ``wait``: a Ctrl-C then lands
    here, not inside distributed's sync machinery (whose cancel callback logs a NameError traceback).
    """
    from dask.distributed import KilledWorker
    parts = [None] * len(futures)
    pending = dict(enumerate(futures))
    idle_since = None
    while pending:
        got = []
        for k in [k for k, fut in pending.items() if fut.done()]:
            try:
                # the result lives on the worker that ran it: if that worker is gone, the task is
                # recomputed and result() would wait for a worker for ever
                parts[k] = pending[k].result(timeout=_RESULT_TIMEOUT_S)
            except TimeoutError:
                continue
            except KilledWorker as exc:
                raise ClusterError(f"Dask on {where}: block {k + 1} of {len(futures)} killed its workers "
                                   f"({str(exc).splitlines()[0]})") from None
            del pending[k]
            got.append(k)
            if progress:
                progress(sum(p is not None for p in parts) / len(parts))
        if got or not pending:
            idle_since = None
            continue
        time.sleep(_POLL_S)
        if client.nthreads():
            idle_since = None
        elif idle_since is None:
            idle_since = time.monotonic()
            print(f"montecarlo: Dask on {where} has no worker; waiting up to {worker_timeout:g} s for one "
                  "(--worker-timeout)", file=sys.stderr, flush=True)
        elif time.monotonic() - idle_since > worker_timeout:
            raise ClusterError(f"Dask on {where} has had no worker for {worker_timeout:g} s (all lost?); "
                               f"{len(futures) - len(pending)} of {len(futures)} blocks of runs were done")
    return parts


def _stack(parts):
    t = parts[0][0]
    return t, np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts])


def statistics(lat: np.ndarray, lon: np.ndarray) -> dict[str, np.ndarray]:
    """Statistics over runs at every time: mean, std, RMS, radial percentiles and CEP (nmile)."""
    lat = np.asarray(lat, float)
    lon = np.asarray(lon, float)
    radial = np.hypot(lat, lon)
    out = {"lat_mean": lat.mean(0), "lon_mean": lon.mean(0),
           "lat_std": lat.std(0, ddof=1) if len(lat) > 1 else np.zeros(lat.shape[1]),
           "lon_std": lon.std(0, ddof=1) if len(lon) > 1 else np.zeros(lon.shape[1]),
           "lat_rms": np.sqrt(np.mean(lat ** 2, 0)), "lon_rms": np.sqrt(np.mean(lon ** 2, 0)),
           "radial_mean": radial.mean(0), "radial_rms": np.sqrt(np.mean(radial ** 2, 0))}
    for q, v in zip(PERCENTILES, np.percentile(radial, PERCENTILES, axis=0), strict=True):
        out[f"radial_p{q:02d}"] = v
    out["cep"] = out["radial_p50"]           # circular error probable: the radius holding 50 % of the runs
    return out


def run_montecarlo(scn: scenario.Scenario, n_runs: int, hours: float | None = None, draw: str = "normal",
                   executor: str = "auto", scheduler: str | None = None, n_workers: int = 2,
                   progress: Callable[[float], None] | None = None, inprocess_max: int = 32,
                   nav_rate: float | None = None,
                   worker_timeout: float = WORKER_TIMEOUT_S) -> tuple[dict, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Monte Carlo of scenario ``scn``; returns a JSON-ready dict (kind "montecarlo") and the raw arrays.

    ``nav_rate`` (Hz) overrides the scenario's navigation rate (a numerical parameter: the white-noise
    step sums stay exact; 1 Hz and 10 Hz agree to 1e-7 nmile on the paper's deterministic budget).
    """
    if n_runs < 1:
        raise ValueError("the number of runs must be >= 1")
    if scn.replay:
        raise ValueError(f"scenario {scn.name}: raw-data replay is not supported by the Monte Carlo")
    if hours is not None:
        scn = scn.with_changes(duration_h=float(hours))
    if nav_rate is not None:
        scn = scn.with_changes(nav_rate_hz=float(nav_rate))
    raw = scn.raw
    use_dask = executor == "dask" or scheduler is not None or (executor == "auto" and n_runs > inprocess_max)
    if use_dask:
        t, lat, lon = run_dask(raw, n_runs, draw, scheduler, n_workers, progress, worker_timeout)
    else:
        t, lat, lon = run_inprocess(raw, n_runs, draw, progress)
    stats = statistics(lat, lon)
    where = ("dask scheduler " + scheduler) if scheduler else (f"dask LocalCluster ({n_workers} workers)"
                                                                if use_dask else "in-process")
    result = {"kind": "montecarlo", "scenario": scn.name, "runs": int(n_runs), "hours": scn.duration / units.HOUR,
              "nav_rate_hz": scn.nav_rate, "draw": draw, "seed": scn.seed, "executor": where, "t_s": t.tolist(),
              "stats": {k: v.tolist() for k, v in stats.items()},
              "final": {k: float(v[-1]) for k, v in stats.items()},
              "max_over_time": {k: float(np.max(v)) for k, v in stats.items()},
              "rows": summary_rows(t, stats), "plots": []}
    return result, (t, lat, lon)


def summary_rows(t: np.ndarray, stats: dict[str, np.ndarray], every_h: float = 24.0) -> list[dict[str, float]]:
    """Table rows: the statistics every ``every_h`` hours and at the end."""
    hours = np.asarray(t) / units.HOUR
    marks = sorted(set(np.searchsorted(hours, np.arange(every_h, hours[-1] + 1e-9, every_h)).tolist())
                   | {len(hours) - 1})
    rows = []
    for i in marks:
        i = min(i, len(hours) - 1)
        rows.append({"time_h": round(float(hours[i]), 3),
                     **{k: float(stats[k][i]) for k in ("lat_mean", "lon_mean", "lat_std", "lon_std", "radial_rms",
                                                        "radial_p50", "radial_p95", "cep")}})
    return rows


def format_summary(res: dict) -> str:
    f = res["final"]
    m = res["max_over_time"]
    return (f"Monte Carlo {res['scenario']}: {res['runs']} runs x {res['hours']:g} h ({res['draw']} draw, "
            f"{res['executor']}); at the end: radial RMS {f['radial_rms']:.3f} nmile, 50 % {f['radial_p50']:.3f}, "
            f"95 % {f['radial_p95']:.3f}, CEP {f['cep']:.3f}; mean lat {f['lat_mean']:+.3f} / east "
            f"{f['lon_mean']:+.3f}, 1-sigma lat {f['lat_std']:.3f} / east {f['lon_std']:.3f} nmile; "
            f"max over time: 95 % {m['radial_p95']:.3f}, RMS {m['radial_rms']:.3f} nmile")
