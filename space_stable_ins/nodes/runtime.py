"""The node runtime: ``run_node`` (init, exit status, signals), the one executor/drain loop
(:class:`Spinner`, used by every node and the recorder), parameter declaration and checking,
input guards, run identity (the ``/ssins/run`` roster), acks and ``/diagnostics``.

Exit status: 0 normal end, 1 runtime error, 2 parameter error, 128 + signal number after
SIGINT (130) or SIGTERM (143).  Errors are one log line, never a traceback.
"""

import collections
import json
import os
import signal
import sys
import time

import yaml

from ..core import scenario as scenario_mod
from ..resources import config_path
from . import contract
from .adapters import all_finite, index_of_ns, on_grid, stamp_ns

EXIT_OK, EXIT_RUNTIME_ERROR, EXIT_PARAMETER_ERROR = 0, 1, 2
MAX_AHEAD_SAMPLES = 400     # an input stamp further ahead of the last accepted one is refused (InputGuard)


class NodeParameterError(ValueError):
    """A node parameter is invalid; the message names it.  ``run_node`` exits with status 2."""


class NodeRuntimeError(RuntimeError):
    """A node cannot go on (e.g. a consumer never appeared); ``run_node`` exits with status 1."""


class Stopped(Exception):
    """SIGINT/SIGTERM arrived; raised by :meth:`Spinner.check_stop` in a node's own loop."""


class _Stop:
    """The signal that asked this process to stop (our handlers; rclpy's are disabled)."""
    signum = None
    args = []           # the process's ROS arguments (for the unknown-parameter check)
    wake = []           # guard conditions to trigger so a blocked executor returns at once

    @classmethod
    def handler(cls, signum, _frame):
        if cls.signum is None:
            cls.signum = signum
        for gc in cls.wake:
            try:
                gc.trigger()
            except Exception:       # noqa: BLE001 - the context may be gone
                pass


def stop_requested():
    return _Stop.signum is not None


def stop_signal_name():
    """'SIGINT' / 'SIGTERM' once a stop signal came, else None."""
    return signal.Signals(_Stop.signum).name if _Stop.signum is not None else None


def run_node(factory, args=None, name="ssins"):
    """Common ``main``: init, build the node, run or spin it, clean shutdown; returns the exit status.

    ``factory()`` builds the node; a node with a ``run()`` method runs its own
    loop (its return value is the exit status), others are spun.  A node may
    define ``on_shutdown()`` (final diagnostics, files), called before it is
    destroyed, also after SIGINT/SIGTERM (the context is still up then).
    """
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.signals import SignalHandlerOptions

    args = sys.argv if args is None else args
    _Stop.args = list(args)
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, _Stop.handler)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:        # noqa: BLE001 - RCLError: a bad --ros-args / --params-file
        print(f"{name}: error: bad ROS arguments: {_first_line(exc)}", file=sys.stderr, flush=True)
        return EXIT_PARAMETER_ERROR
    node = None
    status = EXIT_OK
    try:
        if stop_requested():
            raise Stopped()
        node = factory()
        check_unknown_parameters(node)
        if hasattr(node, "run"):
            status = node.run() or EXIT_OK
        else:
            Spinner(node).spin()
    except (scenario_mod.ScenarioError, NodeParameterError, ParameterException) as exc:
        _logger(node, name).error(f"parameter error: {exc}")
        status = EXIT_PARAMETER_ERROR
    except NodeRuntimeError as exc:
        _logger(node, name).error(str(exc))
        status = EXIT_RUNTIME_ERROR
    except (Stopped, KeyboardInterrupt):
        pass
    except Exception as exc:        # noqa: BLE001 - one line for the user; SSINS_DEBUG=1 shows the traceback
        if os.environ.get("SSINS_DEBUG"):
            raise
        _logger(node, name).error(f"internal error: {type(exc).__name__}: {exc} (SSINS_DEBUG=1 for details)")
        status = EXIT_RUNTIME_ERROR
    finally:
        if node is not None:
            try:
                if hasattr(node, "on_shutdown"):
                    node.on_shutdown()
            except Exception as exc:           # noqa: BLE001 - best effort at shutdown
                _logger(node, name).warning(f"at shutdown: {type(exc).__name__}: {exc}")
            node.destroy_node()
        rclpy.try_shutdown()
    if stop_requested():
        return 128 + _Stop.signum
    return status


