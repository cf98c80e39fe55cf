"""ROS 2 message definitions for the topics a Go2 publishes, in the text form MCAP stores.

MCAP's ``ros2msg`` schema encoding holds a message's ``.msg`` text followed by
the definitions it depends on, each after a separator line and ``MSG: pkg/Type``
(the form ``ros2 bag record`` writes). ``mcap-ros2-support`` parses these texts
to encode and decode CDR, so they must match the real field layout of each type.
"""

from __future__ import annotations

SEPARATOR = "=" * 80

_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_POINT = "float64 x\nfloat64 y\nfloat64 z\n"
_VECTOR3 = "float64 x\nfloat64 y\nfloat64 z\n"
_QUATERNION = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
_POSE = "Point position\nQuaternion orientation\n"
_TWIST = "Vector3  linear\nVector3  angular\n"
_POSE_COV = "Pose pose\nfloat64[36] covariance\n"
_TWIST_COV = "Twist twist\nfloat64[36] covariance\n"

_DEPENDENCIES = {
    "builtin_interfaces/Time": _TIME,
    "std_msgs/Header": _HEADER,
    "geometry_msgs/Point": _POINT,
    "geometry_msgs/Vector3": _VECTOR3,
    "geometry_msgs/Quaternion": _QUATERNION,
    "geometry_msgs/Pose": _POSE,
    "geometry_msgs/Twist": _TWIST,
    "geometry_msgs/PoseWithCovariance": _POSE_COV,
    "geometry_msgs/TwistWithCovariance": _TWIST_COV,
}


def _definition(body: str, deps: list[str]) -> str:
    parts = [body.rstrip("\n")]
    for dep in deps:
        parts.append(f"{SEPARATOR}\nMSG: {dep}\n{_DEPENDENCIES[dep].rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


#: Message type name -> full MCAP ros2msg schema text.
DEFINITIONS: dict[str, str] = {
    "sensor_msgs/msg/CompressedImage": _definition(
        "std_msgs/Header header\nstring format\nuint8[] data\n",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    ),
    "sensor_msgs/msg/Image": _definition(
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
        "uint8 is_bigendian\nuint32 step\nuint8[] data\n",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    ),
    "nav_msgs/msg/Odometry": _definition(
        "std_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
        [
            "std_msgs/Header",
            "builtin_interfaces/Time",
            "geometry_msgs/PoseWithCovariance",
            "geometry_msgs/Pose",
            "geometry_msgs/Point",
            "geometry_msgs/Quaternion",
            "geometry_msgs/TwistWithCovariance",
            "geometry_msgs/Twist",
            "geometry_msgs/Vector3",
        ],
    ),
    "geometry_msgs/msg/Twist": _definition(_TWIST, ["geometry_msgs/Vector3"]),
    "geometry_msgs/msg/PoseStamped": _definition(
        "std_msgs/Header header\nPose pose\n",
        [
            "std_msgs/Header",
            "builtin_interfaces/Time",
            "geometry_msgs/Pose",
            "geometry_msgs/Point",
            "geometry_msgs/Quaternion",
        ],
    ),
    "std_msgs/msg/String": "string data\n",
}


def stamp(t_ns: int) -> dict[str, int]:
    """A ``builtin_interfaces/Time`` from nanoseconds."""
    return {"sec": int(t_ns // 1_000_000_000), "nanosec": int(t_ns % 1_000_000_000)}


def stamp_ns(msg_stamp: object) -> int:
    """Nanoseconds from a decoded ``builtin_interfaces/Time``."""
    return int(msg_stamp.sec) * 1_000_000_000 + int(msg_stamp.nanosec)  # type: ignore[attr-defined]


def header(t_ns: int, frame_id: str) -> dict[str, object]:
    return {"stamp": stamp(t_ns), "frame_id": frame_id}


def yaw_quaternion(yaw: float) -> dict[str, float]:
    import math

    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}


def quaternion_yaw(q: object) -> float:
    """Heading about +z from a decoded quaternion."""
    import math

    x, y, z, w = (float(getattr(q, k)) for k in "xyzw")
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
