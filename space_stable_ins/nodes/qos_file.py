"""QoS overrides from a YAML file in rosbag2's format (``ros2 bag play --qos-profile-overrides-path``):
a mapping topic -> policies, e.g.::

    /ssins/imu:
      history: keep_last
      depth: 100
      reliability: best_effort
      durability: volatile
      deadline: {sec: 0, nsec: 0}

Keys as ``ros2bag.api.interpret_dict_as_qos_profile``: history, reliability, durability, liveliness
(short names), depth, avoid_ros_namespace_conventions, deadline / lifespan / liveliness_lease_duration
({sec, nsec}).  As there, a profile is built from the given keys alone (rclpy's defaults for the
others), and history or depth must be given.
"""

from __future__ import annotations

from typing import Any

import yaml
from rclpy.duration import Duration
from rclpy.qos import (
    InvalidQoSProfileException,
    QoSDurabilityPolicy,
    QoSHistoryPolicy,
    QoSLivelinessPolicy,
    QoSProfile,
    QoSReliabilityPolicy,
)

from .params import NodeParameterError

_POLICIES = {"history": QoSHistoryPolicy, "reliability": QoSReliabilityPolicy,
             "durability": QoSDurabilityPolicy, "liveliness": QoSLivelinessPolicy}
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")


def load_qos_overrides(path: str, what: str = "qos_profile_overrides_path") -> dict[str, QoSProfile]:
    """{topic: QoSProfile} from the YAML file at ``path``; NodeParameterError naming the file and the problem."""
    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except (OSError, yaml.YAMLError, UnicodeDecodeError) as exc:
        raise NodeParameterError(f"parameter '{what}' ({path}): cannot read it: "
                                 f"{' '.join(str(exc).split())}") from None
    if not isinstance(data, dict):
        raise NodeParameterError(f"parameter '{what}' ({path}): expected a mapping topic -> QoS policies")
    out = {}
    for topic, policies in data.items():
        try:
            out[str(topic)] = qos_profile(policies)
        except (ValueError, TypeError, InvalidQoSProfileException) as exc:
            raise NodeParameterError(f"parameter '{what}' ({path}): topic {topic}: {exc}") from None
    return out


def qos_profile(policies: Any) -> QoSProfile:
    """One topic's profile from its policy mapping (ValueError naming a bad key or value)."""
    if not isinstance(policies, dict):
        raise ValueError("expected a mapping of QoS policies")
    kw: dict[str, Any] = {}
    for key, value in policies.items():
        if key in _DURATIONS:
            kw[key] = _duration(key, value)
        elif key in _POLICIES:
            try:
                kw[key] = _POLICIES[key].get_from_short_key(str(value))
            except KeyError:
                names = [p.name.lower() for p in _POLICIES[key] if p.name != "UNKNOWN"]
                raise ValueError(f"{key}: {value!r} is not one of {names}") from None
        elif key == "depth":
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"depth must be an integer >= 0, got {value!r}")
            kw[key] = value
        elif key == "avoid_ros_namespace_conventions":
            if not isinstance(value, bool):
                raise ValueError(f"{key} must be true or false, got {value!r}")
            kw[key] = value
        else:
            raise ValueError(f"unexpected key {key!r} for a QoS profile")
    return QoSProfile(**kw)


def _duration(key: str, value: Any) -> Duration:
    if not value:
        return Duration()
    if not isinstance(value, dict) or "sec" not in value or "nsec" not in value:
        raise ValueError(f"{key} must include both seconds (sec) and nanoseconds (nsec)")
    d = Duration(seconds=int(value["sec"]), nanoseconds=int(value["nsec"]))
    if d < Duration():
        raise ValueError(f"{key} may not be negative")
    return d
