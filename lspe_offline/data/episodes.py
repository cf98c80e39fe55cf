"""Splitting a bag's message stream into episodes, holding one episode in memory at a time; and
:func:`successor_rows`, the order of a dataset's rows within their episodes.

Messages arrive in file order from :class:`~lspe_offline.bags.reader.BagReader`.
Each one is filed into the open episode's buffer; when the episode closes (end
marker, time gap, duration, or end of bag) the buffer is handed out and
forgotten, so memory is bounded by the longest episode, not the bag. Camera
payloads stay compressed in the buffer; only the images that frames use are
decoded later.

Split modes (``split``):

- ``marker``: ``/lspe/episode`` start/end events (JSON); messages outside a
  start..end window are not part of any episode and are counted.
- ``gap``: a silence longer than ``gap_s`` on the camera/odometry/command topics.
- ``duration``: consecutive windows of ``duration_s`` seconds.
- ``bag``: the whole bag is one episode.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lspe_offline.bags.messages import quaternion_yaw, stamp_ns
from lspe_offline.bags.reader import BagMessage
from lspe_offline.errors import LspeError

log = logging.getLogger(__name__)

SPLIT_MODES = ("marker", "gap", "duration", "bag")


def message_time_ns(msg: BagMessage) -> int:
    """The header stamp when the message has a set one, else its log time.

    Header stamps say when the data was measured; log times say when the
    recorder saw it (late, and jittered), so stamps win when present.
    """
    hdr = msg.header if msg.decoded is None else getattr(msg.decoded, "header", None)
    if hdr is not None:
        t = stamp_ns(hdr.stamp)
        if t > 0:
            return t
    return int(msg.log_time_ns)


@dataclass
class EpisodeBuffer:
    """The raw content of one episode: per role, (time, value) rows in arrival order."""

    bag: Path
    index_in_bag: int
    camera: list[tuple[int, Any]] = field(default_factory=list)
    odom: list[tuple[int, float, float, float, float, float]] = field(default_factory=list)
    odom_lazy: list[tuple[int, BagMessage]] = field(default_factory=list)
    """Odometry read lazily (stamp, undecoded message): decoded only where alignment needs it."""
    cmd: list[tuple[int, float, float]] = field(default_factory=list)
    goal: list[tuple[int, float, float]] = field(default_factory=list)
    truth: list[tuple[int, float, float, float]] = field(default_factory=list)
    """Ground-truth poses (stamp, x, y, yaw) from the topic map's ``truth`` role, for measurement only."""
    pose_source: list[tuple[int, float, float, float]] = field(default_factory=list)
    """Poses (stamp, x, y, yaw) of the topic map's ``pose`` role (a SLAM pose), which replace the
    odometry's where a bag has them."""
    inherited_goal: tuple[float, float] | None = None
    marker_start: dict[str, Any] | None = None
    marker_end: dict[str, Any] | None = None
    first_log_ns: int | None = None
    last_log_ns: int | None = None
    stamp_backstep_ns: dict[str, int] = field(default_factory=dict)
    """Per grid role (camera, odometry, command), the largest step back of a stamp from the latest one
    before it on its topic: a small one is delivery order, a large one a clock that was set back."""
    _latest_stamp: dict[str, int] = field(default_factory=dict, repr=False)

    @property
    def empty(self) -> bool:
        return not (self.camera or self.odom or self.odom_lazy or self.cmd)

    def odometry_sampler(self) -> tuple[np.ndarray, Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]]:
        """Sorted unique odometry stamps, and ``at(indices) -> (pose, twist)`` for some of them.

        The order and duplicate handling are those of :meth:`sorted_odometry`;
        lazily read messages are decoded only for the indices asked for.
        """
        n_eager = len(self.odom)
        t = np.array([row[0] for row in self.odom] + [row[0] for row in self.odom_lazy], dtype=np.int64)
        order = np.argsort(t, kind="stable")
        t = t[order]
        keep = np.concatenate([[True], np.diff(t) > 0]) if len(t) else np.zeros(0, bool)
        src = order[keep]

        def at(indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            rows = np.zeros((len(indices), 5), dtype=np.float64)
            for r, i in enumerate(indices):
                k = int(src[i])
                rows[r] = (self.odom[k][1:] if k < n_eager
                           else _odom_row(self.odom_lazy[k - n_eager][1].decode()))
            return rows[:, 0:3], rows[:, 3:5]

        return t[keep], at

    def sorted_odometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, pose (x, y, yaw), twist (vx, wz)) sorted by stamp, duplicate stamps dropped."""
        t, at = self.odometry_sampler()
        if len(t) == 0:
            return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 2))
        pose, twist = at(np.arange(len(t)))
        return t, pose, twist

    def sorted_commands(self) -> tuple[np.ndarray, np.ndarray]:
        return _by_time(self.cmd, 2)

    def sorted_goals(self) -> tuple[np.ndarray, np.ndarray]:
        return _by_time(self.goal, 2)

    def sorted_truth(self) -> tuple[np.ndarray, np.ndarray]:
        """(t, true pose (x, y, yaw)) sorted by stamp; empty without a truth topic."""
        return _by_time(self.truth, 3)

    def sorted_pose_source(self) -> tuple[np.ndarray, np.ndarray]:
        """(t, pose (x, y, yaw)) of the topic map's ``pose`` role (a SLAM pose) sorted by stamp."""
        return _by_time(self.pose_source, 3)

    def sorted_camera(self) -> tuple[np.ndarray, list[Any]]:
        t = np.array([row[0] for row in self.camera], dtype=np.int64)
        order = np.argsort(t, kind="stable")
        return t[order], [self.camera[i][1] for i in order]


