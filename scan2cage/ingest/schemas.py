"""ROS 2 ``.msg`` definitions of the messages scan2cage writes, and rosbag2's full-text layout.

mcap-ros2-support ships no definitions, so the writer embeds these. Field
lines (types, names, constants, defaults) are those of the ROS 2 interfaces;
comments are our own. ``full_text`` joins a definition and its dependencies
exactly as rosbag2's ``LocalMessageDefinitionSource`` does.

Examples:
    >>> full_text("std_msgs/msg/Header").count("MSG: ")
    1
    >>> full_text("std_msgs/msg/Header").splitlines()[-4]
    'MSG: builtin_interfaces/Time'
"""

from __future__ import annotations

import re

__all__ = ["MSG_DEFINITIONS", "dependencies", "full_text", "short_name"]

# Keys are "pkg/Type"; every text ends with a newline, as a .msg file does.
MSG_DEFINITIONS: dict[str, str] = {
    "builtin_interfaces/Time": """\
# A point in time: seconds and nanoseconds since the epoch of the clock used.
int32 sec
uint32 nanosec
""",
    "std_msgs/Header": """\
# Time of acquisition and the coordinate frame the data is expressed in.
builtin_interfaces/Time stamp
string frame_id
""",
    "sensor_msgs/LaserScan": """\
# A single scan from a planar laser range finder; angles in radians about the
# frame's z axis, counter-clockwise from x; ranges in metres.
std_msgs/Header header

float32 angle_min        # angle of the first beam
float32 angle_max        # angle of the last beam
float32 angle_increment  # angle between beams

float32 time_increment   # seconds between beams
float32 scan_time        # seconds between scans

float32 range_min        # readings below are not returns
float32 range_max        # readings above are not returns

float32[] ranges         # one per beam
float32[] intensities    # one per beam, or empty
""",
    "sensor_msgs/PointField": """\
# One named channel of a PointCloud2 point: its byte offset and datatype.
uint8 INT8    = 1
uint8 UINT8   = 2
uint8 INT16   = 3
uint8 UINT16  = 4
uint8 INT32   = 5
uint8 UINT32  = 6
uint8 FLOAT32 = 7
uint8 FLOAT64 = 8

string name      # channel name, e.g. "x"
uint32 offset    # byte offset from the start of the point
uint8  datatype  # one of the constants above
uint32 count     # elements in the channel
""",
    "sensor_msgs/PointCloud2": """\
# N-dimensional points in a binary blob laid out as described by "fields".
# Organised clouds have height > 1 (an image grid); unorganised ones height 1.
std_msgs/Header header

uint32 height
uint32 width

PointField[] fields

bool    is_bigendian # byte order of the data
uint32  point_step   # bytes per point
uint32  row_step     # bytes per row
uint8[] data         # row_step * height bytes

bool is_dense        # true if no point is invalid
""",
    "sensor_msgs/Image": """\
# An uncompressed image; pixel (0, 0) is the top left, rows top to bottom.
std_msgs/Header header

uint32 height           # rows
uint32 width            # columns

string encoding         # pixel layout, e.g. rgb8, mono8, 16UC1, 32FC1

uint8 is_bigendian      # byte order of multi-byte pixels
uint32 step             # bytes per row
uint8[] data            # step * height bytes
""",
    "sensor_msgs/CompressedImage": """\
# A compressed image (jpeg or png).
std_msgs/Header header

string format           # e.g. "jpeg", "png", "rgb8; jpeg compressed bgr8"
uint8[] data            # the compressed bytes
""",
    "sensor_msgs/RegionOfInterest": """\
# A sub-window of an image (all zero = the full image).
uint32 x_offset
uint32 y_offset
uint32 height
uint32 width
bool do_rectify
""",
    "sensor_msgs/CameraInfo": """\
# Calibration of a camera: intrinsics k, distortion d, rectification r and
# projection p, for images of the given size.
std_msgs/Header header

uint32 height
uint32 width

string distortion_model  # e.g. "plumb_bob", "equidistant"

float64[] d              # distortion parameters
float64[9] k             # intrinsic matrix, row-major
float64[9] r             # rectification rotation, row-major
float64[12] p            # projection matrix, row-major

uint32 binning_x
uint32 binning_y

RegionOfInterest roi
""",
    "geometry_msgs/Vector3": """\
# A vector in free space.
float64 x
float64 y
float64 z
""",
    "geometry_msgs/Quaternion": """\
# An orientation as a unit quaternion (x, y, z, w).
float64 x 0
float64 y 0
float64 z 0
float64 w 1
""",
    "geometry_msgs/Point": """\
# The position of a point in free space.
float64 x
float64 y
float64 z
""",
    "geometry_msgs/Pose": """\
# A position and an orientation in free space.
Point position
Quaternion orientation
""",
    "geometry_msgs/PoseArray": """\
# An array of poses, all in the header's frame.
std_msgs/Header header
Pose[] poses
""",
    "geometry_msgs/Transform": """\
# The transform from a child frame to its parent frame.
Vector3 translation
Quaternion rotation
""",
    "geometry_msgs/TransformStamped": """\
# The pose of child_frame_id in header.frame_id at header.stamp.
std_msgs/Header header
string child_frame_id
Transform transform
""",
    "tf2_msgs/TFMessage": """\
# A batch of transforms, as published on /tf and /tf_static.
geometry_msgs/TransformStamped[] transforms
""",
}

_SEPARATOR = "=" * 80 + "\n"
# rosbag2's MSG_FIELD_TYPE_REGEX: the first word of a line, with an optional array suffix.
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string"
    .split()
)


def short_name(msgtype: str) -> str:
    """``"pkg/msg/Type"`` or ``"pkg/Type"`` → ``"pkg/Type"``.

    >>> short_name("sensor_msgs/msg/LaserScan"), short_name("sensor_msgs/LaserScan")
    ('sensor_msgs/LaserScan', 'sensor_msgs/LaserScan')
    """
    parts = msgtype.split("/")
    return f"{parts[0]}/{parts[-1]}" if len(parts) == 3 and parts[1] == "msg" else msgtype


def dependencies(text: str, package: str) -> list[str]:
    """The non-primitive field types of a ``.msg`` text, sorted, as rosbag2 lists them.

    >>> dependencies(MSG_DEFINITIONS["sensor_msgs/CameraInfo"], "sensor_msgs")
    ['sensor_msgs/RegionOfInterest', 'std_msgs/Header']
    """
    found = set()
    for name in _FIELD_TYPE.findall(text):
        if name not in _PRIMITIVES:
            found.add(name if "/" in name else f"{package}/{name}")
    return sorted(found)


def full_text(msgtype: str, definitions: dict[str, str] = MSG_DEFINITIONS) -> str:
    """The ``ros2msg`` schema text for ``msgtype``: rosbag2's depth-first layout.

    Each dependency not yet written follows its parent as ``"\\n"``, a line of
    80 ``=``, ``"MSG: pkg/Type"`` and its text.
    """
    seen: set[str] = set()

    def append(name: str) -> str:
        if name not in definitions:
            raise KeyError(f"no .msg definition for {name!r}; known: {sorted(definitions)}")
        text = definitions[name]
        result = text
        for dep in dependencies(text, name.split("/")[0]):
            if dep not in seen:
                seen.add(dep)
                result += "\n" + _SEPARATOR + f"MSG: {dep}\n" + append(dep)
        return result

    return append(short_name(msgtype))
