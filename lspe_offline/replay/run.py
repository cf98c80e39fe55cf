"""The run to replay, one row per frame, read from an MCAP bag or from a dataset.

A bag is replayed as it was recorded: one frame per camera message, stamped
with its header time (log time when unset, as the converter does), its JPEG
bytes kept as they are, and the pose and command that were current when the
frame arrived (the last odometry and velocity command at or before it). A
dataset is replayed at its own frame rate, from the decoded arrays every
training stage reads.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lspe_offline.bags.messages import quaternion_yaw
from lspe_offline.bags.reader import BagReader
from lspe_offline.bags.topics import TopicMap
from lspe_offline.data import align
from lspe_offline.data.cache import measured_pose
from lspe_offline.data.episodes import message_time_ns, parse_marker
from lspe_offline.errors import LspeError
from lspe_offline.progress import ProgressBar

log = logging.getLogger(__name__)


@dataclass
class RunFrames:
    """Everything replay logs that needs no model, as aligned per-frame arrays."""

    source: Path
    """Where the frames came from (bag or dataset)."""
    index: np.ndarray
    """(N,) int64 frame number on the ``frame`` timeline: camera message or dataset row."""
    episode: np.ndarray
    """(N,) int64 episode of each frame."""
    pose: np.ndarray
    """(N, 3) float64 odometry pose x m, y m, yaw rad."""
    command: np.ndarray
    """(N, 2) float32 recorded velocity command (vx m/s, wz rad/s)."""
    time_ns: np.ndarray | None = None
    """(N,) int64 bag time of each frame, when the source has one."""
    jpeg: list[bytes] | None = None
    """Encoded camera frames straight from the source, when it stores JPEG."""
    images: np.ndarray | None = None
    """(N, H, W, 3) uint8 decoded camera frames, when the source has no JPEG."""
    reward: np.ndarray | None = None
    """(N,) float32 task reward, when the source has one."""
    goal_world: np.ndarray | None = None
    """(N, 2) float64 goal position in the odometry frame, when known."""
    episode_time_s: np.ndarray | None = None
    """(N,) seconds since the episode began, for a dataset with no bag clock."""
    episodes_meta: dict[int, dict] = field(default_factory=dict)
    """Episode -> its start marker (level, layout seed, goal), from ``/lspe/episode``."""

    def __len__(self) -> int:
        return int(self.index.shape[0])

    def select(self, keep: np.ndarray) -> RunFrames:
        """The frames where ``keep`` (bool (N,)) is true."""
        idx = np.flatnonzero(keep)

        def take(a):
            return None if a is None else a[idx]

        return RunFrames(
            source=self.source,
            index=self.index[idx],
            episode=self.episode[idx],
            pose=self.pose[idx],
            command=self.command[idx],
            time_ns=take(self.time_ns),
            jpeg=None if self.jpeg is None else [self.jpeg[i] for i in idx],
            images=take(self.images),
            reward=take(self.reward),
            goal_world=take(self.goal_world),
            episode_time_s=take(self.episode_time_s),
            episodes_meta={e: m for e, m in self.episodes_meta.items()
                           if e in set(self.episode[idx].tolist())},
        )


def filter_episodes(frames: RunFrames, episodes: list[int] | None) -> RunFrames:
    """Keep the listed episodes; an episode the run does not have is an error naming what it has."""
    if not episodes:
        return frames
    have = sorted(set(frames.episode.tolist()))
    missing = sorted(set(episodes) - set(have))
    if missing:
        raise LspeError(f"{frames.source}: --episodes {', '.join(map(str, missing))} not in the run "
                        f"(it has episodes {', '.join(map(str, have)) or 'none'})")
    return frames.select(np.isin(frames.episode, episodes))


def _is_jpeg(fmt: str, data: bytes) -> bool:
    return "jpeg" in fmt.lower() or "jpg" in fmt.lower() or data[:2] == b"\xff\xd8"


def _raw_image(msg, topic: str) -> np.ndarray:
    """An RGB array from a ``sensor_msgs/Image`` (rgb8 / bgr8 / mono8)."""
    enc = str(msg.encoding).lower()
    channels = {"rgb8": 3, "bgr8": 3, "mono8": 1}.get(enc)
    if channels is None:
        raise LspeError(f"{topic}: image encoding {msg.encoding!r} is not one of rgb8, bgr8, mono8")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    buf = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(h, step)[:, : w * channels]
    img = buf.reshape(h, w, channels)
    if enc == "bgr8":
        img = img[..., ::-1]
    if channels == 1:
        img = np.repeat(img, 3, axis=2)
    return np.ascontiguousarray(img)


def _sample_and_hold(times: np.ndarray, values: np.ndarray, at: np.ndarray, default: np.ndarray
                     ) -> np.ndarray:
    """The last value at or before each time in ``at`` (``default`` before the first): the converter's
    :func:`~lspe_offline.data.align.hold_last` over the messages in time order."""
    order = np.argsort(times, kind="stable")
    out, had = align.hold_last(times[order], values[order], at)
    out[~had] = default
    return out.astype(values.dtype)


def frames_from_bag(path: str | Path, topic_map: str | Path | None = None) -> RunFrames:
    """Read a bag once into per-camera-frame rows (no model, no conversion)."""
    return read_bag(path, topic_map)[0]


def read_bag(path: str | Path, topic_map: str | Path | None = None, dataset=None,
             ) -> tuple[RunFrames, np.ndarray | None]:
    """Read a bag once into per-camera-frame rows, and, given the bag's converted ``dataset``,
    the bag time of each of its rows (see :func:`converted_frame_times`) in the same pass.

    Episodes follow the ``/lspe/episode`` start markers when the bag has them
    (a frame belongs to the last episode started at or before it); without
    markers the whole bag is episode 0.
    """
    path = Path(path)
    reader = BagReader(path)
    topic_map = TopicMap.load(topic_map)
    roles = topic_map.resolve(reader.topics(), bag_name=str(path))
    wanted = {roles[r]: r for r in ("camera", "odometry", "command", "goal", "episode") if r in roles}
    seen = _BagStreams(path)

    def tap(messages):
        for msg in messages:
            seen.file(msg, wanted[msg.topic])
            yield msg

    stream = tap(ProgressBar(reader.messages(sorted(wanted)), desc=f"reading {path.name}", unit="msg",
                      leave=False))
    row_times = None
    if dataset is not None:
        # The converter splits and aligns the same stream as it goes by: one read, one decode.
        row_times = converted_frame_times(path, dataset, stream, topic_map.source)
    for _ in stream:
        pass
    reader.report.warn()
    if not seen.cam_t:
        raise LspeError(f"{path}: no frames on camera topic {roles['camera']}")
    return seen.frames(), row_times


@dataclass
class _BagStreams:
    """What :func:`read_bag` keeps of each role's messages, in arrival order, stamped on the
    converter's clock (header stamp, else log time) so a bag's frames and its dataset's rows match."""

    path: Path
    cam_t: list[int] = field(default_factory=list)
    jpeg: list[bytes] = field(default_factory=list)
    raw: list[np.ndarray] = field(default_factory=list)
    odom_t: list[int] = field(default_factory=list)
    odom: list[tuple[float, float, float]] = field(default_factory=list)
    cmd_t: list[int] = field(default_factory=list)
    cmd: list[tuple[float, float]] = field(default_factory=list)
    goal_t: list[int] = field(default_factory=list)
    goal: list[tuple[float, float]] = field(default_factory=list)
    starts: list[tuple[int, int, dict]] = field(default_factory=list)
    """(time, episode, marker) of every episode start marker."""

    def file(self, msg, role: str) -> None:
        d = msg.decoded
        t = message_time_ns(msg)
        if role == "camera":
            self.cam_t.append(t)
            if msg.msgtype.endswith("CompressedImage"):
                data = bytes(d.data)
                if not _is_jpeg(str(d.format), data):
                    raise LspeError(f"{self.path}: {msg.topic} carries {d.format!r} frames; "
                                    "replay reads JPEG compressed images")
                self.jpeg.append(data)
            else:
                self.raw.append(_raw_image(d, msg.topic))
        elif role == "odometry":
            p = d.pose.pose
            self.odom_t.append(t)
            self.odom.append((float(p.position.x), float(p.position.y), quaternion_yaw(p.orientation)))
        elif role == "command":
            self.cmd_t.append(t)
            self.cmd.append((float(d.linear.x), float(d.angular.z)))
        elif role == "goal":
            self.goal_t.append(t)
            self.goal.append((float(d.pose.position.x), float(d.pose.position.y)))
        elif role == "episode":
            # The converter's reading: a marker that is not a JSON object is warned about and skipped.
            event = parse_marker(msg, self.path)
            if event is not None and event.get("event") == "start":
                self.starts.append((t, int(event.get("episode", len(self.starts))), event))

    def frames(self) -> RunFrames:
        """One row per camera frame, holding the pose, command, episode and goal current then."""
        times = np.asarray(self.cam_t, dtype=np.int64)
        pose = _sample_and_hold(np.asarray(self.odom_t, np.int64),
                                np.asarray(self.odom, np.float64).reshape(-1, 3), times, np.zeros(3))
        command = _sample_and_hold(np.asarray(self.cmd_t, np.int64),
                                   np.asarray(self.cmd, np.float32).reshape(-1, 2), times,
                                   np.zeros(2, np.float32))
        if self.starts:
            start_t = np.asarray([s[0] for s in self.starts], np.int64)
            ep_ids = np.asarray([s[1] for s in self.starts], np.int64)
            # Frames before the first marker belong to the first episode: recorders start the camera first.
            episode = _sample_and_hold(start_t, ep_ids, times, ep_ids[:1].reshape(()))
            meta = {s[1]: s[2] for s in self.starts}
        else:
            episode = np.zeros(times.size, np.int64)
            meta = {}
        goal_world = None
        if self.goal_t:
            goal_world = _sample_and_hold(np.asarray(self.goal_t, np.int64),
                                          np.asarray(self.goal, np.float64), times, np.full(2, np.nan))
        elif any("goal" in m for m in meta.values()):
            goal_world = np.stack([np.asarray(meta.get(int(e), {}).get("goal", (np.nan, np.nan)),
                                              np.float64) for e in episode])
        return RunFrames(
            source=self.path,
            index=np.arange(times.size, dtype=np.int64),
            episode=episode.astype(np.int64),
            pose=pose,
            command=command.astype(np.float32),
            time_ns=times,
            jpeg=self.jpeg if self.jpeg else None,
            images=np.stack(self.raw) if self.raw else None,
            goal_world=goal_world,
            episodes_meta=meta,
        )