@dataclass
class SplitStats:
    """What the splitter saw: messages that fell outside any episode, out-of-order arrivals."""

    outside_episodes: int = 0
    out_of_order: int = 0
    unmatched_markers: int = 0
    empty_episodes: int = 0
    """Episodes with no camera, odometry or command message (a start marker right before its end)."""


def split_episodes(messages: Iterable[BagMessage], roles: dict[str, str], bag: Path, split: str,
                   gap_s: float = 2.0, duration_s: float = 30.0,
                   stats: SplitStats | None = None) -> Iterator[EpisodeBuffer]:
    """Yield one :class:`EpisodeBuffer` per episode of a bag, as each one closes."""
    if split not in SPLIT_MODES:
        raise LspeError(f"split mode {split!r} unknown; known: {', '.join(SPLIT_MODES)}")
    if split == "marker" and "episode" not in roles:
        raise LspeError(f"{bag}: split 'marker' needs an episode marker topic, and the bag has none")
    stats = stats if stats is not None else SplitStats()
    topic_role = {t: r for r, t in roles.items()}
    gap_ns = int(gap_s * 1e9)
    duration_ns = int(duration_s * 1e9)
    index = 0
    last_goal: tuple[float, float] | None = None
    current: EpisodeBuffer | None = None if split == "marker" else EpisodeBuffer(bag, 0)
    last_stream_ns: int | None = None
    window_start_ns: int | None = None

    def close() -> EpisodeBuffer | None:
        nonlocal current, index, last_goal
        done, current = current, None
        if done is None or done.empty:
            stats.empty_episodes += done is not None
            return None
        index += 1
        if done.goal:
            last_goal = done.goal[-1][1:]  # type: ignore[assignment]
        return done

    for msg in messages:
        role = topic_role.get(msg.topic)
        if role is None:
            continue
        if role == "episode":
            event = parse_marker(msg, bag)
            if event is None or split != "marker":
                continue
            if event.get("event") == "start":
                if current is not None:
                    stats.unmatched_markers += 1
                    done = close()
                    if done is not None:
                        yield done
                current = EpisodeBuffer(bag, index, inherited_goal=last_goal, marker_start=event)
            elif event.get("event") == "end":
                if current is None:
                    stats.unmatched_markers += 1
                    continue
                current.marker_end = event
                done = close()
                if done is not None:
                    yield done
            continue

        t_log = int(msg.log_time_ns)
        if split in ("gap", "duration") and role in ("camera", "odometry", "command"):
            boundary = False
            if split == "gap" and last_stream_ns is not None and t_log - last_stream_ns > gap_ns:
                boundary = True
            if split == "duration":
                if window_start_ns is None:
                    window_start_ns = t_log
                elif t_log - window_start_ns >= duration_ns:
                    boundary = True
                    window_start_ns = t_log
            if last_stream_ns is not None and t_log < last_stream_ns:
                stats.out_of_order += 1
            last_stream_ns = t_log if last_stream_ns is None else max(last_stream_ns, t_log)
            if boundary:
                done = close()
                if done is not None:
                    yield done
                current = EpisodeBuffer(bag, index, inherited_goal=last_goal)
        if current is None:
            if role == "goal":
                last_goal = _goal_xy(msg)
            else:
                stats.outside_episodes += 1
            continue
        _file(current, role, msg)

    done = close()
    if done is not None:
        if split == "marker":
            stats.unmatched_markers += 1
        yield done


