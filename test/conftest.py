"""The project's own tests use the package's pytest plugin (space_stable_ins/pytest_plugin.py, loaded
through its ``pytest11`` entry point): ``ros_domain`` (a free ROS domain, localhost discovery),
``ros_env``, ``ros_context``, ``ssins_node``, ``spin_until``, ``ssins_graph``, ``ssins_bag``.

The node tests run with the Fast DDS profile ``ssins graph`` gives its nodes (20-ms heartbeats,
graph/runner.py FAST_DDS_PROFILE): a message dropped by a full shared-memory queue on a loaded
machine is then repaired in 20 ms, not 3 s.  Set before any DDS participant of a worker exists.
Hypothesis runs without its per-example deadline (profile ``ssins``).
"""

import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import settings

from space_stable_ins.graph.runner import FAST_DDS_PROFILE

# property tests: no per-example deadline (a loaded CI machine took 297 ms for a 0.07-ms example);
# the suite's timeout still bounds a test
settings.register_profile("ssins", deadline=None)
settings.load_profile("ssins")

if not os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE"):
    _profile = Path(tempfile.gettempdir()) / f"ssins-tests-fastdds-{os.getpid()}.xml"
    _profile.write_text(FAST_DDS_PROFILE)
    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(_profile)


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory):
    """The command-line sweep's and fuzzer's inputs (test_cli_sweep.make_inputs) and a working directory."""
    from test_cli_sweep import make_inputs
    root = tmp_path_factory.mktemp("cli")
    inputs = make_inputs(root / "in")
    (root / "cwd").mkdir()
    return root, inputs
