"""The rosbags type store: ROS 2 Jazzy types plus this package's messages.

The raw-data record(s) of the comagnetometer (Sect. 2, Eq. 1-4 of Cai et
al., Sensors 2018, 18, 670) are defined as ROS ``.msg`` files in
``msg_defs/`` (package ``space_stable_ins``).  They are parsed at run time
with :func:`rosbags.typesys.get_types_from_msg` and registered in a
``Stores.ROS2_JAZZY`` type store, so bags written with it carry the message
definition (mcap schema record / sqlite3 ``message_definitions`` table) and
can be decoded by any independent reader.  No ``rclpy`` import.
"""

from functools import cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg
from rosbags.typesys import get_typestore as _rosbags_typestore
from rosbags.typesys.store import Typestore

from ..resources import msg_defs_dir
from .errors import BagFormatError

PACKAGE = "space_stable_ins"
COMAG_SAMPLE = f"{PACKAGE}/msg/ComagnetometerSample"
IMU = "sensor_msgs/msg/Imu"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"

# field order of ComagnetometerSample after its header (all float64, SI)
COMAG_FIELDS = ("probe_px", "probe_py", "rate_x", "rate_y", "cell_temperature",
                "compensation_field_z", "pump_power")


def msg_files(directory: str | Path | None = None) -> list[Path]:
    """The ``.msg`` files of this package, sorted by name."""
    directory = Path(directory) if directory is not None else msg_defs_dir()
    files = sorted(directory.glob("*.msg"))
    if not files:
        raise BagFormatError(f"no .msg definitions found in {directory}")
    return files


def custom_types(directory: str | Path | None = None) -> dict:
    """``{typename: parse tree}`` of the package's messages (``space_stable_ins/msg/<Name>``)."""
    types = {}
    for path in msg_files(directory):
        name = f"{PACKAGE}/msg/{path.stem}"
        types.update(get_types_from_msg(path.read_text(encoding="utf-8"), name))
    return types


@cache
def get_typestore() -> Typestore:
    """A ``ROS2_JAZZY`` type store with the package's messages registered (cached)."""
    store = _rosbags_typestore(Stores.ROS2_JAZZY)
    store.register(custom_types())
    return store


def msgdef(msgtype: str, typestore: Typestore | None = None) -> str:
    """The ROS 2 ``.msg``-style definition text of ``msgtype`` (what a bag stores)."""
    store = typestore or get_typestore()
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    return text


def leading_stamp(msgtype: str, typestore: Typestore | None = None) -> bool:
    """Whether serialized ``msgtype`` starts with a Time (std_msgs/Header or builtin_interfaces/Time first)."""
    stamped = ("std_msgs/msg/Header", "builtin_interfaces/msg/Time")
    if msgtype in stamped:
        return True
    store = typestore or get_typestore()
    try:
        fields = store.fielddefs[msgtype][1]
    except KeyError:
        return False
    return bool(fields) and fields[0][1][0].name == "NAME" and fields[0][1][1] in stamped