def _first_line(exc):
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _logger(node, name):
    import rclpy.logging
    return node.get_logger() if node is not None else rclpy.logging.get_logger(name)


# --------------------------------------------------------------------------- executor

class Spinner:
    """The one executor/drain loop of the package's nodes and of the recorder.

    rclpy's ``spin_once`` runs one callback per call and costs some 0.3 ms each (it rebuilds
    its wait set); at thousands of messages per second that is the bottleneck.  :meth:`drain`
    takes every queued message of every subscription of the node directly and calls its callback
    (raw subscriptions get the CDR bytes).  :meth:`wait` drains; when nothing was queued it blocks
    in the executor (a message, a timer or SIGINT/SIGTERM wakes it) - or, with ``poll_s``,
    sleeps that long (the recorder: one wake-up per batch) - then drains again; due timers run
    every ``tick_s``.
    """

    def __init__(self, node, poll_s=None, tick_s=0.05):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.subscription import Subscription
        self.node = node
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        self._message_only = Subscription.CallbackType.MessageOnly
        self.poll_s, self.tick_s = poll_s, tick_s
        self._next_tick = 0.0
        self._wake = node.create_guard_condition(lambda: None)
        _Stop.wake.append(self._wake)
        self.callback_errors = {}       # topic -> messages whose callback raised (dropped)

    def drain(self, limit=100000):
        """Run the callbacks of all queued messages (at most ``limit``); returns how many ran."""
        from rclpy.exceptions import InvalidHandle
        n = 0
        for sub in list(self.node.subscriptions):
            take, mtype, raw, cb = sub.handle.take_message, sub.msg_type, sub.raw, sub.callback
            full = getattr(sub, "_callback_type", self._message_only) is not self._message_only
            try:
                with sub.handle:
                    while n < limit:
                        info = take(mtype, raw)
                        if info is None:
                            break
                        n += 1
                        try:
                            if full:
                                cb(*info)
                            else:
                                cb(info[0])
                        except (Stopped, NodeRuntimeError, NodeParameterError):
                            raise
                        except Exception as exc:        # noqa: BLE001 - one bad message never kills a node
                            self._callback_failed(sub.topic_name, exc)
            except InvalidHandle:
                continue
        return n

    def _callback_failed(self, topic, exc):
        if os.environ.get("SSINS_DEBUG"):
            raise exc
        self.callback_errors[topic] = self.callback_errors.get(topic, 0) + 1
        n = self.callback_errors[topic]
        if n == 1 or n % 1000 == 0:
            self.node.get_logger().error(f"{topic}: a message could not be processed ({type(exc).__name__}: "
                                         f"{exc}); dropped [{n} so far]")

    def wait(self, timeout_sec):
        """Drain; if nothing was queued, block (or poll) up to ``timeout_sec`` for a message, then drain
        again; run due timers.  Returns the messages drained."""
        n = self.drain()
        if not n:
            now = time.monotonic()
            timeout = max(0.0, min(timeout_sec, self._next_tick - now))
            if self.poll_s is not None:
                time.sleep(min(self.poll_s, timeout_sec))
            elif timeout > 0:
                self.executor.spin_once(timeout_sec=timeout)      # wakes at a message, a timer or a signal
            n = self.drain()
        now = time.monotonic()
        if now >= self._next_tick:
            self._next_tick = now + self.tick_s
            for _ in range(4):              # each spin_once runs at most one ready timer
                self.executor.spin_once(timeout_sec=0)
        return n

    def check_stop(self):
        if stop_requested() or not self.node.context.ok():
            raise Stopped()

    def spin(self):
        while True:
            self.check_stop()
            self.wait(0.5)

    def shutdown(self):
        if self._wake in _Stop.wake:
            _Stop.wake.remove(self._wake)
        self.executor.shutdown()


# --------------------------------------------------------------------------- parameters

