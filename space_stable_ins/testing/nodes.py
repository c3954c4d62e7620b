"""Nodes in a test: the environment of node processes (:data:`ROS_ENV`), :func:`spin_until` (a node, an
executor, the package's Spinner or a stepped graph), and the import of rclpy's message support without
third-party warnings (:func:`quiet_ros_imports`)."""

from __future__ import annotations

import contextlib
import time
import warnings
from collections.abc import Callable, Iterable
from typing import Any

ROS_ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
           "PYTHONUNBUFFERED": "1", "RCUTILS_LOGGING_BUFFERED_STREAM": "0", "RCUTILS_COLORIZED_OUTPUT": "0"}


def quiet_ros_imports() -> None:
    """Import what rclpy imports at the first message type (rosidl_generator_py -> rosidl_parser -> lark)
    with lark's DeprecationWarning (its ``import sre_parse``) silenced: it is lark's, not the test's."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"(lark|sre_parse|sre_constants)")
        warnings.filterwarnings("ignore", message="module 'sre_(parse|constants)' is deprecated",
                                category=DeprecationWarning)
        with contextlib.suppress(ImportError):
            import rosidl_generator_py  # noqa: F401 - imported for its side effect (lark loaded quietly)


def _waiter(target: Any) -> tuple[Callable[[float], Any], Callable[[], None]]:
    """(wait(timeout), done()) for a Spinner, an rclpy Executor, an rclpy Node or a stepped graph."""
    if hasattr(target, "wait") and hasattr(target, "drain"):            # nodes.spinner.Spinner
        return target.wait, lambda: None
    graph = getattr(target, "_graph", None)
    if graph is not None and hasattr(graph, "spin"):                    # testing.SteppedGraph
        return graph.spin.wait, lambda: None
    from rclpy.executors import Executor
    from rclpy.node import Node
    if isinstance(target, Executor):
        return (lambda t: target.spin_once(timeout_sec=t)), lambda: None
    if isinstance(target, Node):
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor(context=target.context)
        executor.add_node(target)

        def done() -> None:
            executor.remove_node(target)
            executor.shutdown(timeout_sec=0)
        return (lambda t: executor.spin_once(timeout_sec=t)), done
    raise TypeError(f"spin_until: cannot spin a {type(target).__name__} (give a node, an executor, a Spinner "
                    "or a stepped graph)")


def spin_until(target: Any, predicate: Callable[[], bool], timeout: float, procs: Iterable[Any] = (),
               step: float = 0.05) -> bool:
    """Spin ``target`` (an rclpy Node, an rclpy Executor, a nodes.spinner.Spinner or a stepped graph) until
    ``predicate()`` holds; True if it did within ``timeout`` s, else False.

    Raises :class:`~space_stable_ins.testing.GraphTestError` right away if one of ``procs`` (NodeProcess)
    exits meanwhile (unless the predicate became true), with its log.
    """
    from .graphs import GraphTestError
    wait, done = _waiter(target)
    deadline = time.monotonic() + timeout
    try:
        while True:
            if predicate():
                return True
            if time.monotonic() > deadline:
                return False
            for proc in procs:
                if not proc.alive():
                    if predicate():
                        return True
                    raise GraphTestError(f"{proc.name} exited early\n{proc.describe()}")
            wait(step)
    finally:
        done()
