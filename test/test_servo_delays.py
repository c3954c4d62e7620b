"""The platform servo as a digital servo runs it: exact zero-order hold, computation delay, its margins.

* the margins of servo.SampledLoop (phase, upper and lower gain, delay) equal a direct frequency-response
  measurement on a time-domain simulation of the sampled loop: the continuous plant and Eq. (2) sensor
  integrated by classical Runge-Kutta between the samples (not the zero-order-hold formulas), the real
  controller kernel (servo.controller_step), the computation delay as a ring of commands;
* the gain margins and the delay margin are where the closed loop's poles leave the unit circle;
* the loop that the simulation's model (servo.AxisLoop, 1 sample of command delay) gives 45 deg / 14.2 dB
  has about 41 deg / 11.5 dB in the exact model and 32 deg / 8 dB with one sample of computation delay.
"""

import math
from collections import deque
from dataclasses import replace

import numpy as np
import pytest

from space_stable_ins.core import scenario, servo
from space_stable_ins.resources import config_path
from space_stable_ins.studies import bandwidth


@pytest.fixture(scope="module")
def sea_state():
    return scenario.load(config_path("platform_sea_state.yaml"))


def _loop(cfg, delay):
    return servo.SampledLoop(cfg.plant.inertia[0], cfg.plant.viscous_friction, cfg.sensor, cfg.servo, cfg.dt, delay)


def _rk4_sample_map(A, B, dt, substeps=20):
    """x(t + dt) = M x + N u for x' = A x + B u, u held: classical RK4 at dt / substeps, composed."""
    h, n = dt / substeps, len(A)
    hA = h * A
    M1 = np.eye(n) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
    N1 = h * (np.eye(n) + hA / 2 + hA @ hA / 6 + hA @ hA @ hA / 24) @ B[:, 0]
    M, N = np.eye(n), np.zeros(n)
    for _ in range(substeps):
        M, N = M1 @ M, M1 @ N + N1
    return M, N


def measure_loop(loop, freqs, seconds):
    """L(f) of the sampled loop measured in the time domain: a sine added to the torque on top of the
    (delayed) command c, L = -C/U over the second half (Hann window)."""
    A, B, C = loop.continuous()
    M, N = _rk4_sample_map(A, B, loop.dt)
    p = servo.controller_params(loop.design, loop.sensor.mode_code, np.full(3, loop.J), loop.dt)
    n = round(seconds / loop.dt)
    out = []
    for f in freqs:
        x, s, y, tau = np.zeros(len(A)), np.zeros(servo.CS_SIZE), np.zeros(3), np.zeros(3)
        ring = deque([0.0] * loop.d)
        u_rec, c_rec = np.empty(n), np.empty(n)
        for k in range(n):
            y[0] = C[0] @ x                                  # sampled at t_k, before the new torque
            servo.controller_step(s, p, y, tau)
            if loop.d:
                ring.append(tau[0])
                c = ring.popleft()
            else:
                c = tau[0]
            u = c + math.sin(2.0 * math.pi * f * k * loop.dt)
            x = M @ x + N * u
            u_rec[k], c_rec[k] = u, c
        half = n // 2
        e = np.hanning(n - half) * np.exp(-2j * math.pi * f * loop.dt * np.arange(half, n))
        out.append(-np.sum(e * c_rec[half:]) / np.sum(e * u_rec[half:]))
    return out


@pytest.mark.parametrize("mode, bw, delay, seconds", [("rate", 100.0, 1, 4.0), ("rate", 100.0, 0, 4.0),
                                                      ("angle", 30.0, 1, 10.0)])
