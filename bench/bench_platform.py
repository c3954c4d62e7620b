"""Benchmark: the batch engine with the servo on (four-gimbal platform at the servo rate), 168 h.

Runs config/platform_sea_state.yaml (sea state, Coulomb friction, 10-Hz rate-mode comagnetometer
with read-out noise, designed servo) for --hours at each --rate (servo rate = IMU rate) and prints
wall time, ns per servo sample, the same scenario with the ideal servo for comparison, and the
per-sample cost of the graph's stepper (PlatformSensorSimulatorCore + PlatformController).
Run: .venv/bin/python bench/bench_platform.py [--hours 168] [--rates 200,1000]
"""

import argparse
import os
import time

from space_stable_ins.core import batch, scenario, servo, simulator
from space_stable_ins.resources import config_path


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=168.0)
    ap.add_argument("--rates", default="200,1000", help="servo (= IMU) rates, Hz")
    args = ap.parse_args()
    base = scenario.load(config_path("platform_sea_state.yaml"))
    print(f"cores: {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}; scenario platform_sea_state, "
          f"{args.hours:g} h")
    for rate in (float(r) for r in args.rates.split(",")):
        scn = base.with_changes(imu_rate_hz=rate, duration_h=args.hours)
        batch.run(scn.with_changes(duration_h=0.02))      # numba compile / cache load (>= one 60-s output)
        n = scn.n_samples
        t0 = time.perf_counter()
        res = batch.run(scn)
        wall = time.perf_counter() - t0
        p = res.platform
        print(f"servo on, {rate:g} Hz (loop {scn.platform.servo.loop_hz:.3g} Hz): {n / 1e6:.0f} M servo samples, "
              f"wall {wall:.1f} s = {1e9 * wall / n:.0f} ns per sample; isolation rms "
              f"{p.isolation_rms_arcsec:.3g} arcsec, max radial {res.summary()['max_radial_nmi']:.4f} nmile")
        ideal = scn.with_changes(platform=None)
        t0 = time.perf_counter()
        batch.run(ideal)
        print(f"  ideal servo, same scenario: wall {time.perf_counter() - t0:.1f} s")
    scn = base.with_changes(imu_rate_hz=200.0, duration_h=0.01)
    sim, ctl = simulator.make_sensor_simulator(scn), servo.PlatformController(scn.platform)
    tau = None
    for _ in range(200):
        tau = ctl.update(sim.step(tau).comag_signal)
    for every in (1, scn.samples_per_nav):
        n = 2000
        t0 = time.perf_counter()
        for k in range(n):
            tau = ctl.update(sim.step(tau, angles=(k + 1) % every == 0).comag_signal)
        us = 1e6 * (time.perf_counter() - t0) / n
        print(f"stepper (graph side), gimbal angles every {every} sample(s): {us:.0f} us per sample "
              f"(simulator + controller core, no ROS)")


if __name__ == "__main__":
    main()
