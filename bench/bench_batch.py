"""Benchmark: 168 h at 200 Hz with the full random error model through the batch engine.

Prints samples/s and wall time, the share of the time spent drawing the
200-Hz white noise (what bounds the run), and the speed-up over a plain
per-sample Python loop of the same mechanization timed over a short span.
Run: .venv/bin/python bench/bench_batch.py [--hours H]
"""

import argparse
import math
import os
import time

import numpy as np

from space_stable_ins.core import batch, earth, noise, scenario, sensors
from space_stable_ins.core.trajectory import integrated_specific_force_i
from space_stable_ins.resources import config_path


def python_loop(scn, seconds):
    """Per-sample Python loop: noise, truth, Eq. (5) update at every 200-Hz sample (no batching)."""
    traj, err = scn.trajectory, scn.errors
    dt = 1.0 / scn.imu_rate
    stream = noise.NoiseStream(err, scn.imu_rate, scn.seed)
    samples = stream.next_chunk()
    r = traj.r_e(0.0).copy()
    v = np.zeros(3)
    D = sensors.drift_rate(err)
    C_pi = batch.nominal_C_pi(traj.lam0)
    w = earth.OMEGA_IE
    n = int(seconds * scn.imu_rate)
    t0 = time.perf_counter()
    for k in range(n):
        t = k * dt
        F = integrated_specific_force_i(traj, np.array([t]), dt)[0]
        theta = (D + samples[k, :3]) * t                  # small-angle platform drift
        dv_p = C_pi.T @ F + np.cross(F @ C_pi, theta) + (err.accel.bias + samples[k, 3:]) * dt
        C_pe = earth.C_ie(t + 0.5 * dt) @ C_pi
        g = earth.gravity_e(r + 0.5 * dt * v)
        v_new = v + C_pe @ dv_p + (g - 2.0 * np.cross([0, 0, w], v)) * dt
        r = r + 0.5 * dt * (v + v_new)
        v = v_new
    return n / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=168.0)
    args = ap.parse_args()
    scn = scenario.load(config_path("full_random.yaml")).with_changes(duration_h=args.hours)
    n = scn.n_samples
    print(f"cores: {os.cpu_count()}; scenario full_random: {args.hours:g} h, IMU {scn.imu_rate:g} Hz = "
          f"{n / 1e6:.1f} M samples per channel x 6 channels, navigation {scn.nav_rate:g} Hz")
    warm = scn.with_changes(duration_h=0.2)
    batch.run(warm)                                         # numba compile / cache load
    t0 = time.perf_counter()
    res = batch.run(scn)
    wall = time.perf_counter() - t0
    print(f"batch engine: wall {wall:.1f} s, {n / wall / 1e6:.2f} M samples/s per channel "
          f"({6 * n / wall / 1e6:.1f} M channel-samples/s); target <= 30 s (goal 10 s)")
    st = noise.NoiseStream(scn.errors, scn.imu_rate, scn.seed)
    chunks = math.ceil(scn.duration / noise.CHUNK_S)
    t0 = time.perf_counter()
    for c in range(min(chunks, 60)):
        st.white_normals(c)
    rng = (time.perf_counter() - t0) * chunks / min(chunks, 60)
    print(f"  of which drawing the 200-Hz white noise costs {rng:.1f} s on one core "
          f"(two worker threads share it): the normal RNG bounds the run")
    s = res.summary()
    print(f"  result: max radial error {s['max_radial_nmi']:.3f} nmile, 1 nmile per {s['hours_per_nmile']:.1f} h")
    loop = python_loop(scn, 20.0)
    print(f"plain per-sample Python loop: {loop:,.0f} samples/s -> 168 h would take {n / loop / 3600:.1f} h; "
          f"batch engine is {n / wall / loop:,.0f}x faster")


if __name__ == "__main__":
    main()
