"""Node parameters as data: each node lists its :class:`Param` specs, declares them with rclpy's public
parameter API, and the same specs serve ``--help`` and the launcher's check of ``--param`` values
before any node starts.  No rclpy import at module level (the launcher and ``--help`` use it).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import yaml

from ..core import scenario as scenario_mod
from ..resources import config_path
from ..topics import FRAME_ERROR, FRAME_NED, FRAME_STABLE_ELEMENT, topic_frames


class NodeParameterError(ValueError):
    """A node parameter is invalid; the message names it (exit status 2)."""


@dataclass(frozen=True)
class Param:
    """One declared parameter: name, default (its type is the parameter's type), what it means, and
    a check of its value (``what`` says what the check requires)."""

    name: str
    default: Any
    doc: str = ""
    check: Callable[[Any], bool] | None = None
    what: str = ""
    choices: tuple[Any, ...] = ()

    def problem(self, value: Any) -> str | None:
        """Why ``value`` is not acceptable for this parameter (type, choices, check), or None."""
        if not _same_type(self.default, value):
            return f"expected {_type_name(self.default)}, got {_type_name(value)} {value!r}"
        if self.choices and value not in self.choices:
            return f"must be one of {list(self.choices)}, got {value!r}"
        if self.check is not None and not self.check(value):
            return f"{self.what or 'invalid value'}, got {value!r}"
        return None


def _type_name(v: Any) -> str:
    if isinstance(v, bool):
        return "a bool"
    if isinstance(v, int):
        return "an integer"
    if isinstance(v, float):
        return "a double"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, (list, tuple)):
        return f"a list of {_type_name(v[0])[2:]}s" if v else "a list"
    return type(v).__name__


def _same_type(default: Any, value: Any) -> bool:
    """rclpy's rule: a parameter keeps the type of its default (an integer is not a double)."""
    if isinstance(default, (list, tuple)):
        return isinstance(value, (list, tuple)) and (not default or not value or
                                                     all(_same_type(default[0], v) for v in value))
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(default, bool) and isinstance(value, bool)
    return type(default) is type(value)


def declare(node: Any, spec: Param) -> Any:
    """Declare ``spec`` on ``node`` (with its description) and return the value; NodeParameterError if
    the value fails the spec's choices or check (rclpy itself refuses a value of another type)."""
    from rcl_interfaces.msg import ParameterDescriptor
    value = node.declare_parameter(spec.name, spec.default,
                                   ParameterDescriptor(description=spec.doc)).value
    if isinstance(spec.default, (list, tuple)):
        value = list(value)             # rclpy gives double arrays as array.array
    problem = spec.problem(value)
    if problem:
        raise NodeParameterError(f"parameter '{spec.name}': {problem}")
    return value


def declare_all(node: Any, specs: Iterable[Param]) -> dict[str, Any]:
    """:func:`declare` every spec; {name: value}."""
    return {s.name: declare(node, s) for s in specs}


def default_scenario_file() -> str:
    return str(config_path("default.yaml"))


def scenario_params(default_file: str) -> tuple[Param, ...]:
    """The parameters a node that runs on a scenario declares: its file and the overrides."""
    what = "scenario YAML file or a shipped scenario's name" + (
        "" if default_file else " (empty: the scenario of the stream it joins, the latched /ssins/scenario)")
    return (
        Param("scenario_file", default_file, what),
        Param("duration_h", 0.0, "run length, h (0: the scenario's)", lambda v: v >= 0,
              "must be > 0 (or 0: the scenario's value)"),
        Param("imu_rate_hz", 0.0, "IMU sample rate, Hz (0: the scenario's)", lambda v: v >= 0,
              "must be > 0 (or 0: the scenario's value)"),
        Param("nav_rate_hz", 0.0, "navigation rate, Hz (0: the scenario's)", lambda v: v >= 0,
              "must be > 0 (or 0: the scenario's value)"),
    )


#: a producer's scenario parameters (the simulator: the installed default scenario)
SCENARIO_PARAMS = scenario_params(default_scenario_file())
RUN_ID = Param("run_id", "", "the run's identity (the launcher sets it; empty: started alone)",
               lambda v: "\n" not in v, "must be one line")
RUN_MEMBERS = Param("run_members", [""], "nodes of this run that do not announce themselves on /ssins/run (users' "
                    "plain nodes the launcher started; the launcher sets it)")
RUN_PARAMS = (RUN_ID, RUN_MEMBERS)


def _frame_name(value: str) -> bool:
    return bool(value) and not any(c.isspace() for c in value)


_FRAME_WHAT = "must be a frame name (not empty, no spaces)"
#: header.frame_id of what every node publishes and expects; set the same on every node (``/**:`` in a
#: parameter file): a message in another frame is dropped and counted
FRAME_PARAMS = (
    Param("sensor_frame_id", FRAME_STABLE_ELEMENT, "frame_id of the IMU, gimbal angles and commands, replay drift "
          "and fixes: the stable element (the paper's p-frame; REP-145 sensor frame)", _frame_name, _FRAME_WHAT),
    Param("ned_frame_id", FRAME_NED, "frame_id of velocities and attitudes (local north-east-down, REP-103's _ned "
          "convention)", _frame_name, _FRAME_WHAT),
    Param("error_frame_id", FRAME_ERROR, "frame_id of the position errors (x north, y east, z up, m)", _frame_name,
          _FRAME_WHAT),
)


@dataclass(frozen=True)
class Frames:
    """The frame ids a node uses (:data:`FRAME_PARAMS`); ``by_topic``: what each sample-stamped topic carries."""

    sensor: str
    ned: str
    error: str

    @property
    def by_topic(self) -> dict[str, str]:
        return topic_frames(self.sensor, self.ned, self.error)


def declare_frames(node: Any) -> Frames:
    """Declare :data:`FRAME_PARAMS` on ``node``; its :class:`Frames`."""
    p = declare_all(node, FRAME_PARAMS)
    return Frames(p["sensor_frame_id"], p["ned_frame_id"], p["error_frame_id"])


def scenario_changes(p: dict[str, Any]) -> dict[str, float]:
    """The overrides > 0 among declared scenario parameters ``p``."""
    return {k: float(p[k]) for k in ("duration_h", "imu_rate_hz", "nav_rate_hz") if p[k] > 0}


def scenario_from(p: dict[str, Any]) -> scenario_mod.Scenario:
    """The scenario that declared scenario parameters ``p`` name (overrides applied)."""
    changes = scenario_changes(p)
    path = p["scenario_file"]
    try:
        scn = scenario_mod.load(path)
        return scn.with_changes(**changes) if changes else scn
    except scenario_mod.ScenarioError as exc:
        raise scenario_mod.ScenarioError(f"parameter 'scenario_file' ({path}): {exc}") from None


def load_scenario(node: Any) -> scenario_mod.Scenario:
    """Declare :data:`SCENARIO_PARAMS` and load the scenario they name.

    Raises ScenarioError / NodeParameterError naming the problem.
    """
    return scenario_from(declare_all(node, SCENARIO_PARAMS))


def explicit_parameters(node_name: str, args: Sequence[str]) -> dict[str, str]:
    """Parameters given for this node: ``-p name:=value`` and its own section of ``--params-file``
    ({name: value text}).  The ``/**`` section of a params file applies to every node, so its names
    are not taken."""
    given: dict[str, str] = {}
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
            name, _, value = args[i].partition(":=")
            given[name] = value
        elif in_ros and a == "--params-file" and i + 1 < len(args):
            i += 1
            given.update(_params_file_section(args[i], node_name))
        i += 1
    return given


def _params_file_section(path: str, node_name: str) -> dict[str, str]:
    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh) or {}
    except (OSError, ValueError, yaml.YAMLError):
        return {}
    out: dict[str, str] = {}
    for key, section in (data.items() if isinstance(data, dict) else ()):
        if str(key).strip("/") == node_name and isinstance(section, dict):
            out.update(_flat(section.get("ros__parameters") or {}))
    return out


