"""pytest plugin (entry point ``pytest11``): test your own ROS nodes against the simulated INS (docs/testing.md).

Fixtures: ``ros_domain``, ``ros_env``, ``ros_context``, ``ssins_node``, ``spin_until``, ``ssins_graph``,
``ssins_stepped``, ``ssins_reference``, ``ssins_pool``, ``ssins_bag`` (``pytest --fixtures`` shows each one's
docstring).  A few ROS domains per test process (per pytest-xdist worker), leased at the first use, held
for the session and taken in turn by its tests.  Suites that use none of the fixtures are not touched:
nothing runs at import or collection but the registration of the ``ssins_pooled`` marker (a test of
pooled statistics runs after the tests it pools).
"""

from __future__ import annotations

import gc
import os
from collections.abc import Callable, Generator, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    import rclpy.context

    from .testing import BagData, GraphRun, NodeProcess, RunPool, SteppedGraph

_ENV_KEYS = ("ROS_DOMAIN_ID", "ROS_STATIC_PEERS")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "ssins_pooled: a test of statistics pooled over other tests' runs "
                            "(ssins_pool): run after them")


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests marked ``ssins_pooled`` last, in their order (pytest-xdist hands tests out in this order)."""
    pooled = [i for i in items if i.get_closest_marker("ssins_pooled")]
    if pooled:
        items[:] = [i for i in items if not i.get_closest_marker("ssins_pooled")] + pooled


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item,
                              call: pytest.CallInfo[None]) -> Generator[None, pytest.TestReport, pytest.TestReport]:
    """A test that was to add to a pool (``ssins_pool``) and failed or was skipped: its pools know at once."""
    report = yield
    pools = getattr(item, "_ssins_pools", None)
    if pools and (report.failed or report.skipped) and not item.get_closest_marker("ssins_pooled"):
        for pool in pools:
            pool.failed(item.nodeid, f"{report.outcome} in {report.when}")
    return report


#: domains a test process holds and takes in turn: a test's processes (and their DDS participants, which
#: linger a little after a kill) are never on the next test's domain
WORKER_DOMAINS = 3


class WorkerDomains:
    """The domains of one test process: :meth:`next` gives them in turn; ``int()`` the first."""

    def __init__(self, domains: list) -> None:
        self.domains = domains
        self._turn = 0

    def next(self) -> int:
        domain = self.domains[self._turn % len(self.domains)]
        self._turn += 1
        return domain

    def __int__(self) -> int:
        return self.domains[0]

    def __index__(self) -> int:
        return self.domains[0]


@pytest.fixture(scope="session")
def ssins_worker_domain(tmp_path_factory: pytest.TempPathFactory) -> Iterator[WorkerDomains]:
    """The ROS domains of this test process (each pytest-xdist worker its own, zero cross-talk between
    workers): :data:`WORKER_DOMAINS` chosen free (a lock file and a probe for other nodes), held until
    the session ends; each test takes the next (``ros_domain``), so no test runs on the domain the one
    before it used.  ``int()`` of it is the first (``ssins_reference`` runs there).  Before its probe (the
    process's first DDS participant) it points Fast DDS at the graph's profile (20-ms heartbeats:
    graph/launch.py FAST_DDS_PROFILE) unless FASTRTPS_DEFAULT_PROFILES_FILE is set."""
    from .graph.domain import lease_domain
    from .graph.launch import FAST_DDS_PROFILE
    from .testing import ROS_ENV, quiet_ros_imports
    quiet_ros_imports()
    os.environ.update({k: v for k, v in ROS_ENV.items() if k not in os.environ})
    if not os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE"):
        profile = tmp_path_factory.mktemp("ssins-dds") / "fastdds_graph.xml"
        profile.write_text(FAST_DDS_PROFILE)
        os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile)
    leases = [lease_domain(None, environ={}, probe_s=0.5) for _ in range(WORKER_DOMAINS)]
    yield WorkerDomains([lease.domain for lease in leases])
    for lease in leases:
        lease.release()


@pytest.fixture
def ros_domain(ssins_worker_domain: WorkerDomains) -> Iterator[int]:
    """This test's ROS_DOMAIN_ID (the next of the test process's domains, ``ssins_worker_domain``) in
    os.environ, with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (discovery never leaves the machine);
    os.environ is restored after the test.  Everything a test starts through these fixtures is gone
    before the next test."""
    from .testing import ROS_ENV
    domain = ssins_worker_domain.next()
    saved = {k: os.environ.get(k) for k in (*_ENV_KEYS, *ROS_ENV)}
    os.environ.update(ROS_ENV, ROS_DOMAIN_ID=str(domain))
    os.environ.pop("ROS_STATIC_PEERS", None)
    try:
        yield domain
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture
def ros_env(ros_domain: int) -> dict[str, str]:
    """The environment (a dict) for node subprocesses on the test's domain."""
    return dict(os.environ)


