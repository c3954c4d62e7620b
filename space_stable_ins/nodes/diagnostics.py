"""``/diagnostics`` messages of the package's nodes (one DiagnosticStatus per node, hardware_id 'ssins'),
stamped in the run's sim time like every other message of a run."""

from __future__ import annotations

from typing import Any


def diagnostic_array(node: Any, name: str, values: dict[str, Any], level: int | None = None,
                     message: str = "OK", stamp_ns: int | None = None) -> Any:
    """A DiagnosticArray with one DiagnosticStatus (hardware_id 'ssins'); values: dict key -> value.

    ``stamp_ns``: the sim time the figures are about (the node's last processed sample); None: the
    node's clock.  Floats are given with repr() (full precision), everything else with str().
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    arr = DiagnosticArray()
    if stamp_ns is None:
        arr.header.stamp = node.get_clock().now().to_msg()
    else:
        arr.header.stamp.sec, arr.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    status = DiagnosticStatus()
    status.level = DiagnosticStatus.OK if level is None else level
    status.name = name
    status.message = message
    status.hardware_id = "ssins"
    status.values = [KeyValue(key=str(k), value=repr(float(v)) if isinstance(v, float) else str(v))
                     for k, v in values.items()]
    arr.status = [status]
    return arr