def declare(node, name, default, check=None, what=""):
    """Declare a parameter and return its value; ``check(value)`` False -> NodeParameterError."""
    value = node.declare_parameter(name, default).value
    if check is not None and not check(value):
        raise NodeParameterError(f"parameter '{name}': {what or 'invalid value'}, got {value!r}")
    return value


def declare_choice(node, name, default, choices):
    return declare(node, name, default, lambda v: v in choices, f"must be one of {list(choices)}")


def default_scenario_file():
    return str(config_path("default.yaml"))


def load_scenario(node):
    """Declare the common parameters and load the scenario they name.

    Parameters: ``scenario_file`` (YAML path), and overrides ``duration_h``,
    ``imu_rate_hz``, ``nav_rate_hz`` (0 keeps the file's value; negative is an error).
    Raises ScenarioError / NodeParameterError naming the problem.
    """
    path = declare(node, "scenario_file", default_scenario_file())
    changes = {}
    for key in ("duration_h", "imu_rate_hz", "nav_rate_hz"):
        value = float(declare(node, key, 0.0, lambda v: v >= 0, "must be > 0 (or 0: the scenario's value)"))
        if value > 0:
            changes[key] = value
    try:
        scn = scenario_mod.load(path)
        return scn.with_changes(**changes) if changes else scn
    except scenario_mod.ScenarioError as exc:
        raise scenario_mod.ScenarioError(f"parameter 'scenario_file' ({path}): {exc}") from None


def _explicit_parameters(node_name, args):
    """Parameter names given for this node: ``-p name:=value`` and its own section of ``--params-file``.

    The ``/**`` section of a params file applies to every node, so its names are not checked.
    """
    names = set()
    args = list(args or [])
    i = 0
    in_ros = False
    while i < len(args):
        a = args[i]
        if a == "--ros-args":
            in_ros = True
        elif a == "--":
            in_ros = False
        elif in_ros and a in ("-p", "--param") and i + 1 < len(args):
            i += 1
            names.add(args[i].split(":=", 1)[0])
        elif in_ros and a == "--params-file" and i + 1 < len(args):
            i += 1
            try:
                with open(args[i], encoding="utf-8") as fh:
                    data = yaml.safe_load(fh) or {}
            except (OSError, yaml.YAMLError):
                data = {}
            for key, section in (data.items() if isinstance(data, dict) else ()):
                if str(key).strip("/") == node_name and isinstance(section, dict):
                    names.update(_flat_keys(section.get("ros__parameters") or {}))
        i += 1
    return names


