"""The nodes' executor: rclpy's ``EventsExecutor`` (public API), with every subscription callback guarded.

rclpy's ``SingleThreadedExecutor`` rebuilds its wait set for every callback (some 0.3-0.6 ms per
message); the events executor takes each ready message in C++ and calls the Python callback
directly, at the cost of a raw take (bench/bench_graph.py, docs/benchmarks.md).  A callback that
raises drops its message with a throttled error line (one bad message never kills a node);
:class:`Stopped`, :class:`Finished` and the node errors raised in a callback or a timer end the
node once the executor has returned (never an exception through rclpy's C++ executor).  The
events executor has no guard conditions, so a stop signal is seen at the end of the current wait,
at most :data:`SLICE_S` later.  rclpy 7.1's events executor passes a callback that takes the
message info one (message, info) tuple: the guard unpacks it.
"""

from __future__ import annotations

import functools
import inspect
import io
import os
import sys
import time
from typing import Any

from .process import Finished, NodeParameterError, NodeRuntimeError, Stopped, stop_requested

SLICE_S = 0.1               # longest single wait in the executor (the stop-signal latency)
_PROPAGATE = (Stopped, Finished, NodeRuntimeError, NodeParameterError)


def events_executor(context: Any) -> Any:
    """rclpy's EventsExecutor on ``context``.  It enables faulthandler on ``sys.stderr``, which has no file
    descriptor where stderr is captured (pytest, the launcher in a test): then on the process's own."""
    from rclpy.experimental import EventsExecutor
    try:
        sys.stderr.fileno()
    except (AttributeError, OSError, io.UnsupportedOperation):
        saved, sys.stderr = sys.stderr, sys.__stderr__
        try:
            return EventsExecutor(context=context)
        finally:
            sys.stderr = saved
    return EventsExecutor(context=context)


def steady_clock() -> Any:
    """A steady clock for timers that must run whatever the ROS time (sim time may stand still)."""
    from rclpy.clock import Clock, ClockType
    return Clock(clock_type=ClockType.STEADY_TIME)


class Spinner:
    """Run a node's callbacks: :meth:`drain` what is ready, :meth:`wait` for the next one,
    :meth:`spin_for` a while, :meth:`spin` until a stop signal.

    ``poll_s``: :meth:`wait` sleeps that long and then drains (one wake-up per batch of messages,
    the recorder's choice) instead of waking at each message.  ``share``: another node's Spinner
    whose executor this node joins.  ``watchdog``: called by :meth:`check_stop` (it may raise).
    """

    def __init__(self, node: Any, poll_s: float | None = None, share: Spinner | None = None) -> None:
        from rclpy.task import Future
        self.node = node
        self.poll_s = poll_s
        self.executor: Any = share.executor if share is not None else events_executor(node.context)
        self.executor.add_node(node)
        self._peers: list[Spinner] = share._peers if share is not None else []
        self._peers.append(self)
        self.watchdog: Any = None
        self._never = Future()
        self.callbacks = 0              # subscription callbacks run
        self.callback_errors: dict[str, int] = {}   # topic -> messages whose callback raised (dropped)
        self._raised: BaseException | None = None
        self._guarded: set[int] = set()
        self._guard_new()

    # -- callbacks -------------------------------------------------------------
    def _guard_new(self) -> None:
        for sub in self.node.subscriptions:
            if id(sub) not in self._guarded:
                self._guarded.add(id(sub))
                sub.callback = self._guard(sub.callback, sub.topic_name)
        for timer in self.node.timers:
            if id(timer) not in self._guarded:
                self._guarded.add(id(timer))
                timer.callback = self._guard_timer(timer.callback)

    def _entities(self) -> int:
        return len(list(self.node.subscriptions)) + len(list(self.node.timers))

    def _guard_timer(self, callback: Any) -> Any:
        @functools.wraps(callback)
        def guarded() -> None:
            try:
                callback()
            except _PROPAGATE as exc:
                self._raised = self._raised or exc
        # rclpy's events executor passes no TimerInfo then (a function attribute, not in the type of a function)
        guarded.__signature__ = inspect.Signature()  # type: ignore[attr-defined]
        return guarded

    def _guard(self, callback: Any, topic: str) -> Any:
        with_info = len(inspect.signature(callback).parameters) == 2

        @functools.wraps(callback)
        def guarded(*args: Any) -> None:
            if with_info and len(args) == 1:    # rclpy 7.1's events executor passes (msg, info) as one tuple
                args = args[0]
            self.callbacks += 1
            try:
                callback(*args)
            except _PROPAGATE as exc:
                self._raised = self._raised or exc
            except Exception as exc:        # noqa: BLE001 - one bad message never kills a node
                self._callback_failed(topic, exc)
        # rclpy picks the callback type from it (a function attribute, not in the type of a function)
        guarded.__signature__ = inspect.signature(callback)  # type: ignore[attr-defined]
        return guarded

    def _callback_failed(self, topic: str, exc: Exception) -> None:
        if os.environ.get("SSINS_DEBUG"):
            raise exc
        n = self.callback_errors[topic] = self.callback_errors.get(topic, 0) + 1
        if n == 1 or n % 1000 == 0:
            self.node.get_logger().error(f"{topic}: a message could not be processed ({type(exc).__name__}: "
                                         f"{exc}); dropped [{n} so far]")

    def _reraise(self) -> None:
        if self._raised is not None:
            exc, self._raised = self._raised, None
            raise exc

    def take_raised(self) -> BaseException | None:
        """What a callback of this node raised to end it (Finished, Stopped, a node error), once; or None."""
        exc, self._raised = self._raised, None
        return exc

    def _guard_peers(self) -> None:
        for s in self._peers:
            if len(s._guarded) != s._entities():
                s._guard_new()

    # -- running ---------------------------------------------------------------
    def drain(self) -> int:
        """Run the callbacks of what is ready now (messages, due timers); returns the messages taken."""
        n0 = self.callbacks
        self._guard_peers()
        self.executor.spin_until_future_complete(self._never, timeout_sec=0)
        self._reraise()
        return self.callbacks - n0

    def wait(self, timeout_sec: float) -> int:
        """Block until a callback ran (or ``timeout_sec``, at most SLICE_S), then :meth:`drain`;
        returns the messages taken."""
        n0 = self.callbacks
        timeout = min(timeout_sec, SLICE_S)
        if self.poll_s is not None:
            time.sleep(min(self.poll_s, timeout))
        elif timeout > 0:
            self._guard_peers()
            self.executor.spin_once(timeout_sec=timeout)
            self._reraise()
        self.drain()
        return self.callbacks - n0

    def spin_for(self, seconds: float) -> int:
        """Run callbacks for ``seconds`` of wall time (at most SLICE_S); returns the messages taken."""
        n0 = self.callbacks
        self._guard_peers()
        self.executor.spin_until_future_complete(self._never, timeout_sec=min(seconds, SLICE_S))
        self._reraise()
        return self.callbacks - n0

    def check_stop(self) -> None:
        if stop_requested() or not self.node.context.ok():
            raise Stopped()
        if self.watchdog is not None:
            self.watchdog()

    def spin(self) -> None:
        """Until a stop signal (raises :class:`Stopped`)."""
        while True:
            self.check_stop()
            self.spin_for(SLICE_S)

    def shutdown(self) -> None:
        self.executor.shutdown()