def _file(buf: EpisodeBuffer, role: str, msg: BagMessage) -> None:
    t = message_time_ns(msg)
    buf.first_log_ns = msg.log_time_ns if buf.first_log_ns is None else min(buf.first_log_ns, msg.log_time_ns)
    buf.last_log_ns = msg.log_time_ns if buf.last_log_ns is None else max(buf.last_log_ns, msg.log_time_ns)
    if role not in ("goal", "truth", "pose"):  # the streams put on the frame grid
        latest = buf._latest_stamp.get(role)
        if latest is not None and t < latest:
            buf.stamp_backstep_ns[role] = max(buf.stamp_backstep_ns.get(role, 0), latest - t)
        buf._latest_stamp[role] = t if latest is None else max(latest, t)
    d = msg.decoded
    if role == "camera":
        # A lazily read image stays a BagMessage until a frame picks it (convert decodes it then).
        buf.camera.append((t, d if d is not None else msg))
    elif role == "odometry":
        if d is None and msg.decoder is not None:
            buf.odom_lazy.append((t, msg))
        else:
            buf.odom.append((t, *_odom_row(d)))
    elif role == "command":
        d = msg.decode()
        # geometry_msgs/Twist has no header: its log time is when it was issued.
        buf.cmd.append((t, float(d.linear.x), float(d.angular.z)))
    elif role == "goal":
        x, y = _goal_xy(msg)
        buf.goal.append((t, x, y))
    elif role in ("truth", "pose"):
        rows = buf.truth if role == "truth" else buf.pose_source
        rows.append((t, *_pose_row(d if d is not None else msg.decode())))


def _odom_row(d: Any) -> tuple[float, float, float, float, float]:
    """(x, y, yaw, vx, wz) of a decoded nav_msgs/Odometry."""
    p = d.pose.pose
    tw = d.twist.twist
    return (float(p.position.x), float(p.position.y), quaternion_yaw(p.orientation),
            float(tw.linear.x), float(tw.angular.z))


def _by_time(rows: list[tuple], width: int) -> tuple[np.ndarray, np.ndarray]:
    """(stamps, values [N, width]) of (stamp, *values) rows, sorted by stamp (stably)."""
    if not rows:
        return np.zeros(0, np.int64), np.zeros((0, width))
    t = np.array([row[0] for row in rows], dtype=np.int64)
    v = np.array([row[1:] for row in rows], dtype=np.float64)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def _pose_row(d: Any) -> tuple[float, float, float]:
    """(x, y, yaw) of a decoded geometry_msgs/PoseStamped, PoseWithCovarianceStamped or nav_msgs/Odometry."""
    p = d.pose
    p = getattr(p, "pose", p)  # PoseWithCovariance (Odometry, PoseWithCovarianceStamped) wraps a Pose
    return float(p.position.x), float(p.position.y), quaternion_yaw(p.orientation)


def _goal_xy(msg: BagMessage) -> tuple[float, float]:
    pos = msg.decode().pose.position
    return float(pos.x), float(pos.y)


def parse_marker(msg: BagMessage, bag: Path) -> dict[str, Any] | None:
    """An episode marker's JSON object, or None (logged) for one that is not JSON."""
    try:
        event = json.loads(msg.decode().data)
    except (json.JSONDecodeError, TypeError):
        log.warning("%s: %s message at %d ns is not JSON; ignored", bag, msg.topic, msg.log_time_ns)
        return None
    return event if isinstance(event, dict) else None


def successor_rows(episode_index: np.ndarray, frame_index: np.ndarray) -> np.ndarray:
    """Row of s_{t+1} for every row t, or −1 on an episode's last frame (no t+1).

    Rows may come in any order; the successor is the next frame of the same episode.
    """
    n = len(episode_index)
    order = np.lexsort((frame_index, episode_index))
    successor = np.full(n, -1, dtype=np.int64)
    same = episode_index[order[1:]] == episode_index[order[:-1]]
    successor[order[:-1][same]] = order[1:][same]
    return successor