def _flat_keys(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat_keys(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}"


def check_unknown_parameters(node):
    """A parameter given for this node (``-p``, its section of a params file) that it does not declare
    is an error (rclpy would ignore it).  Nodes with side effects call it before them."""
    given = _explicit_parameters(node.get_name(), _Stop.args)
    unknown = sorted(n for n in given if not node.has_parameter(n))
    if unknown:
        declared = sorted(n for n in node._parameters if n != "use_sim_time")
        raise NodeParameterError(f"unknown parameter{'s' if len(unknown) > 1 else ''} {unknown} for "
                                 f"{node.get_name()}; it declares: {', '.join(declared)}")


# --------------------------------------------------------------------------- input checks

class InputGuard:
    """Checks incoming messages; bad ones are dropped with a throttled warning and counted.

    ``check(topic, header, *arrays)`` is False for non-finite values, a frame_id
    other than the one :meth:`expect_frame` registered for the topic, a stamp
    before t = 0, off the sample grid (``dt``) or after the scenario's last
    sample (``n_samples``), a stamp not after the last accepted one on that
    topic (duplicate / out of order), or one more than ``max_ahead`` samples
    after it (a stray future stamp must not make the run's own samples look
    old).  Warnings name the topic and the problem and are throttled per
    (topic, problem) to one every ``throttle_s`` wall seconds.
    """

    def __init__(self, node, dt=None, n_samples=None, max_ahead=None, throttle_s=5.0):
        self._node = node
        self._dt = dt
        self._n = n_samples
        self._max_ahead = max_ahead
        self._throttle = throttle_s
        self._last_warn = {}
        self._last_ns = {}
        self._frames = {}
        self.counts = collections.Counter()      # (topic, problem) -> dropped

    def expect_frame(self, topic, frame_id):
        self._frames[topic] = frame_id

    def header(self, topic, header):
        """The frame and stamp checks alone; returns the stamp in ns, or None (dropped)."""
        return self.stamp(topic, stamp_ns(header.stamp), header.frame_id)

    def stamp(self, topic, ns, frame_id):
        """:meth:`header` for a stamp (ns) and frame_id read from the serialized message."""
        frame = self._frames.get(topic)
        if frame is not None and frame_id != frame:
            self.drop(topic, "wrong frame_id", f" ({frame_id[:40]!r}, expected {frame!r})")
            return None
        if ns <= 0:
            self.drop(topic, "stamp not after t = 0")
            return None
        if self._dt is not None:
            if not on_grid(ns, self._dt):
                self.drop(topic, "stamp not on the sample grid", f" ({ns * 1e-9:.9f} s)")
                return None
            if self._n is not None and index_of_ns(ns, self._dt) >= self._n:
                self.drop(topic, "stamp after the scenario's last sample", f" ({ns * 1e-9:.9f} s)")
                return None
        return ns

    def finite(self, topic, *arrays):
        """Only the NaN/inf check (for nodes that check the stamp order themselves)."""
        return True if all_finite(*arrays) else self.drop(topic, "non-finite value (NaN/inf)")

    def check(self, topic, header, *arrays):
        return self.check_parts(topic, stamp_ns(header.stamp), header.frame_id, *arrays)

    def check_parts(self, topic, ns, frame_id, *arrays, max_index=None):
        """:meth:`check` for a stamp (ns) and frame_id read from the serialized message.

        ``max_index``: the newest sample this message may be about (e.g. the last one published);
        checked before the stamp becomes the topic's last, so a stray future stamp cannot make
        the run's own messages look out of order."""
        if not all_finite(*arrays):
            return self.drop(topic, "non-finite value (NaN/inf)")
        if self.stamp(topic, ns, frame_id) is None:
            return False
        if max_index is not None and index_of_ns(ns, self._dt) > max_index:
            return self.drop(topic, "stamp of a sample not published yet",
                             f" (sample {index_of_ns(ns, self._dt)}, last published {max_index})")
        last = self._last_ns.get(topic)
        if last is not None and ns <= last:
            return self.drop(topic, "duplicate stamp" if ns == last else "out-of-order stamp",
                             f" ({ns * 1e-9:.6f} s after {last * 1e-9:.6f} s)")
        if last is not None and self._max_ahead is not None and \
                index_of_ns(ns, self._dt) - index_of_ns(last, self._dt) > self._max_ahead:
            return self.drop(topic, f"stamp jump larger than {self._max_ahead} samples",
                             f" ({ns * 1e-9:.6f} s after {last * 1e-9:.6f} s)")
        self._last_ns[topic] = ns
        return True

    def drop(self, topic, problem, detail=""):
        """Count and report a dropped message; returns False."""
        self.counts[(topic, problem)] += 1
        self.warn(topic, f"dropped message: {problem}", detail,
                  f" [{self.counts[(topic, problem)]} dropped so far]")
        return False

    def warn(self, topic, problem, detail="", suffix=""):
        """A warning about input on ``topic``, throttled per (topic, problem)."""
        key = (topic, problem)
        now = time.monotonic()
        if now - self._last_warn.get(key, -1e9) >= self._throttle:
            self._last_warn[key] = now
            self._node.get_logger().warning(f"{topic}: {problem}{detail}{suffix}")

    @property
    def total(self):
        return sum(self.counts.values())

    def diagnostic_values(self):
        """{'dropped': total, 'dropped <topic>: <problem>': n, ...}"""
        out = {"dropped": self.total}
        for (topic, problem), n in sorted(self.counts.items()):
            out[f"dropped {topic}: {problem}"] = n
        return out


class InputWait:
    """Says once what a node waits for, and again every ``every_s`` while nothing has come."""

    def __init__(self, node, what, every_s=10.0):
        self.node, self.what, self.every_s = node, what, every_s
        self.t0 = time.monotonic()
        self.arrived = False
        node.get_logger().info(f"waiting for {what}")
        node.create_timer(every_s, self._tick, clock=_steady_clock())

    def _tick(self):
        if not self.arrived:
            self.node.get_logger().info(f"still waiting for {self.what} "
                                        f"({time.monotonic() - self.t0:.0f} s)")


def _steady_clock():
    from rclpy.clock import Clock, ClockType
    return Clock(clock_type=ClockType.STEADY_TIME)


# --------------------------------------------------------------------------- run identity

class RunRoster:
    """Run identity on ``/ssins/run``: every node of a run announces itself; foreign nodes are found.

    A node announces (latched) ``{"run_id", "node", "pid", "publishes": [topics]}``.
    ``run_id`` is the launcher's token plus the scenario hash; a node started
    alone has ``run_id`` "" and only the publisher-count check applies.
    :meth:`check` (every ``period_s`` on a steady timer) compares, per watched
    topic, the publishers in the ROS graph with what the run's announced nodes
    publish, and looks for announcements of other runs.  An announcement of
    another run is reported at once; a publisher count above the run's must
    persist for ``persist_s`` (endpoint discovery, node names and announcements
    arrive at different times), and endpoints whose node is not known yet are
    not counted.  Each problem is reported once, in ``foreign`` ({description:
    wall time first seen}), and passed to ``on_foreign(description)``.
    """

    def __init__(self, node, run_id, watch=(), on_foreign=None, period_s=1.0, persist_s=2.0):
        from std_msgs.msg import String
        self.node = node
        self.run_id = run_id
        self.watch = list(watch)
        self.on_foreign = on_foreign
        self.peers = {}              # (node, pid) -> announcement
        self.foreign = {}
        self._suspect = {}           # description -> first seen (monotonic)
        self.persist_s = persist_s
        self._pub = node.create_publisher(String, contract.TOPIC_RUN, contract.ROSTER_QOS)
        self._sub = node.create_subscription(String, contract.TOPIC_RUN, self._on_roster, contract.ROSTER_QOS)
        self._msg = String()
        node.create_timer(period_s, self.check, clock=_steady_clock())

    def announce(self):
        """Publish this node's announcement (after all its publishers exist)."""
        publishes = sorted({p.topic_name for p in self.node.publishers
                            if p.topic_name not in (contract.TOPIC_RUN, "/rosout", "/parameter_events")})
        self._msg.data = json.dumps({"run_id": self.run_id, "node": self.node.get_name(), "pid": os.getpid(),
                                     "publishes": publishes})
        self._pub.publish(self._msg)

    def _on_roster(self, msg):
        try:
            a = json.loads(msg.data)
            key = (str(a["node"]), int(a["pid"]))
            a["publishes"] = list(a.get("publishes") or [])
        except (ValueError, KeyError, TypeError):
            self._report(f"an unreadable announcement on {contract.TOPIC_RUN}: {msg.data[:80]!r}")
            return
        self.peers[key] = a

    def own(self):
        return [a for a in self.peers.values() if a.get("run_id") == self.run_id]

    def problems(self):
        """What looks foreign right now (a list of descriptions)."""
        out = []
        if self.run_id:
            for (name, pid), a in sorted(self.peers.items()):
                if a.get("run_id") != self.run_id:
                    self._report(f"node '{name}' (pid {pid}) of another run ({a.get('run_id') or 'no run id'}) "
                                 "on this ROS domain")
        own = self.own()
        own_names = {a["node"] for a in own}
        for topic in self.watch:
            infos = [i for i in self.node.get_publishers_info_by_topic(topic)
                     if i.node_name != "_NODE_NAME_UNKNOWN_"]
            expected = sum(a["publishes"].count(topic) for a in own) if self.run_id else 1
            if len(infos) > expected:
                names = [f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos]
                odd = {n for n in names if n.rsplit("/", 1)[-1] not in own_names}
                who = odd or {n for n in names if names.count(n) > 1} or set(names)
                out.append(f"{len(infos)} publishers on {topic} where this run has {expected}: "
                           f"foreign {', '.join(sorted(who))}")
        return out

    def check(self):
        now = time.monotonic()
        seen = {p: self._suspect.get(p, now) for p in self.problems()}
        for p, since in seen.items():
            if now - since >= self.persist_s:
                self._report(p)
        self._suspect = seen

    def _report(self, description):
        if description in self.foreign:
            return
        self.foreign[description] = time.time()
        self.node.get_logger().error(f"foreign data source: {description}")
        if self.on_foreign is not None:
            self.on_foreign(description)

    def diagnostic_values(self):
        vals = {"run_id": self.run_id, "foreign_sources": len(self.foreign)}
        for i, d in enumerate(self.foreign):
            vals[f"foreign {i + 1}"] = d
        return vals


def declare_run_id(node):
    return declare(node, "run_id", "", lambda v: "\n" not in v, "must be one line")


def consumer_io(node, scn, inputs, acked, ack_every=1, max_ahead=MAX_AHEAD_SAMPLES, waits_for=""):
    """What every consumer node sets up the same way; call it after the node's publishers exist.

    ``inputs``: {subscription: contract topic} (the frame_id each must carry); ``acked``: the
    subscriptions whose publishers must be matched before the hello ack.  Returns the
    :class:`InputGuard` (the scenario's sample grid and end), the :class:`FlowAcker`, the
    :class:`RunRoster` (announced, watching the inputs' publishers) and the :class:`InputWait`.
    """
    guard = InputGuard(node, dt=1.0 / scn.imu_rate, n_samples=scn.n_nav * scn.samples_per_nav,
                       max_ahead=max_ahead)
    for sub, topic in inputs.items():
        if topic in contract.TOPIC_FRAMES:
            guard.expect_frame(sub.topic_name, contract.TOPIC_FRAMES[topic])
    acker = FlowAcker(node, inputs=acked, ack_every=ack_every)
    roster = RunRoster(node, declare_run_id(node), watch=[sub.topic_name for sub in inputs])
    roster.announce()
    waiting = InputWait(node, waits_for or " and ".join(sub.topic_name for sub in inputs))
    return guard, acker, roster, waiting


# --------------------------------------------------------------------------- acks, diagnostics

class FlowAcker:
    """Consumer side of the sensor simulator's credit window (see nodes/flow.py).

    ``done(stamp)`` records that the IMU sample ending at ``stamp`` (or the
    output derived from it) is completely processed; an ack (std_msgs/Header,
    frame_id = node name, stamp = that stamp) is published every ``ack_every``
    calls, and a steady-clock timer flushes the latest one after
    ``flush_s`` (so the last sample of a run is always acked).  Before the
    first ``done`` the timer publishes a *hello* ack (stamp 0, sample index -1)
    every ``hello_s`` once every subscription in ``inputs`` has a matched
    publisher: the simulator starts only when every consumer said hello.
    """

    def __init__(self, node, inputs=(), ack_every=1, flush_s=0.1, hello_s=0.25):
        from std_msgs.msg import Header
        self._node = node
        self._inputs = list(inputs)
        self._every = max(1, int(ack_every))
        self._msg = Header()
        self._msg.frame_id = node.get_name()
        self._pub = node.create_publisher(Header, contract.TOPIC_ACK, contract.DATA_QOS)
        self._done = None        # (sec, nanosec) of the latest processed sample
        self._acked = None
        self._pending = 0
        self._hello_s = hello_s
        self._since_hello = 1e9
        self._flush_s = flush_s
        self._timer = node.create_timer(flush_s, self._tick, clock=_steady_clock())
        self.acks_sent = 0

    def done(self, stamp, force=False):
        """``stamp``: a builtin_interfaces/Time or nanoseconds."""
        self._done = divmod(stamp, 1_000_000_000) if isinstance(stamp, int) else (stamp.sec, stamp.nanosec)
        self._pending += 1
        if force or self._pending >= self._every:
            self._publish(self._done)

    def _publish(self, sec_nsec):
        self._msg.stamp.sec, self._msg.stamp.nanosec = sec_nsec
        self._pub.publish(self._msg)
        self._acked = sec_nsec
        self._pending = 0
        self.acks_sent += 1

    def _tick(self):
        if self._done is None:
            self._since_hello += self._flush_s
            if self._since_hello >= self._hello_s and \
                    all(sub.get_publisher_count() > 0 for sub in self._inputs):
                self._since_hello = 0.0
                self._publish((0, 0))
        elif self._done != self._acked:
            self._publish(self._done)


def diagnostic_array(node, name, values, level=None, message="OK"):
    """A DiagnosticArray with one DiagnosticStatus (hardware_id 'ssins'); values: dict key -> value.

    Floats are given with repr() (full precision), everything else with str().
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    arr = DiagnosticArray()
    arr.header.stamp = node.get_clock().now().to_msg()
    status = DiagnosticStatus()
    status.level = DiagnosticStatus.OK if level is None else level
    status.name = name
    status.message = message
    status.hardware_id = "ssins"
    status.values = [KeyValue(key=str(k), value=repr(float(v)) if isinstance(v, float) else str(v))
                     for k, v in values.items()]
    arr.status = [status]
    return arr


# --------------------------------------------------------------------------- lockstep gate

class CreditGate:
    """The rclpy side of the lockstep credit window (:class:`nodes.flow.CreditWindow`), for the
    producers that pace on it: the sensor simulator and bag play.

    :meth:`wait_for_consumers`: every consumer said hello and every subscription of ``data_pubs``
    is matched; :meth:`blocked`: wait a little while sample k is held back, warn, give up on a
    consumer that left the graph; :meth:`finish`: until the last sample is acked.  ``check()``
    is called while waiting (stop requests, foreign sources).
    """

    BLOCKED_WARN_S = 5.0        # wall seconds blocked before the "waiting for" warning
    SILENT_READY_S = 5.0        # a discovered consumer that never says hello counts as ready after this
    MATCH_SETTLE_S = 2.0        # max wait for unmatched subscriptions once all consumers are ready
    START_SETTLE_S = 0.25       # all ready and matched for this long before the first sample
    CONSUMER_LOST_S = 10.0      # a lagging consumer absent from the graph this long: give up

    def __init__(self, node, spin, window, data_pubs, start_timeout, finish_timeout, check):
        self.node, self.spin, self.window = node, spin, window
        self.data_pubs = list(data_pubs)
        self.start_timeout, self.finish_timeout = start_timeout, finish_timeout
        self.check = check
        self.created = time.monotonic()
        self._blocked_since = None
        self._last_warn = -1e9
        self._lost_since = {}

    def ack_publishers(self):
        return {i.node_name for i in self.node.get_publishers_info_by_topic(contract.TOPIC_ACK)}

    def wait_for_consumers(self):
        log = self.node.get_logger()
        consumers = list(self.window.acked)
        log.info(f"lockstep: waiting for the consumers {consumers} to say hello on {contract.TOPIC_ACK}")
        t0 = time.monotonic()
        seen = {}
        ready_at = settled_at = None
        while True:
            self.spin.drain()
            self.check()
            now = time.monotonic()
            present = self.ack_publishers()
            for name in consumers:
                if name in present:
                    seen.setdefault(name, now)
            missing = [n for n in self.window.silent()
                       if not (n in seen and now - seen[n] >= self.SILENT_READY_S)]
            unmatched = [p.topic_name for p in self.data_pubs
                         if p.get_subscription_count() < self.node.count_subscribers(p.topic_name)]
            if missing or unmatched:
                settled_at = None
            if not missing:
                ready_at = ready_at or now
                if not unmatched:
                    # the two directions of DDS endpoint discovery are independent: give the
                    # writer side a moment to see every reader the consumers' hellos imply
                    settled_at = settled_at or now
                    if now - settled_at >= self.START_SETTLE_S:
                        break
                elif now - ready_at > self.MATCH_SETTLE_S:
                    log.warning(f"starting with unmatched subscriptions on {unmatched} (incompatible QoS?)")
                    break
            if now - t0 > self.start_timeout:
                detail = "; ".join(f"{n}: " + ("discovered, no hello ack yet" if n in seen
                                               else f"no publisher on {contract.TOPIC_ACK}") for n in missing)
                raise NodeRuntimeError(
                    f"consumers not ready after start_timeout_s = {self.start_timeout:g} s: {detail} "
                    f"(parameter 'consumers' = {consumers}; pacing:=realtime runs without them)")
            self.spin.wait(0.05)
        silent = self.window.silent()
        if silent:
            log.warning(f"consumers {silent} never said hello (an ack with stamp 0): counted as ready "
                        f"{self.SILENT_READY_S:g} s after their discovery")
        self.window.start()
        log.info(f"all consumers ready after {time.monotonic() - t0:.2f} s: starting")

    DISCOVERY_S = 1.5           # a new participant has discovered the ones already on the domain

    def settle_matches(self, timeout_s=None):
        """Realtime start: at least DISCOVERY_S after the node came up, until every subscription of
        ``data_pubs`` seen in the graph is matched (stable for START_SETTLE_S), at most ``timeout_s``
        more: a recorder or consumer already running then misses nothing."""
        timeout_s = self.MATCH_SETTLE_S if timeout_s is None else timeout_s
        self.node.get_logger().info(f"realtime: {self.DISCOVERY_S:g} s for discovery, then the first sample "
                                    "(nothing waits for consumers)")
        while time.monotonic() - self.created < self.DISCOVERY_S:
            self.check()
            self.spin.wait(0.05)
        t0 = time.monotonic()
        settled_at = None
        while time.monotonic() - t0 < timeout_s:
            self.check()
            unmatched = [p for p in self.data_pubs
                         if p.get_subscription_count() < self.node.count_subscribers(p.topic_name)]
            now = time.monotonic()
            if unmatched:
                settled_at = None
            else:
                settled_at = settled_at or now
                if now - settled_at >= self.START_SETTLE_S:
                    return
            self.spin.wait(0.05)

    def running(self):
        self._blocked_since = None

    def blocked(self, k, describe):
        """Sample k is held back: wait a little; ``describe()`` says why (for the warning)."""
        now = time.monotonic()
        if self._blocked_since is None:
            self._blocked_since = now
        self.spin.wait(0.01)
        if now - self._blocked_since > self.BLOCKED_WARN_S:
            laggers = self.window.laggers(k)
            if now - self._last_warn > self.BLOCKED_WARN_S:
                self._last_warn = now
                self.node.get_logger().warning(f"blocked {now - self._blocked_since:.0f} s at sample {k}: "
                                               + describe())
            self._check_lost(laggers, now, k)

    def describe_window(self, k):
        laggers = self.window.laggers(k)
        return (f"waiting for the ack of sample {k - self.window.window} on {contract.TOPIC_ACK} from: "
                + ", ".join(f"{n} (last ack {self.window.acked[n]})" for n in laggers))

    def _check_lost(self, laggers, now, k):
        if not laggers:
            return
        present = self.ack_publishers()
        for name in laggers:
            if name in present:
                self._lost_since.pop(name, None)
            elif now - self._lost_since.setdefault(name, now) > self.CONSUMER_LOST_S:
                raise NodeRuntimeError(
                    f"consumer '{name}' left the graph (no publisher on {contract.TOPIC_ACK} for "
                    f"{self.CONSUMER_LOST_S:.0f} s) at sample {k}; giving up")

    def finish(self, last, strict=True):
        """Until every consumer acked sample ``last`` (``strict=False``: those present; a warning on timeout)."""
        t0 = time.monotonic()
        while True:
            laggers = self.window.not_acked(last)
            if not strict:
                present = self.ack_publishers()
                laggers = [n for n in laggers if n in present]
            if not laggers:
                return
            self.check()
            now = time.monotonic()
            if now - t0 > self.finish_timeout:
                message = (f"consumers {laggers} did not ack the last sample {last} within "
                           f"finish_timeout_s = {self.finish_timeout:g} s")
                if strict:
                    raise NodeRuntimeError(message)
                self.node.get_logger().warning(message)
                return
            if now - t0 > self.BLOCKED_WARN_S and now - self._last_warn > self.BLOCKED_WARN_S:
                self._last_warn = now
                self.node.get_logger().warning(f"waiting for the ack of the last sample {last} from {laggers}")
            self.spin.wait(0.01)