def _flat(d: dict[str, Any], prefix: str = "") -> Iterable[tuple[str, str]]:
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", yaml.safe_dump(v, default_flow_style=True).strip().removesuffix("\n...")


#: parameters every rclpy node has, whatever it declares
RCLPY_PARAMETERS = ("use_sim_time", "start_type_description_service")


def unknown_given(node_name: str, specs: Sequence[Param], args: Sequence[str]) -> list[str]:
    """The parameters given for ``node_name`` on its command line that its specs do not declare."""
    known = {s.name for s in specs} | set(RCLPY_PARAMETERS)
    return sorted(n for n in explicit_parameters(node_name, args) if n not in known)


def check_unknown_parameters(node: Any, args: Sequence[str]) -> None:
    """A parameter given for this node (``-p``, its section of a params file) that it does not declare
    is an error (rclpy would ignore it).  Nodes with side effects call it before them."""
    given = explicit_parameters(node.get_name(), args)
    unknown = sorted(n for n in given if not node.has_parameter(n))
    if unknown:
        declared = sorted(n for n in node.list_parameters([], 0).names if n != "use_sim_time")
        raise NodeParameterError(f"unknown parameter{'s' if len(unknown) > 1 else ''} {unknown} for "
                                 f"{node.get_name()}; it declares: {', '.join(declared)}")


def format_help(name: str, doc: str, specs: Sequence[Param]) -> str:
    """What ``<node> --help`` prints: usage, the node's description, its parameters with defaults."""
    lines = [f"usage: ros2 run space_stable_ins {name} [--ros-args -p NAME:=VALUE ... "
             "| --params-file FILE]", f"   or: {name} [--ros-args ...]", ""]
    if doc:
        lines += [doc.strip(), ""]
    if specs:
        lines.append("parameters (default):")
        width = max(len(s.name) for s in specs)
        for s in specs:
            default = yaml.safe_dump(s.default, default_flow_style=True, width=1000).strip().removesuffix(
                "\n...").replace("\n", " ")
            text = s.doc + (f" [{', '.join(map(str, s.choices))}]" if s.choices else "")
            lines.append(f"  {s.name:<{width}}  {default:<12} {text}".rstrip())
    lines += ["", "Started alone it says what it waits for; Ctrl-C stops it (exit 130).  Exit status: "
              "0 done, 1 runtime error, 2 parameter error, 3 input samples missing (filled)."]
    return "\n".join(lines)


def check_values(specs: Sequence[Param], values: dict[str, Any]) -> list[str]:
    """The problems of parameter ``values`` against the node's ``specs`` (unknown names included),
    one line each: the launcher's check of ``--param`` before any node starts."""
    by_name = {s.name: s for s in specs}
    out = []
    for name, value in values.items():
        spec = by_name.get(name)
        if spec is None:
            out.append(f"unknown parameter '{name}'; it declares: {', '.join(sorted(by_name))}")
            continue
        problem = spec.problem(value)
        if problem:
            out.append(f"parameter '{name}': {problem}")
    return out
