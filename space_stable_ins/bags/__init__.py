"""rosbags-based bag input/output for raw comagnetometer data (no rclpy import).

* :mod:`.typestore` - ROS 2 Jazzy type store plus ``msg_defs/*.msg``;
* :mod:`.reader` - numeric fields of one topic from rosbag2 (mcap/sqlite3)
  or ROS 1 bags, in bulk;
* :mod:`.writer` - rosbag2 writer with vectorised block writes;
* :mod:`.codec` - bulk CDR / ROS 1 decoding and CDR encoding with numpy;
* :mod:`.errors` - :class:`BagError` and subclasses.
"""

from .errors import (BagError, BagFormatError, BagNotFoundError, BagWriteError, MessageTypeError,
                     TopicNotFoundError)

__all__ = ["BagError", "BagFormatError", "BagNotFoundError", "BagWriteError", "MessageTypeError",
           "TopicNotFoundError"]
