"""pytest plugin (entry point ``pytest11``): test your own ROS nodes against the simulated INS.

Fixtures (README "Testing your own nodes"): ``ros_domain`` (a free ROS domain, localhost
discovery, the environment restored afterwards; safe under pytest-xdist), ``ros_env``,
``ros_context``, ``ssins_node`` (start a node as a process, stopped at teardown), ``spin_until``,
``ssins_graph`` (the graph with any node replaced by your command; returns a
:class:`space_stable_ins.testing.GraphRun`) and ``ssins_bag`` (a bag as numpy arrays).  Suites
that use none of them are not touched: nothing runs at import or collection.
"""

import gc
import os

import pytest


@pytest.fixture
def ros_domain():
    """A free ROS_DOMAIN_ID for this test (the launcher's check: lock file + probe), with
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; os.environ is restored afterwards."""
    from .graph.domain import lease_domain
    from .testing import ROS_ENV
    saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_STATIC_PEERS", *ROS_ENV)}
    lease = lease_domain(None, environ={}, probe_s=0.5)
    os.environ.update(ROS_ENV, ROS_DOMAIN_ID=str(lease.domain))
    os.environ.pop("ROS_STATIC_PEERS", None)
    try:
        yield lease.domain
    finally:
        lease.release()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture
def ros_env(ros_domain):
    """The environment for node subprocesses on the test's domain."""
    return dict(os.environ)


@pytest.fixture
def ros_context(ros_domain):
    """An initialised ``rclpy.Context`` on the test's domain (no rclpy signal handlers)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain, signal_handler_options=SignalHandlerOptions.NO)
    yield ctx
    _destroy_entities(ctx)              # the test's executors and nodes go first, then the context,
    rclpy.try_shutdown(context=ctx)     # so that its DDS participant leaves the domain before the next test
    ctx.destroy()


def _destroy_entities(ctx):
    """Shut down the executors and destroy the nodes left on ``ctx``, executors first.  Left to the
    garbage collector, their reference cycles go in any order, and rclpy once segfaulted there
    (gc.get_objects still holds the unreachable ones, so they are found before any collection)."""
    from rclpy.executors import Executor
    from rclpy.node import Node
    left = [o for o in gc.get_objects() if isinstance(o, (Executor, Node)) and o.context is ctx]
    for executor in (o for o in left if isinstance(o, Executor)):
        executor.shutdown(timeout_sec=1.0)
    for node in (o for o in left if isinstance(o, Node)):
        node.destroy_node()
    del left
    gc.collect()


@pytest.fixture
def ssins_node(ros_env, tmp_path):
    """``ssins_node("mechanization", params={...}, remaps={...}, params_file=..., name=...)`` (a console
    script or an argv list) -> :class:`space_stable_ins.testing.NodeProcess`; stopped at teardown."""
    from .testing import NodeProcess, node_args
    procs = []

    def start(command, params=None, remaps=None, params_file=None, name=None, extra_args=()):
        label = name or (command if isinstance(command, str) else os.path.basename(str(command[-1])))
        log = tmp_path / f"{label}-{len(procs)}.log"
        proc = NodeProcess.console(command, node_args(params, remaps, params_file, name, extra_args), ros_env,
                                   log, name=label)
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        proc.stop()


@pytest.fixture(name="spin_until")
def spin_until_fixture():
    from .testing import spin_until
    return spin_until


@pytest.fixture
def ssins_graph(ros_domain, tmp_path):
    """``ssins_graph(scenario, hours=..., pacing="lockstep", replace={node: argv}, extra_nodes={name: argv},
    params={node: {...}})`` runs the graph on the test's domain and returns a GraphRun; a failed
    run raises one line naming the node, its exit code and its log tail.  Every process is torn
    down, also when the test fails or is interrupted."""
    from .testing import run_graph
    count = [0]

    def run(scenario="default", **kw):
        count[0] += 1
        return run_graph(tmp_path / f"graph{count[0]}", scenario, domain_id=ros_domain, **kw)

    return run


@pytest.fixture
def ssins_bag():
    """``ssins_bag(path)`` -> :class:`space_stable_ins.testing.BagData` (topics as numpy arrays)."""
    from .testing import BagData
    return BagData
