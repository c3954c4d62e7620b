"""The four-gimbal platform loop closed over topics (issue 9, graph part), lockstep.

sensor_simulator (PlatformSensorSimulatorCore) -> /ssins/comag/signal -> gimbal_controller
(servo.PlatformController) -> /ssins/gimbal/command -> sensor_simulator, the command of sample k
applied at sample k + the scenario's command delay; the mechanization integrates the indicated
rotation (/ssins/imu angular_velocity = Sample.omega_ind) as NavComputerCore does.

* config/platform_sea_state.yaml (four gimbals, 10-Hz rate-mode comagnetometer, 10 deg roll
  sea state, 1 kHz, delay 1 sample) for SECONDS s: the graph's navigation fixes equal
  ``batch.run`` with the servo on to TOLERANCE_NMI = 1e-9 nmile at every 1-s output (measured:
  1.6e-12 nmile over 10 s, 2.8e-12 over 20 s: the stepper's own difference from the batch kernel,
  test_platform.py; the navigation error itself reaches 4.4e-7 nmile in 10 s); the signal and the
  command are recorded per sample.  Wall time: about 23 s for the run, 16 s of it the simulator's
  lockstep loop (~600 samples/s: one DDS round trip per sample with delay 1, 2 cores);
* a command delay that takes the margin away (``command_delay_samples`` 100 samples = 100 ms) is
  refused by ``ssins graph`` before anything starts and by the simulator at its start (exit 2),
  the computed margins in the one line;
* a loop that diverges at run time (base motion beyond the comagnetometer's range) fails the run
  with the simulator's one line (exit 1), before the mechanization sees it.
"""

import pytest
import yaml

from space_stable_ins.core import batch, scenario
from space_stable_ins.resources import config_path
from space_stable_ins.testing import GraphTestError, assert_nav_matches

TOLERANCE_NMI = 1e-9
SECONDS = 10.0
BAD_DELAY = 100                 # samples: phase margin 45 deg -> below 0 (unstable)


def _scenario_file(tmp_path, **changes):
    raw = scenario.load(config_path("platform_sea_state.yaml")).raw
    raw.update(duration_h=SECONDS / 3600.0, output_interval_s=1.0, **changes)
    path = tmp_path / "platform.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def test_platform_graph_equals_batch_with_the_servo_on(ssins_graph, tmp_path):
    path = _scenario_file(tmp_path)
    run = ssins_graph(path)
    scn = scenario.load(path)
    n = round(scn.duration * scn.imu_rate)
    for topic in ("/ssins/imu", "/ssins/comag/signal", "/ssins/gimbal/command"):
        assert run.counts[topic] == n, (topic, run.counts)
    for topic in ("/ssins/gimbal/pickoffs", "/ssins/gimbal/rates", "/ssins/nav/fix"):
        assert run.counts[topic] == scn.n_nav, (topic, run.counts)
    ref = batch.run(scn)
    assert ref.platform is not None and max(abs(ref.lon_err_nmi)) > 1e-7        # something to compare
    worst = assert_nav_matches(run, ref, TOLERANCE_NMI)
    print(f"graph vs batch (servo on): {worst:.3g} nmile over {len(ref.t)} fixes; graph wall "
          f"{run.result.wall_s:.1f} s, simulator loop {run.result.run_wall_s:.1f} s")


def test_a_loop_without_margin_is_refused_at_start(ssins_graph, ssins_node, tmp_path):
    path = _scenario_file(tmp_path)
    with pytest.raises(GraphTestError, match=r"graph run not started: --param sensor_simulator"
                       r"\.command_delay_samples=100: platform servo loop refused \(closed loop unstable.*"
                       r"phase margin -?\d+\.\d deg at .* Hz, gain margin .*command delay 100 ms"):
        ssins_graph(path, params={"sensor_simulator": {"command_delay_samples": BAD_DELAY}})
    sim = ssins_node("sensor_simulator", params={"scenario_file": str(path), "command_delay_samples": BAD_DELAY,
                                                 "pacing": "lockstep"})
    assert sim.wait(60) == 2, sim.describe()
    log = sim.log()
    assert "parameter error: parameter 'command_delay_samples' (100): platform servo loop refused" in log
    assert "phase margin" in log and "Traceback" not in log


def test_a_diverging_loop_fails_the_run_with_one_line(ssins_graph, tmp_path):
    path = _scenario_file(tmp_path, imu_rate_hz=200.0, motion={"roll_amp_deg": 25.0, "pitch_amp_deg": 10.0,
                                                              "wave_period_s": 6.0})
    raw = yaml.safe_load(path.read_text())
    raw["platform"].update(coulomb_friction_nm=0.5, servo={"loop_hz": 0.3})
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    with pytest.raises(GraphTestError, match=r"sensor_simulator.*platform loop diverged at t = 0\.\d+ s: "
                       r"comagnetometer saturated"):
        ssins_graph(path)
