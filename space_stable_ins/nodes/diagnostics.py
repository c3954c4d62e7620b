"""``/diagnostics`` messages of the package's nodes (one DiagnosticStatus per node, hardware_id 'ssins')."""

from __future__ import annotations

from typing import Any

def diagnostic_array(node: Any, name: str, values: dict[str, Any], level: int | None = None,
                     message: str = "OK") -> Any:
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
