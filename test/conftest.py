"""Shared fixtures for tests that run ROS 2 nodes (rclpy from PyPI wheels, Fast DDS on loopback).

* ``ros_domain_id``: a ROS_DOMAIN_ID of its own for every test:
  ``SSINS_TEST_DOMAIN_BASE`` (default 60) + xdist worker number *
  ``SSINS_TEST_DOMAIN_BLOCK`` (default 10) + a per-process counter modulo the
  block.  With ``pytest -n 2`` the tests use 60..79.  Tests of one worker run
  one after the other and every test stops its nodes, so reusing an id after
  ``block`` tests is safe.
* ``ros_env``: the environment for node subprocesses (the domain id,
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, ``RMW_IMPLEMENTATION=rmw_fastrtps_cpp``,
  unbuffered logging); the same variables are set in ``os.environ`` for the
  test's own rclpy.
* ``ros_context``: an initialised ``rclpy.Context`` on the test's domain
  (no rclpy signal handlers in the test process), shut down at teardown;
  create nodes with ``rclpy.create_node(name, context=ros_context)``.
* ``start_node``: ``start_node("mechanization", params={...}, remaps={...},
  params_file=path, name=None)`` starts ``<venv>/bin/<executable> --ros-args ...``
  as a subprocess (stdout+stderr to a log file) and returns a
  :class:`NodeProcess`; every node still running at teardown gets SIGINT
  (then SIGTERM, SIGKILL).  ``proc.log()`` gives its output for assertion
  messages.
* ``spin_until(spinner_or_executor, predicate, timeout, procs=())``: spin
  until ``predicate()``; fails early (with the logs) if one of ``procs`` dies.
"""

import itertools
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

DOMAIN_BASE = int(os.environ.get("SSINS_TEST_DOMAIN_BASE", "60"))
DOMAIN_BLOCK = int(os.environ.get("SSINS_TEST_DOMAIN_BLOCK", "10"))
_counter = itertools.count()


def _worker_number():
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    digits = "".join(ch for ch in worker if ch.isdigit())
    return int(digits or 0)


def node_executable(name):
    """Path of a console script of the venv running the tests (falls back to PATH)."""
    candidate = Path(sys.executable).parent / name
    if candidate.exists():
        return str(candidate)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"node executable {name!r} not found next to {sys.executable} or on PATH")
    return found


def format_param(value):
    """A Python value as the text of ``-p name:=value``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(format_param(v) for v in value) + "]"
    return str(value)


class NodeProcess:
    """A node started as a subprocess; output goes to ``log_path``."""

    def __init__(self, executable, args, env, log_path):
        self.executable = executable
        self.args = list(args)
        self.log_path = Path(log_path)
        self._log_fh = open(self.log_path, "wb")
        self.proc = subprocess.Popen([node_executable(executable)] + self.args, env=env,
                                     stdout=self._log_fh, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)

    def __repr__(self):
        return f"<NodeProcess {self.executable} pid {self.proc.pid} rc {self.proc.returncode}>"

    @property
    def returncode(self):
        return self.proc.poll()

    def alive(self):
        return self.proc.poll() is None

    def log(self):
        if not self._log_fh.closed:
            self._log_fh.flush()
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def describe(self):
        return f"--- {self.executable} (rc {self.proc.poll()}) log:\n{self.log()}"

    def wait(self, timeout):
        """Wait for the exit; returns the exit status (raises subprocess.TimeoutExpired)."""
        return self.proc.wait(timeout=timeout)

    def stop(self, timeout=10.0):
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit status."""
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            if self.proc.poll() is not None:
                break
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
        self._log_fh.close()
        return self.proc.poll()


@pytest.fixture
def ros_domain_id():
    return DOMAIN_BASE + _worker_number() * DOMAIN_BLOCK + next(_counter) % DOMAIN_BLOCK


@pytest.fixture
def ros_env(ros_domain_id, monkeypatch):
    values = {"ROS_DOMAIN_ID": str(ros_domain_id),
              "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
              "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
              "PYTHONUNBUFFERED": "1",
              "RCUTILS_LOGGING_BUFFERED_STREAM": "0",
              "RCUTILS_COLORIZED_OUTPUT": "0"}
    for key, value in values.items():
        monkeypatch.setenv(key, value)
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    env = dict(os.environ)
    env.update(values)
    return env


@pytest.fixture
def ros_context(ros_env, ros_domain_id):
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id, signal_handler_options=SignalHandlerOptions.NO)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.fixture
def start_node(ros_env, tmp_path):
    procs = []

    def start(executable, params=None, remaps=None, params_file=None, name=None, extra_args=()):
        args = ["--ros-args"]
        if name:
            args += ["-r", f"__node:={name}"]
        if params_file:
            args += ["--params-file", str(params_file)]
        for key, value in (params or {}).items():
            args += ["-p", f"{key}:={format_param(value)}"]
        for src, dst in (remaps or {}).items():
            args += ["-r", f"{src}:={dst}"]
        args += list(extra_args)
        log = tmp_path / f"{name or executable}-{len(procs)}.log"
        proc = NodeProcess(executable, args, ros_env, log)
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        proc.stop()


def spin_until(spinner, predicate, timeout, procs=(), step=0.05):
    """Spin (a common.Spinner or an rclpy executor) until ``predicate()``; True if it came true.

    Fails the test right away if one of ``procs`` exits meanwhile (unless the
    predicate became true).
    """
    deadline = time.monotonic() + timeout
    wait = getattr(spinner, "wait", None) or (lambda t: spinner.spin_once(timeout_sec=t))
    while True:
        if predicate():
            return True
        if time.monotonic() > deadline:
            return False
        for proc in procs:
            if not proc.alive():
                if predicate():
                    return True
                pytest.fail(f"{proc.executable} exited early\n{proc.describe()}")
        wait(step)


@pytest.fixture(name="spin_until")
def spin_until_fixture():
    return spin_until
