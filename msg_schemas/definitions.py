"""Full ros2msg definitions of the contract's message types, as rosbag2 stores them in MCAP.

An MCAP schema must carry the complete definition (the type and, recursively, every field type) so
that a reader without ROS (mcap_ros2, Foxglove, rosbags) can decode the log. The texts are the
installed .msg files verbatim; dependencies follow the top-level text, each after a line of 80 `=`
and a `MSG: pkg/Type` line (rosbag2's concatenated `ros2msg` format).
"""

from __future__ import annotations

SCHEMA_ENCODING = "ros2msg"
SEPARATOR = "=" * 80 + "\n"

_FLOAT64_MULTI_ARRAY = (
    "# This was originally provided as an example message.\n"
    "# It is deprecated as of Foxy\n"
    "# It is recommended to create your own semantically meaningful message.\n"
    "# However if you would like to continue using this please use the equivalent in example_msgs.\n"
    "\n"
    "# Please look at the MultiArrayLayout message definition for\n"
    "# documentation on all multiarrays.\n"
    "\n"
    "MultiArrayLayout  layout        # specification of data layout\n"
    "float64[]         data          # array of data\n"
)

_MULTI_ARRAY_LAYOUT = (
    "# This was originally provided as an example message.\n"
    "# It is deprecated as of Foxy\n"
    "# It is recommended to create your own semantically meaningful message.\n"
    "# However if you would like to continue using this please use the equivalent in example_msgs.\n"
    "\n"
    "# The multiarray declares a generic multi-dimensional array of a\n"
    "# particular data type.  Dimensions are ordered from outer most\n"
    "# to inner most.\n"
    "#\n"
    "# Accessors should ALWAYS be written in terms of dimension stride\n"
    "# and specified outer-most dimension first.\n"
    "#\n"
    "# multiarray(i,j,k) = data[data_offset + dim_stride[1]*i + dim_stride[2]*j + k]\n"
    "#\n"
    "# A standard, 3-channel 640x480 image with interleaved color channels\n"
    "# would be specified as:\n"
    "#\n"
    '# dim[0].label  = "height"\n'
    "# dim[0].size   = 480\n"
    "# dim[0].stride = 3*640*480 = 921600  (note dim[0] stride is just size of image)\n"
    '# dim[1].label  = "width"\n'
    "# dim[1].size   = 640\n"
    "# dim[1].stride = 3*640 = 1920\n"
    '# dim[2].label  = "channel"\n'
    "# dim[2].size   = 3\n"
    "# dim[2].stride = 3\n"
    "#\n"
    "# multiarray(i,j,k) refers to the ith row, jth column, and kth channel.\n"
    "\n"
    "MultiArrayDimension[] dim # Array of dimension properties\n"
    "uint32 data_offset        # padding bytes at front of data\n"
)

_MULTI_ARRAY_DIMENSION = (
    "# This was originally provided as an example message.\n"
    "# It is deprecated as of Foxy\n"
    "# It is recommended to create your own semantically meaningful message.\n"
    "# However if you would like to continue using this please use the equivalent in example_msgs.\n"
    "\n"
    "string label   # label of given dimension\n"
    "uint32 size    # size of given dimension (in type units)\n"
    "uint32 stride  # stride of given dimension\n"
)

_CLOCK = (
    "# This message communicates the current time.\n"
    "#\n"
    "# For more information, see https://design.ros2.org/articles/clock_and_time.html.\n"
    "builtin_interfaces/Time clock\n"
)

_TIME = (
    "# This message communicates ROS Time defined here:\n"
    "# https://design.ros2.org/articles/clock_and_time.html\n"
    "\n"
    "# The seconds component, valid over all int32 values.\n"
    "int32 sec\n"
    "\n"
    "# The nanoseconds component, valid in the range [0, 1e9), to be added to the seconds component. \n"
    "# e.g.\n"
    "# The time -1.7 seconds is represented as {sec: -2, nanosec: 3e8}\n"
    "# The time 1.7 seconds is represented as {sec: 1, nanosec: 7e8}\n"
    "uint32 nanosec\n"
)


def _concatenated(top: str, *dependencies: tuple[str, str]) -> str:
    return top + "".join(f"{SEPARATOR}MSG: {name}\n{text}" for name, text in dependencies)


DEFINITIONS: dict[str, str] = {
    "std_msgs/msg/Float64MultiArray": _concatenated(
        _FLOAT64_MULTI_ARRAY,
        ("std_msgs/MultiArrayLayout", _MULTI_ARRAY_LAYOUT),
        ("std_msgs/MultiArrayDimension", _MULTI_ARRAY_DIMENSION)),
    "rosgraph_msgs/msg/Clock": _concatenated(
        _CLOCK, ("builtin_interfaces/Time", _TIME)),
}
"""Message type (as in msg_schemas.contract) -> complete ros2msg definition."""


def definition(msg_type: str) -> str:
    """The complete definition of a contract message type; KeyError names the known types."""
    try:
        return DEFINITIONS[msg_type]
    except KeyError:
        raise KeyError(f"no message definition for {msg_type!r}; known: {sorted(DEFINITIONS)}") from None
