"""Test helpers for users' ROS nodes against the simulated INS: the pytest plugin's user API (docs/testing.md).

* runs: :func:`run_graph` (``ssins_graph``), :func:`stepped_graph` (``ssins_stepped``) -> :class:`GraphRun`,
  failures as :class:`GraphTestError` (one line naming the node, its exit code, its log tail);
* arrays: :class:`BagData` / :class:`TopicData` (any bag's topics, one array per field);
* assertions: :func:`assert_nav_matches`, :func:`assert_nees`, :func:`assert_within_budget`;
  Monte Carlo: :func:`monte_carlo_scenario`, :class:`RunPool` (``ssins_pool``);
* nodes: :class:`NodeProcess` (``ssins_node``), :func:`spin_until`.

No rclpy import at module level.
"""

from ..graph.supervisor import NodeProcess, executable, format_param, node_args
from .arrays import BagData, TopicData
from .compare import assert_nav_matches
from .graphs import GraphRun, GraphTestError, SteppedGraph, run_graph, scenario_file, stepped_graph
from .nodes import ROS_ENV, quiet_ros_imports, spin_until
from .stats import (
    BudgetResult,
    NeesResult,
    RunPool,
    assert_nees,
    assert_within_budget,
    budget_sigma,
    enu_errors,
    monte_carlo_scenario,
    nees,
)

__all__ = ["ROS_ENV", "BagData", "BudgetResult", "GraphRun", "GraphTestError", "NeesResult", "NodeProcess",
           "RunPool", "SteppedGraph", "TopicData", "assert_nav_matches", "assert_nees", "assert_within_budget",
           "budget_sigma", "enu_errors", "executable", "format_param", "monte_carlo_scenario", "nees", "node_args",
           "quiet_ros_imports", "run_graph", "scenario_file", "spin_until", "stepped_graph"]
