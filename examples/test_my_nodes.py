"""Testing your own ROS nodes against the simulated INS (docs/testing.md): the plugin's fixtures come with the
installed package (entry point ``pytest11``, no conftest).  Each test shows one point:

* a plain rclpy node (no space_stable_ins import), slow (2 ms per IMU message), in lockstep: it misses no sample;
* your mechanization replacing the project's: it matches the project's run; a deliberate bias fails the budget;
* sim time in the test's hands: step, look at the messages so far, step again;
* ``spin_until`` on your own rclpy node;
* NEES and budget over a Monte Carlo of seeds, pooled across pytest-xdist workers: the honest covariance
  passes, the 2x overconfident one fails.

    pytest -n 2 examples/          (or without -n; -s prints the failure messages the tests provoke)
"""

import os
import sys
from pathlib import Path

import numpy as np
import pytest

from space_stable_ins.testing import (
    assert_nav_matches,
    assert_nees,
    assert_within_budget,
    monte_carlo_scenario,
    spin_until,
)

HERE = Path(__file__).parent
SLOW_LISTENER = [sys.executable, str(HERE / "slow_imu_listener.py")]
INTEGRITY = [sys.executable, str(HERE / "my_integrity_monitor.py")]
MY_MECH = [sys.executable, str(HERE / "my_mechanization.py")]
HOURS = 0.003                   # 10.8 s of simulated time: 2,160 IMU samples at 200 Hz, 108 fixes at 10 Hz
SEEDS = range(int(os.environ.get("MC_SEEDS", "8")))     # MC_SEEDS=32 pytest ...: a sharper pooled NEES


def test_a_slow_plain_node_in_lockstep_misses_no_sample(ssins_graph):
    run = ssins_graph("default", hours=HOURS, extra_nodes={"slow_listener": SLOW_LISTENER},
                      lockstep_on=["/my/imu_seen"], timeout=60)
    seen = run.topic("/my/imu_seen")                    # recorded, as arrays: .stamps and one per field
    imu = run.topic("/ssins/imu")
    assert len(seen) == len(imu) == 2160
    assert np.array_equal(seen.vector.x, np.arange(1, 2161))           # in order, none lost
    assert np.allclose(seen.stamps, imu.stamps) and np.array_equal(seen.vector.y, imu.linear_acceleration.x)


def test_my_mechanization_matches_the_project_s(ssins_graph, ssins_reference):
    reference = ssins_reference("default", hours=HOURS)              # made once per test process
    mine = ssins_graph("default", hours=HOURS, replace={"mechanization": MY_MECH})
    assert mine.counts["/ssins/nav/fix"] == reference.counts["/ssins/nav/fix"] == 108
    assert_nav_matches(mine, reference, tol_nmi=1e-9)
    assert_within_budget(mine)                  # 3 sigma of the covariance analysis of the scenario


def test_a_deliberate_bias_is_caught(ssins_graph, ssins_reference):
    wrong = ssins_graph("default", hours=HOURS, replace={"mechanization": [*MY_MECH, "--bias-ug", "10"]})
    with pytest.raises(AssertionError, match=r"beyond the budget .* worst 2\.\d+x the budget") as failure:
        assert_within_budget(wrong)                     # 10 ug on x: twice the 3-sigma budget
    print(f"\nthe deliberate bias is caught with:\n  {failure.value}")
    with pytest.raises(AssertionError, match="navigation differs from the reference"):
        assert_nav_matches(wrong, ssins_reference("default", hours=HOURS), tol_nmi=1e-7)


def test_sim_time_in_the_test_s_hands(ssins_stepped):
    graph = ssins_stepped("default", hours=HOURS, extra_nodes={"slow_listener": SLOW_LISTENER},
                          lockstep_on=["/my/imu_seen"], timeout=60)
    fixes = graph.capture("/ssins/nav/fix")
    seen = graph.capture("/my/imu_seen", "geometry_msgs/msg/Vector3Stamped")
    graph.step(100)                                     # 100 IMU samples: 0.5 s
    assert graph.sim_time == pytest.approx(0.5) and len(fixes) == 5 and len(seen) == 100
    graph.run_until(2.0)
    assert len(fixes) == 20 and seen.array("vector.x")[-1] == 400
    assert fixes.stamps[-1] == pytest.approx(2.0)
    run = graph.finish()                                # the rest, then the whole run
    assert run.counts["/ssins/nav/fix"] == 108 and len(seen) == 2160


def test_spin_until_on_my_own_node(ros_context, ssins_stepped):
    from rclpy.node import Node
    from sensor_msgs.msg import NavSatFix
    node = Node("my_test_listener", context=ros_context)
    got = []
    node.create_subscription(NavSatFix, "/ssins/truth/fix", got.append, 100)
    graph = ssins_stepped("default", hours=HOURS)
    graph.step(200)                                     # 10 truth fixes, to a node of another context
    assert spin_until(node, lambda: len(got) >= 10, timeout=30)
    assert got[-1].header.stamp.sec == 1


@pytest.mark.parametrize("seed", SEEDS)
def test_monte_carlo_run(ssins_graph, ssins_pool, seed):
    run = ssins_graph(monte_carlo_scenario("default", seed), hours=HOURS,
                      extra_nodes={"integrity_monitor": INTEGRITY}, lockstep_on=["/my/fix", "/my/fix_overconfident"])
    # each seed's error within 4 sigma of the nominal error model at every fix (at 3 sigma about one run in
    # ten of a consistent error model goes beyond somewhere: seed 5 does, 3.05 sigma east at t = 1.4 s)
    assert_within_budget(run, budget="default", n_sigma=4)
    ssins_pool("integrity").add(run)


@pytest.mark.ssins_pooled
def test_pooled_nees_over_the_seeds(ssins_pool):
    runs = ssins_pool("integrity").runs(len(SEEDS))
    honest = assert_nees(runs, "/my/fix")               # chi-square bounds at 95 %, 2 dof per run
    assert 0.5 < honest.variance_ratio < 2.0
    with pytest.raises(AssertionError, match="overconfident") as failure:
        assert_nees(runs, "/my/fix_overconfident")
    print(f"\nthe 2x overconfident covariance is caught with:\n  {failure.value}")
