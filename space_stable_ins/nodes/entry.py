"""Console-script entry points of the nodes (``ros2 run space_stable_ins <node>`` runs these).

Only the standard library is imported before the signal handlers are in place, so a Ctrl-C
during a node's start-up (numpy, scipy, rclpy imports) ends it quietly with status 130.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import signal
import sys


def _early_stop(signum, _frame):
    # nothing is held yet (run_node replaces this handler before rclpy.init); an exception raised
    # here could land in an import-lock or weakref callback, where Python prints and ignores it
    os._exit(128 + signum)


def _run(module):
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, _early_stop)
    status = importlib.import_module(f"space_stable_ins.nodes.{module}").main(sys.argv)
    # the node is shut down and its files closed: leave now.  In the interpreter's teardown (rclpy, Fast
    # DDS) the default handlers are back, and a stop signal then ended the node as killed by it (-2)
    # instead of with its status (seen when a launcher's SIGINT met a node finishing at end of stream)
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    os._exit(status if isinstance(status, int) else 0)


def sensor_simulator() -> None:
    return _run("sensor_simulator")


def gimbal_controller() -> None:
    return _run("gimbal_controller")


def mechanization() -> None:
    return _run("mechanization")


def error_monitor() -> None:
    return _run("error_monitor")


def bag_recorder() -> None:
    return _run("bag_recorder")


def bag_replay() -> None:
    return _run("bag_replay")


def bag_play() -> None:
    return _run("bag_play")