def goal_in_world(pose: np.ndarray, goal_robot: np.ndarray) -> np.ndarray:
    """World position of a goal given in the robot's frame (forward, left) at ``pose``."""
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    gx, gy = goal_robot[:, 0], goal_robot[:, 1]
    return np.stack([pose[:, 0] + c * gx - s * gy, pose[:, 1] + s * gx + c * gy], axis=1)


def frames_from_dataset(dataset, source: str | Path = "dataset",
                        episodes_meta: dict[int, dict] | None = None) -> RunFrames:
    """Per-row frames of a decoded training dataset (images decoded, no bag clock unless it kept one)."""
    episode = np.asarray(dataset.episode_index).astype(np.int64)
    n = len(episode)
    index = getattr(dataset, "index", None)
    index = np.asarray(index, np.int64) if isinstance(index, np.ndarray) else np.arange(n, dtype=np.int64)
    pose = np.asarray(measured_pose(dataset), np.float64).reshape(n, 3)  # drawn over the floor plan
    goal = getattr(dataset, "goal", None)
    time_ns = frame_times_ns(dataset)
    fps = float(getattr(dataset, "fps", 0) or 0)
    frame_index = np.asarray(dataset.frame_index, np.float64).reshape(n)
    return RunFrames(
        source=Path(source),
        index=index,
        episode=episode,
        pose=pose,
        command=np.asarray(dataset.action, np.float32).reshape(n, -1)[:, :2],
        time_ns=time_ns,
        images=np.asarray(dataset.images),
        reward=np.asarray(dataset.reward, np.float32).reshape(n),
        goal_world=None if goal is None else goal_in_world(pose, np.asarray(goal, np.float64).reshape(n, 2)),
        episode_time_s=frame_index / fps if time_ns is None and fps > 0 else None,
        episodes_meta=dict(episodes_meta or {}),
    )