@pytest.fixture
def ros_context(ros_domain: int) -> Iterator[rclpy.context.Context]:
    """An initialised ``rclpy.Context`` on the test's domain (no rclpy signal handlers); its executors and
    nodes are destroyed after the test, then the context (its DDS participant leaves the domain)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain, signal_handler_options=SignalHandlerOptions.NO)
    yield ctx
    _destroy_entities(ctx)
    rclpy.try_shutdown(context=ctx)
    ctx.destroy()


def _destroy_entities(ctx):
    """Shut down the executors and destroy the nodes left on ``ctx``, executors first.  Left to the
    garbage collector, their reference cycles go in any order, and rclpy once segfaulted there
    (gc.get_objects still holds the unreachable ones, so they are found before any collection)."""
    from rclpy.executors import Executor
    from rclpy.node import Node

    from .nodes.spinner import Spinner
    left = [o for o in gc.get_objects() if isinstance(o, (Executor, Node)) and o.context is ctx]
    # the EventsExecutor is a pybind11 object the collector does not track: through the Spinner that holds it
    # (left running, it kept the test's participant on the domain, seen by later tests as a foreign node)
    for spinner in [o for o in gc.get_objects() if isinstance(o, Spinner) and o.executor.context is ctx]:
        spinner.shutdown()
    for executor in (o for o in left if isinstance(o, Executor)):
        executor.shutdown(timeout_sec=1.0)
    for node in (o for o in left if isinstance(o, Node)):
        node.destroy_node()
    del left
    gc.collect()


@pytest.fixture
def ssins_node(ros_env: dict[str, str], tmp_path: Path) -> Iterator[Callable[..., NodeProcess]]:
    """``ssins_node(command, params={...}, remaps={...}, params_file=..., name=...)`` starts one node as a
    process on the test's domain: ``command`` a console script ("mechanization") or an argv list (your own
    node); returns a :class:`space_stable_ins.testing.NodeProcess` (``alive()``, ``log()``, ``stop()``),
    stopped at teardown."""
    from .testing import NodeProcess, node_args
    procs: list[NodeProcess] = []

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
def spin_until_fixture() -> Callable[..., bool]:
    """``spin_until(node_or_executor, predicate, timeout, procs=())``: spin an rclpy Node, an rclpy Executor,
    a Spinner or a stepped graph until ``predicate()`` holds; True if it did within ``timeout`` s.  It fails
    at once, with the log, if one of ``procs`` (from ``ssins_node``) exits meanwhile."""
    from .testing import spin_until
    return spin_until


@pytest.fixture
def ssins_graph(ros_domain: int, tmp_path: Path) -> Callable[..., GraphRun]:
    """``ssins_graph(scenario="default", hours=..., replace={node: argv}, extra_nodes={name: argv},
    lockstep_on=[topic, ...], params={node: {...}}, timeout=s, window=samples, pacing="lockstep")`` runs the
    graph on the test's domain and returns a :class:`space_stable_ins.testing.GraphRun` (``.topic(name)``,
    ``.nav``, ``.truth``, ``.errors``, ``.counts``, ``.summary``, ``.result``).  ``scenario``: a path, a
    shipped scenario's name, a dict of overrides or a Scenario.  The project's nodes run in this process
    (one executor: bench/bench_plugin.py measures a run), your nodes as processes; ``lockstep_on`` makes the
    simulator wait for your node's output topic.  A failed run raises one line naming the node, its exit
    code and its log tail; everything is torn down, also when the test fails."""
    from .testing import run_graph
    count = [0]

    def run(scenario="default", **kw):
        count[0] += 1
        return run_graph(tmp_path / f"graph{count[0]}", scenario, domain_id=ros_domain, **kw)

    return run


@pytest.fixture
def ssins_stepped(ros_domain: int, tmp_path: Path) -> Iterator[Callable[..., SteppedGraph]]:
    """``graph = ssins_stepped(scenario="default", hours=..., ...)`` (the options of ``ssins_graph``): the graph
    started and stopped before the first sample; sim time moves only when the test says so:
    ``graph.step(n)`` (n IMU samples), ``graph.run_until(t_s)``, each returning once the samples are processed;
    ``graph.capture(topic)`` keeps every message of a topic (``.messages``, ``.stamps``, ``.array(field)``);
    ``graph.finish()`` runs to the end and gives the GraphRun.  Stopped at teardown."""
    from .testing import stepped_graph
    graphs: list[SteppedGraph] = []

    def start(scenario="default", **kw):
        g = stepped_graph(tmp_path / f"stepped{len(graphs) + 1}", scenario, domain_id=ros_domain, **kw)
        graphs.append(g)
        return g

    yield start
    for g in graphs:
        g.close()


@pytest.fixture(scope="session")
def ssins_reference(ssins_worker_domain: WorkerDomains,
                    tmp_path_factory: pytest.TempPathFactory) -> Callable[..., GraphRun]:
    """``ssins_reference(scenario="default", hours=..., **options)``: a GraphRun made once per test process
    and kept for the session (the same arguments give the same run): the reference that several tests
    compare against, paid for once."""
    from .testing import run_graph
    runs = {}

    def get(scenario="default", **kw):
        key = repr((scenario, sorted(kw.items())))
        if key not in runs:
            runs[key] = run_graph(tmp_path_factory.mktemp("ssins-reference"), scenario,
                                  domain_id=int(ssins_worker_domain), **kw)
        return runs[key]

    return get


def session_shared_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """This pytest session's directory that every pytest-xdist worker sees: the parent of the workers'
    temporary directories; without xdist the session's own (its parent holds earlier sessions)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@pytest.fixture
def ssins_pool(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], RunPool]:
    """``pool = ssins_pool("name")``: runs gathered across tests (and pytest-xdist workers) for pooled statistics:
    ``pool.add(run)`` in each parametrised test; ``pool.runs(n)`` in the test marked
    ``@pytest.mark.ssins_pooled`` (run last) waits until the pool holds n runs and returns them (at once an
    error naming the tests that failed before adding theirs)."""
    from .testing import RunPool
    shared = session_shared_dir(tmp_path_factory)
    request.node._ssins_pools = []

    def pool(name):
        p = RunPool(shared / "ssins-pools", name)
        request.node._ssins_pools.append(p)
        return p
    return pool


@pytest.fixture
def ssins_bag() -> type[BagData]:
    """``ssins_bag(path)`` -> :class:`space_stable_ins.testing.BagData`: any graph or batch bag's topics as
    numpy arrays (``.topic("/ssins/nav/fix").latitude``, ``.stamps``, ``.position_covariance``)."""
    from .testing import BagData
    return BagData