def test_margins_equal_a_direct_frequency_response_simulation(sea_state, mode, bw, delay, seconds):
    options = bandwidth.StudyOptions(computation_delay_samples=delay)
    cfg = bandwidth.design_row(sea_state, mode, bw, options)
    assert cfg.command_delay_samples == 1 + delay                 # what the batch engine runs
    m = bandwidth.sampled_margins(cfg, delay)
    assert m.stable and m.phase_margin_deg == pytest.approx(45.0, abs=0.05)
    assert m.gain_margin_db >= 10.0 and m.lower_gain_margin_db <= -10.0
    loop = _loop(cfg, delay)
    L_gc, L_pc, L_lo = measure_loop(loop, [m.crossover_hz, m.phase_crossover_hz, m.lower_phase_crossover_hz],
                                    seconds)
    assert abs(L_gc) == pytest.approx(1.0, abs=2e-3)
    pm = 180.0 + math.degrees(np.angle(L_gc))
    assert pm == pytest.approx(m.phase_margin_deg, abs=0.1)
    assert pm / (360.0 * m.crossover_hz) == pytest.approx(m.delay_margin_s, rel=3e-3)
    for L, gm in ((L_pc, m.gain_margin_db), (L_lo, m.lower_gain_margin_db)):
        assert abs(np.angle(L)) == pytest.approx(math.pi, abs=2e-3)
        assert -20.0 * math.log10(abs(L)) == pytest.approx(gm, abs=0.03)
    assert L_pc == pytest.approx(loop.response(m.phase_crossover_hz), rel=2e-3)


def test_margins_are_where_the_closed_loop_goes_unstable(sea_state):
    """Gain times 10^(GM/20) and the delay margin in whole samples, just inside and just outside."""
    cfg = bandwidth.design_row(sea_state, "rate", 100.0, bandwidth.StudyOptions())
    m = bandwidth.sampled_margins(cfg, 1)

    def stable(gain=1.0, extra_delay=0):
        loop = _loop(cfg, 1 + extra_delay)
        loop.J *= gain                 # the controller's J scales the loop gain (the plant is already sampled)
        return loop.max_pole_radius() < 1.0

    for gm in (m.gain_margin_db, m.lower_gain_margin_db):
        k = 10.0 ** (gm / 20.0)
        assert stable(k * 0.97 ** np.sign(gm)) and not stable(k * 1.03 ** np.sign(gm))
    assert stable(1e-3) is False                                # conditionally stable: too little gain fails
    extra = m.delay_margin_s / cfg.dt
    assert stable(extra_delay=math.floor(extra)) and not stable(extra_delay=math.ceil(extra))


def test_the_simulation_models_loop_loses_its_margins_with_the_real_delays(sea_state):
    """The 100-Hz rate-mode loop designed on servo.AxisLoop (45 deg / 10 dB, 1 sample of command delay)."""
    cfg = bandwidth.design_row(sea_state, "rate", 100.0, bandwidth.StudyOptions())
    old_hz = servo.design_loop_hz(cfg.plant.inertia, cfg.plant.viscous_friction, cfg.sensor, cfg.servo, cfg.dt, 1)
    old = replace(cfg.servo, loop_hz=old_hz)
    sim = servo.margins(cfg.plant.inertia, cfg.plant.viscous_friction, cfg.sensor, old, cfg.dt, 1)
    assert old_hz == pytest.approx(15.8, abs=0.1)
    assert sim.phase_margin_deg == pytest.approx(45.0, abs=0.05) and sim.gain_margin_db == pytest.approx(14.2, abs=0.1)
    exact = [servo.margins(cfg.plant.inertia, cfg.plant.viscous_friction, cfg.sensor, old, cfg.dt, d,
                           model=servo.SampledLoop) for d in (0, 1)]
    assert exact[0].phase_margin_deg == pytest.approx(40.6, abs=0.2) and exact[0].gain_margin_db == pytest.approx(
        11.5, abs=0.2)
    assert exact[1].phase_margin_deg == pytest.approx(31.8, abs=0.2) and exact[1].gain_margin_db == pytest.approx(
        8.0, abs=0.2)
    # the loop designed with the real delays is slower: 9.5 Hz instead of 15.8
    assert cfg.servo.loop_hz == pytest.approx(9.49, abs=0.05)
    # half a sample of phase lead: AxisLoop with 1 + d samples has more phase margin than SampledLoop with d
    lead = servo.margins(cfg.plant.inertia, cfg.plant.viscous_friction, cfg.sensor, cfg.servo, cfg.dt, 2)
    half_sample_deg = 360.0 * lead.crossover_hz * 0.5 * cfg.dt
    assert lead.phase_margin_deg - 45.0 == pytest.approx(half_sample_deg, rel=0.25)


def test_computation_delay_must_be_a_whole_number_of_samples(sea_state):
    cfg = bandwidth.design_row(sea_state, "rate", 100.0, bandwidth.StudyOptions())
    for bad in (-1, 0.5):
        with pytest.raises(ValueError, match="computation delay"):
            _loop(cfg, bad)
