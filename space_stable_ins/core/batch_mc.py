"""Monte Carlo fast path of the batch engine: many runs of one scenario, one draw per navigation step.

The per-sample path (``batch.run``) draws every 200-Hz white-noise sample so
that the node graph sees bit-identical samples.  A Monte Carlo needs only the
statistics: the sum of m white samples of a navigation step is exactly normal
with m times the per-sample variance, so it is drawn directly (one draw per
channel and step, 20x fewer at 200 Hz / 10 Hz).  Bias instability and rate
random walk follow the per-sample path's model (exact AR(1) and random walk
on a 1-s grid, linearly interpolated to the samples: ``noise.NoiseStream``),
drawn for all runs of a block at once (:class:`SlowBlock`); :func:`step_noise`
adds both per step in one pass.

Runs are vectorised: every run of a block shares the scenario's trajectory,
rates and damping (the truth is computed once per chunk) and differs in its
error model and seed; one numba kernel advances all runs of a block through a
chunk.  The navigation computer is that of ``mechanization.propagate``
(ideal servo: the comagnetometers indicate no residual) with one shortcut:
the geodetic conversion of the damping loops and the gravity are exact every
``GEO_EVERY`` steps (1 s) and linear in between (h = h_0 + u . (r - r_0),
g = g_0 + G_0 (r - r_0) with the gravity gradient G_0 of the chunk start);
the neglected terms are |dr|^2 / 2R (< 1 um) and 3 g |dr|^2 / 2R^2 (< 1e-6 ug)
for the metres a navigation solution moves in a second.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from . import sensors
from .batch import errors_vs_truth, initial_state, nav_chunks, steps_per_chunk
from .earth import OMEGA_IE, ecef_to_geodetic_warm, gravity_xyz
from .mechanization import damp
from .noise import CHUNK_S, SLOW_DT, NoiseStream

if TYPE_CHECKING:
    from .scenario import Scenario

GEO_EVERY = 10


@dataclass
class RunErrors:
    """Position errors of one Monte Carlo run at the output times (the batch engine's definitions)."""
    t: np.ndarray             # s
    lat_err_nmi: np.ndarray
    lon_err_nmi: np.ndarray   # east distance (R_N + h) cos(L) d_lambda


def white_sum_rng(seed: int, chunk: int) -> np.random.Generator:
    """Generator of the navigation-step white-noise sums of chunk ``chunk`` (a pure function of seed, chunk)."""
    return np.random.Generator(np.random.SFC64(np.random.SeedSequence([int(seed), int(chunk), 2])))


def white_step_normals(seed: int, chunk: int, out: np.ndarray) -> np.ndarray:
    """Standard normals of a chunk's white step sums, drawn into float32 ``out`` (steps, 6): the sum of
    m per-sample draws is N(0, m) per-sample variance (scaled in :func:`step_noise`).  float32 is
    ~25 % cheaper to draw and its 2^-24 resolution is immaterial to a noise sample."""
    white_sum_rng(seed, chunk).standard_normal(out=out, dtype=np.float32)
    return out


@njit(cache=True, nogil=True)
def step_noise(white: np.ndarray, white_scale: np.ndarray, knots: np.ndarray, M_indptr: np.ndarray,
               M_indices: np.ndarray, M_data: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Random sums per navigation step, (R, steps, 6) into ``out``: white standard normals times
    white_scale (R, 6) = sqrt(m) x per-sample std, plus the slow processes' knots (R, n_knots + 1, 6)
    interpolated and summed by the sparse matrix M (CSR arrays, ``NoiseStream._interp_matrix``;
    ``knots`` of zero length: no slow processes).  One pass, no temporaries."""
    slow = knots.shape[1] > 0
    for j in range(out.shape[0]):
        for k in range(out.shape[1]):
            for ch in range(6):
                out[j, k, ch] = white[j, k, ch] * white_scale[j, ch]
            if slow:
                for q in range(M_indptr[k], M_indptr[k + 1]):
                    wq, i = M_data[q], M_indices[q]
                    for ch in range(6):
                        out[j, k, ch] += wq * knots[j, i, ch]
    return out


@njit(cache=True, nogil=True)
def gravity_gradient(x: float, y: float, z: float, d: float = 10.0) -> np.ndarray:
    """d g^e / d r^e (3, 3) at (x, y, z) by central differences of ``gravity_xyz`` (error < 1e-12 relative)."""
    G = np.empty((3, 3))
    for col in range(3):
        ex, ey, ez = (d if col == 0 else 0.0), (d if col == 1 else 0.0), (d if col == 2 else 0.0)
        ax, ay, az = gravity_xyz(x + ex, y + ey, z + ez)
        bx, by, bz = gravity_xyz(x - ex, y - ey, z - ez)
        G[0, col], G[1, col], G[2, col] = (ax - bx) / (2 * d), (ay - by) / (2 * d), (az - bz) / (2 * d)
    return G


@njit(cache=True, nogil=True)
def _advance(X, C_true, C_nav, D_T, noise, F_i, K, b_T, dt, t0, h_ref, v_ref, p, out_every, geo_every,
             out_r, out_v):
    """Advance runs X (R, 16) through len(F_i) steps: true platform, accelerometers, navigation computer.

    noise (R, steps, 6): white + slow sums per step (rad/s * samples, m/s^2 * samples), times dt here.
    Returns the number of output rows written per run.
    """
    T = p[0]
    vertical, horizontal = p[5] > 0.5, p[6] > 0.5
    w = OMEGA_IE
    n_steps = F_i.shape[0]
    n_out = 0
    for j in range(X.shape[0]):
        C = C_true[j]
        Cn = C_nav[j]
        rx, ry, rz, vx, vy, vz, b = X[j, 0], X[j, 1], X[j, 2], X[j, 3], X[j, 4], X[j, 5], X[j, 6]
        L, lam, h = ecef_to_geodetic_warm(rx, ry, rz, math.atan2(rz, math.sqrt(rx * rx + ry * ry)), 6)
        ux, uy, uz = math.cos(L) * math.cos(lam), math.cos(L) * math.sin(lam), math.sin(L)
        sx, sy, sz = rx, ry, rz
        g_sx, g_sy, g_sz = gravity_xyz(sx, sy, sz)
        G = gravity_gradient(sx, sy, sz)
        n_out = 0
        c, s = math.cos(w * (t0 + 0.5 * T)), math.sin(w * (t0 + 0.5 * T))
        cT, sT = math.cos(w * T), math.sin(w * T)
        for k in range(n_steps):
            # true stable element: drift D T + random drift; dv^p = C_i^p(mid) F_i
            tx = D_T[j, 0] + noise[j, k, 0] * dt
            ty = D_T[j, 1] + noise[j, k, 1] * dt
            tz = D_T[j, 2] + noise[j, k, 2] * dt
            # C_mid^T F = R(-dtheta/2) C^T F and C <- C (I + [dtheta]): first order in the step's
            # rotation (<= 1e-9 rad, so the neglected terms are < 1e-18); re-orthonormalised per chunk
            g0 = C[0, 0] * F_i[k, 0] + C[1, 0] * F_i[k, 1] + C[2, 0] * F_i[k, 2]
            g1 = C[0, 1] * F_i[k, 0] + C[1, 1] * F_i[k, 1] + C[2, 1] * F_i[k, 2]
            g2 = C[0, 2] * F_i[k, 0] + C[1, 2] * F_i[k, 1] + C[2, 2] * F_i[k, 2]
            hx, hy, hz = 0.5 * tx, 0.5 * ty, 0.5 * tz
            d0 = g0 - (hy * g2 - hz * g1)
            d1 = g1 - (hz * g0 - hx * g2)
            d2 = g2 - (hx * g1 - hy * g0)
            for i in range(3):
                a0, a1, a2 = C[i, 0], C[i, 1], C[i, 2]
                C[i, 0] = a0 + a1 * tz - a2 * ty
                C[i, 1] = a1 - a0 * tz + a2 * tx
                C[i, 2] = a2 + a0 * ty - a1 * tx
            # accelerometers: (I + dS_a + M_a) dv + bias T + noise
            m0 = d0 + K[j, 0, 0] * d0 + K[j, 0, 1] * d1 + K[j, 0, 2] * d2 + b_T[j, 0] + noise[j, k, 3] * dt
            m1 = d1 + K[j, 1, 0] * d0 + K[j, 1, 1] * d1 + K[j, 1, 2] * d2 + b_T[j, 1] + noise[j, k, 4] * dt
            m2 = d2 + K[j, 2, 0] * d0 + K[j, 2, 1] * d1 + K[j, 2, 2] * d2 + b_T[j, 2] + noise[j, k, 5] * dt
            # navigation computer (Eq. 5), as mechanization.propagate with an ideal servo
            ax = Cn[0, 0] * m0 + Cn[0, 1] * m1 + Cn[0, 2] * m2
            ay = Cn[1, 0] * m0 + Cn[1, 1] * m1 + Cn[1, 2] * m2
            az = Cn[2, 0] * m0 + Cn[2, 1] * m1 + Cn[2, 2] * m2
            dvx, dvy, dvz = c * ax + s * ay, -s * ax + c * ay, az
            c, s = c * cT - s * sT, s * cT + c * sT         # Earth angle at the next mid-step
            qx, qy, qz = rx + 0.5 * T * vx - sx, ry + 0.5 * T * vy - sy, rz + 0.5 * T * vz - sz
            gx = g_sx + G[0, 0] * qx + G[0, 1] * qy + G[0, 2] * qz
            gy = g_sy + G[1, 0] * qx + G[1, 1] * qy + G[1, 2] * qz
            gz = g_sz + G[2, 0] * qx + G[2, 1] * qy + G[2, 2] * qz
            px = vx + dvx + (gx + 2.0 * w * vy) * T
            py = vy + dvy + (gy - 2.0 * w * vx) * T
            mx, my = 0.5 * (vx + px), 0.5 * (vy + py)
            nvx = vx + dvx + (gx + 2.0 * w * my) * T
            nvy = vy + dvy + (gy - 2.0 * w * mx) * T
            nvz = vz + dvz + gz * T
            rx += 0.5 * T * (vx + nvx)
            ry += 0.5 * T * (vy + nvy)
            rz += 0.5 * T * (vz + nvz)
            vx, vy, vz = nvx, nvy, nvz
            if (k + 1) % geo_every == 0:         # exact geodetic position and gravity, once a second
                L, lam, h = ecef_to_geodetic_warm(rx, ry, rz, L, 2)
                ux, uy, uz = math.cos(L) * math.cos(lam), math.cos(L) * math.sin(lam), math.sin(L)
                sx, sy, sz = rx, ry, rz
                g_sx, g_sy, g_sz = gravity_xyz(sx, sy, sz)
            if vertical or horizontal:
                dh = h + ux * (rx - sx) + uy * (ry - sy) + uz * (rz - sz) - h_ref[k]
                rx, ry, rz, vx, vy, vz, b = damp(rx, ry, rz, vx, vy, vz, b, dh, v_ref[k], ux, uy, uz, p)
            if (k + 1) % out_every == 0:
                out_r[j, n_out, 0], out_r[j, n_out, 1], out_r[j, n_out, 2] = rx, ry, rz
                out_v[j, n_out, 0], out_v[j, n_out, 1], out_v[j, n_out, 2] = vx, vy, vz
                n_out += 1
        X[j, 0], X[j, 1], X[j, 2], X[j, 3], X[j, 4], X[j, 5], X[j, 6] = rx, ry, rz, vx, vy, vz, b
    return n_out


@njit(cache=True, nogil=True)
def _ar1_rw(gm0, rw0, phi, q, step, w, out):
    """Knot values (R, n_knots + 1, 6) of Gauss-Markov (exact AR(1)) + random walk from their states."""
    for j in range(w.shape[0]):
        for ch in range(w.shape[3]):
            g, r = gm0[j, ch], rw0[j, ch]
            out[j, 0, ch] = g + r
            for k in range(w.shape[2]):
                g = phi[j, ch] * g + q[j, ch] * w[j, 0, k, ch]
                r = r + step[j, ch] * w[j, 1, k, ch]
                out[j, k + 1, ch] = g + r
            gm0[j, ch], rw0[j, ch] = g, r


class SlowBlock:
    """Bias instability and rate random walk of a block of runs: their 1-s knots, chunk by chunk.

    Same model as ``noise.NoiseStream.next_slow`` (1-s knots, exact AR(1),
    linear interpolation to the sample mid-times), one draw per knot; every
    run has its own stream SeedSequence([seed, chunk, 3]).
    """

    def __init__(self, streams: list[NoiseStream], seeds: Iterable[int]) -> None:
        self.streams, self.seeds = streams, [int(x) for x in seeds]
        self.active = any(st.has_slow for st in streams)
        self.phi = np.array([st.gm_phi for st in streams])
        self.q = np.array([st.gm_sigma * np.sqrt(1.0 - st.gm_phi ** 2) for st in streams])
        self.step = np.array([st.rrw_step for st in streams])
        self.gm: np.ndarray | None = None
        self.rw = np.zeros((len(streams), 6))
        self.chunk = 0
        n_knots = round(CHUNK_S / SLOW_DT)
        # buffers reused chunk after chunk: fresh megabytes per chunk cost page faults (about 10 % of a
        # run under Dask, whose workers run with MALLOC_TRIM_THRESHOLD_=65536)
        self.w = np.empty((len(streams), 2, n_knots, 6))
        self.knots = np.empty((len(streams), n_knots + 1, 6))

    def next_knots(self) -> np.ndarray | None:
        """Knot values (R, n_knots + 1, 6) of the next chunk, or None without slow processes."""
        if not self.active:
            return None
        rngs = [np.random.Generator(np.random.SFC64(np.random.SeedSequence([s, self.chunk, 3])))
                for s in self.seeds]
        if self.gm is None:
            self.gm = np.array([st.gm_sigma * rng.standard_normal(6)
                                for st, rng in zip(self.streams, rngs, strict=True)])
        for j, rng in enumerate(rngs):
            rng.standard_normal(out=self.w[j])
        _ar1_rw(self.gm, self.rw, self.phi, self.q, self.step, self.w, self.knots)
        self.chunk += 1
        return self.knots


def _check_common(scns):
    ref = scns[0]
    for s in scns[1:]:
        if (s.trajectory != ref.trajectory or s.duration != ref.duration or s.imu_rate != ref.imu_rate
                or s.nav_rate != ref.nav_rate or s.output_interval != ref.output_interval
                or s.damping != ref.damping):
            raise ValueError("run_many: all runs must share trajectory, duration, rates and damping")
        if s.replay:
            raise ValueError("run_many: raw-data replay is not supported by the Monte Carlo fast path")


def run_many(scns: Iterable[Scenario], progress: Callable[[float], None] | None = None) -> list[RunErrors]:
    """Run scenarios that differ only in their errors and seeds; returns a list of :class:`RunErrors`."""
    scns = list(scns)
    _check_common(scns)
    ref = scns[0]
    traj = ref.trajectory
    T = 1.0 / ref.nav_rate
    dt = 1.0 / ref.imu_rate
    m = ref.samples_per_nav
    n_nav = ref.n_nav
    out_every = ref.nav_per_output
    params = ref.damping.params(T)
    R = len(scns)
    streams = [NoiseStream(s.errors, s.imu_rate, s.seed) for s in scns]
    starts = [initial_state(s) for s in scns]          # same trajectory (_check_common): one C_comp
    C_comp = starts[0][0]
    C_nav = np.repeat(C_comp[None], R, axis=0)
    C_true = np.array([C for _, C, _ in starts])
    D_T = np.array([sensors.drift_rate(s.errors) for s in scns]) * T
    K = np.array([s.errors.accel.dS_plus_M for s in scns])
    b_T = np.array([s.errors.accel.bias for s in scns]) * T
    X = np.array([x for _, _, x in starts])
    n_out_total = n_nav // out_every
    out_r = np.empty((R, n_out_total + 1, 3))
    out_v = np.empty((R, n_out_total + 1, 3))
    written = 0
    n_steps = steps_per_chunk(ref)
    white = np.zeros((R, n_steps, 6), np.float32)     # stays zero for runs without white noise
    white_scale = np.array([math.sqrt(m) * st.white for st in streams])
    noise = np.empty((R, n_steps, 6))
    slow = SlowBlock(streams, [s.seed for s in scns])
    M = streams[0]._interp_matrix(m)
    no_knots = np.empty((R, 0, 6))
    for ch in nav_chunks(ref):
        c, steps = ch.index, ch.steps
        for j, (s, st) in enumerate(zip(scns, streams, strict=True)):
            if st.has_white:
                white_step_normals(s.seed, c, white[j, :steps])
        knots = slow.next_knots()
        step_noise(white[:, :steps], white_scale, no_knots if knots is None else knots,
                   M.indptr, M.indices, M.data, noise[:, :steps])
        if c:
            U, _, Vt = np.linalg.svd(C_true)          # re-orthonormalise the true C_p^i (polar factor)
            C_true[:] = U @ Vt
        n = _advance(X, C_true, C_nav, D_T, noise[:, :steps], ch.F_i, K, b_T, dt, ch.t0, ch.h_ref, ch.v_ref, params,
                     out_every, GEO_EVERY, out_r[:, written:], out_v[:, written:])
        written += n
        if progress is not None:
            progress(ch.progress)
    t = (np.arange(written) + 1) * out_every * T
    out = []
    for j in range(R):
        lat, lon, _, _ = errors_vs_truth(t, out_r[j, :written], traj)
        out.append(RunErrors(t, lat, lon))
    return out


def errors_many(scns: Iterable[Scenario],
                progress: Callable[[float], None] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Latitude and east errors (nmile) of :func:`run_many`: t (n,), lat (R, n), lon (R, n)."""
    res = run_many(scns, progress)
    return res[0].t, np.array([r.lat_err_nmi for r in res]), np.array([r.lon_err_nmi for r in res])

