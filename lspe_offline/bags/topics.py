"""Topic maps: which topic of a bag plays which role (camera, odometry, command, goal, episode, truth,
pose).

``pose`` (optional) is a pose source that replaces the odometry's pose where a bag has one: a SLAM
pose (slam_toolbox publishes ``/pose``, geometry_msgs/PoseWithCovarianceStamped, in its ``map``
frame), or any localisation's PoseStamped / Odometry; the odometry still gives the body velocity.
Its poses are one consistent frame already, so such a bag maps with ``--map-odometry exact``.

A topic map is a YAML file in ``datasets/`` (default ``datasets/go2.yaml``). Each
role lists candidate topics; the first one the bag has is taken. Roles in
``required`` must be found, or the error lists the topics the bag does have.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

from lspe_offline.errors import LspeError

ROLES = ("camera", "odometry", "command", "goal", "episode", "truth", "pose")

#: Topic names the simulator writes; the same ones go2_ros2_sdk publishes.
CAMERA_COMPRESSED = "/camera/image_raw/compressed"
CAMERA_RAW = "/camera/image_raw"
ODOM = "/odom"
CMD_VEL = "/cmd_vel"
GOAL = "/goal_pose"
EPISODE = "/lspe/episode"
TRUTH = "/lspe/truth/odom"
"""The simulator's ground-truth pose (world frame), beside ``/odom`` for measurement only; a real bag
may name a motion-capture topic in this role. Nothing reads it as odometry."""

#: Message types each role accepts.
ROLE_TYPES = {
    "camera": ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image"),
    "odometry": ("nav_msgs/msg/Odometry",),
    "command": ("geometry_msgs/msg/Twist",),
    "goal": ("geometry_msgs/msg/PoseStamped",),
    "episode": ("std_msgs/msg/String",),
    "truth": ("nav_msgs/msg/Odometry",),
    "pose": ("geometry_msgs/msg/PoseWithCovarianceStamped", "geometry_msgs/msg/PoseStamped",
             "nav_msgs/msg/Odometry"),
}


def repo_datasets_dir() -> Path:
    """``datasets/`` at the repository root (data, not code)."""
    return Path(__file__).resolve().parents[2] / "datasets"


DEFAULT_TOPIC_MAP = repo_datasets_dir() / "go2.yaml"


@dataclass
class TopicMap:
    """Candidate topics per role, and which roles a bag must have."""

    candidates: dict[str, list[str]]
    required: tuple[str, ...] = ("camera", "odometry", "command")
    robot_type: str = "unitree_go2"
    source: str = "built-in"
    resolved: dict[str, str] = field(default_factory=dict)

    @classmethod
    def load(cls, path: str | Path | None = None) -> TopicMap:
        path = Path(path) if path is not None else DEFAULT_TOPIC_MAP
        if not path.is_file():
            raise LspeError(f"{path}: topic map not found")
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError:
            raise LspeError(f"{path}: topic map is not valid YAML") from None
        cands = {}
        for role in ROLES:
            value = data.get(role, [])
            cands[role] = [value] if isinstance(value, str) else list(value or [])
        unknown = set(data) - set(ROLES) - {"required", "robot_type"}
        if unknown:
            raise LspeError(f"{path}: unknown role(s) {', '.join(sorted(unknown))}; "
                            f"known: {', '.join(ROLES)}")
        required = tuple(data.get("required", ("camera", "odometry", "command")))
        return cls(cands, required, data.get("robot_type", "unitree_go2"), str(path))

    def resolve(self, bag_topics: dict[str, str], bag_name: str = "bag") -> dict[str, str]:
        """Role -> topic for this bag; raises naming the missing role and the bag's topics."""
        out: dict[str, str] = {}
        for role in ROLES:
            for topic in self.candidates.get(role, []):
                if topic in bag_topics:
                    msgtype = bag_topics[topic]
                    if msgtype not in ROLE_TYPES[role]:
                        raise LspeError(
                            f"{bag_name}: topic {topic} ({role}) carries {msgtype}, "
                            f"expected one of {', '.join(ROLE_TYPES[role])}"
                        )
                    out[role] = topic
                    break
        missing = [r for r in self.required if r not in out]
        if missing:
            have = ", ".join(f"{t} [{m}]" for t, m in sorted(bag_topics.items())) or "no topics"
            wanted = "; ".join(f"{r}: {' or '.join(self.candidates.get(r, [])) or '(none listed)'}"
                               for r in missing)
            raise LspeError(f"{bag_name}: missing topic for {wanted} (topic map {self.source}); "
                            f"the bag has {have}")
        self.resolved = out
        return out
