"""Every bag byte of the package (rosbags underneath, no rclpy): reader, the one writer, type store,
the scenario and counts stored in a run's bag, raw-data replay loading, repair.

Every problem is a :class:`BagError` naming the file and the problem.
"""

from .errors import (
    BagError,
    BagFormatError,
    BagNotFoundError,
    BagTruncatedError,
    BagWriteError,
    MessageTypeError,
    TopicNotFoundError,
)

__all__ = ["BagError", "BagFormatError", "BagNotFoundError", "BagTruncatedError", "BagWriteError",
           "MessageTypeError", "TopicNotFoundError"]