def frame_times_ns(dataset) -> np.ndarray | None:
    """Each row's time on the recording's clock, when the dataset kept it."""
    for name in ("t_ns", "time_ns", "timestamp_ns"):
        value = getattr(dataset, name, None)
        if isinstance(value, np.ndarray) and value.shape[:1] == (len(dataset.episode_index),):
            return value.astype(np.int64)
    return None



def converted_frame_times(bag: str | Path, dataset, messages=None, topic_map_source: str | None = None,
                          ) -> np.ndarray | None:
    """The bag time of every row of ``bag``'s converted dataset, or None when it cannot be told.

    A converted dataset keeps LeRobot's per-episode timestamps, not the bag's
    clock. The clock is recovered by running the converter's own episode split
    and grid alignment again over the bag, with the config its conversion
    report recorded, but with no image decoding (the grid does not depend on
    pixels). The result is trusted only if every episode comes out with the
    dataset's length.
    """
    from lspe_offline.checkpoint import read_json
    from lspe_offline.config import from_dict
    from lspe_offline.data.conversion_report import REPORT_FILE
    from lspe_offline.data.convert_config import ConvertConfig
    from lspe_offline.data.episode_frames import align_episode
    from lspe_offline.data.episodes import split_episodes

    root = lerobot_root(dataset)
    if root is None or not (Path(root) / REPORT_FILE).is_file():
        return None
    report = read_json(Path(root) / REPORT_FILE)
    known = {f for f in ConvertConfig.__dataclass_fields__}
    cfg = from_dict(ConvertConfig, {k: v for k, v in report.get("config", {}).items() if k in known},
                    source=str(Path(root) / REPORT_FILE))
    reader = BagReader(bag)
    topic_map = TopicMap.load(cfg.topic_map)
    roles = topic_map.resolve(reader.topics(), str(bag))
    split = cfg.split if cfg.split != "auto" else ("marker" if "episode" in roles else "gap")
    blank = np.zeros((cfg.image_size, cfg.image_size, 3), np.uint8)
    times: list[np.ndarray] = []
    if messages is None or topic_map.source != topic_map_source:
        # The conversion used another topic map than the caller's stream: read the bag again.
        messages = ProgressBar(reader.messages(sorted(set(roles.values()))), desc="bag clock", unit="msg",
                        leave=False)
    for buf in split_episodes(messages, roles, Path(bag), split, cfg.gap_s, cfg.duration_s):
        ep = align_episode(buf, cfg, lambda msg, topic: blank, roles["camera"])
        if ep is not None and len(ep) >= cfg.min_episode_frames:
            times.append(np.asarray(ep.t_ns, np.int64))
    episode = np.asarray(dataset.episode_index).astype(np.int64)
    lengths = [int((episode == e).sum()) for e in np.unique(episode)]
    if [len(t) for t in times] != lengths:
        log.warning("%s: re-aligning the bag gave episode lengths %s, the dataset has %s",
                    bag, [len(t) for t in times][:8], lengths[:8])
        return None
    out = np.zeros(len(episode), np.int64)
    for e, t in zip(np.unique(episode), times):
        rows = np.flatnonzero(episode == e)
        out[rows[np.argsort(np.asarray(dataset.frame_index)[rows], kind="stable")]] = t
    return out


def lerobot_root(dataset, fallback: str | Path | None = None) -> Path | None:
    """The LeRobot dataset a decoded dataset was built from (its cache records the source)."""
    meta = getattr(dataset, "meta", None) or {}
    for root in (meta.get("source"), getattr(dataset, "root", None), fallback):
        if root is not None and (Path(root) / "meta").is_dir():
            return Path(root)
    return None
