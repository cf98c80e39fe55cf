"""ROS 2 bags to LeRobot v3 datasets: ``lspe-offline convert BAG... --out DIR``.

The path of the data, per bag:

1. :class:`~lspe_offline.bags.reader.BagReader` streams the messages of the
   topic map's roles in file order;
2. :func:`~lspe_offline.data.episodes.split_episodes` buffers one episode at a
   time (camera payloads still compressed);
3. :func:`align_episode` sorts each stream by stamp and puts it on the fps grid
   (:mod:`lspe_offline.data.align`): nearest image, interpolated odometry, held
   command, goal, sparse reward;
4. only the images the frames use are decoded and made square
   (:func:`~lspe_offline.data.images.fit_image`: centre-cropped to a square,
   then resized with ``cv2.INTER_AREA``, unless ``image_fit`` says pad or
   stretch; JPEGs are decoded at a reduced DCT scale when the target is small,
   which is several times faster than a full decode and then the same area
   filter);
5. frames go to LeRobot through ``LeRobotDataset.create / add_frame /
   save_episode / finalize`` with streaming video encoding (frames go straight
   to the encoder thread instead of PNG files on disk).

Everything is written into a temporary sibling of ``out`` and moved into place
at the end, so a failure leaves nothing half-written. The resolved config and a
conversion report (frames, drops, worst alignment error, per-episode lengths,
source fingerprints) are saved in ``meta/`` beside LeRobot's own metadata.

Many bags at once: ``--workers N`` (or a cluster ``--executor``) cuts the bags
into contiguous shards that this same path converts side by side, each into a
dataset of its own, merged in order at the end (:mod:`lspe_offline.data.shards`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import logging
import os
import queue
import threading
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, NamedTuple

import cv2
import numpy as np
from tqdm import tqdm

from lspe_offline.bags.reader import BagMessage, BagReader, bag_files, is_bag
from lspe_offline.bags.topics import TopicMap
from lspe_offline.checkpoint import atomic_path, write_json
from lspe_offline.config import save_config, to_dict
from lspe_offline.data import align
from lspe_offline.data import features as F
from lspe_offline.data.episodes import EpisodeBuffer, SplitStats, split_episodes
from lspe_offline.data.images import FIT_DESCRIPTIONS, IMAGE_FITS, ImageFit, fit_image
from lspe_offline.errors import LspeError
from lspe_offline.outputs import OutputSpec, prepare_output

log = logging.getLogger(__name__)

REPORT_FILE = "meta/lspe_conversion.json"
CONFIG_FILE = "meta/lspe_convert_config.yaml"
#: A dataset folder is convert's own when it carries the conversion report, and holds LeRobot's folders.
OUTPUT = OutputSpec("convert", marker=REPORT_FILE, known=("meta", "data", "videos", "images"), atomic=True)
NS = align.NS
#: A header stamp this far behind its topic's latest is a clock set back, not delivery order (which
#: reorders by milliseconds): the episode's stamps cannot be trusted, and it is skipped.
CLOCK_STEP_NS = NS // 2


@dataclass
class ConvertConfig:
    """How bags become a LeRobot dataset."""

    out: Path | None = None
    """Output dataset folder (must not exist, or be empty, unless --overwrite)."""
    repo_id: str = "local/go2_lspe"
    """LeRobot repo id written into the dataset's metadata."""
    fps: int = 10
    """Frame rate of the aligned dataset."""
    image_size: int = 64
    """Frames become image_size x image_size, the aspect ratio kept as --image-fit says (cv2.INTER_AREA)."""
    image_fit: ImageFit = "crop"
    """How a non-square camera frame becomes square: crop (centre square, then resize), pad (resize the
    long side, black borders) or stretch (resize as is, squashing the long side)."""
    topic_map: Path | None = None
    """Topic map YAML (default datasets/go2.yaml)."""
    split: Literal["auto", "marker", "gap", "duration", "bag"] = "auto"
    """Episode split: marker topic, time gap, fixed duration, one per bag; auto = marker if present
    else gap."""
    gap_s: float = 2.0
    """Silence (s) that starts a new episode in split 'gap'."""
    duration_s: float = 30.0
    """Episode length (s) in split 'duration'."""
    goal_source: Literal["auto", "fixed", "topic", "marker", "hindsight"] = "auto"
    """Where goals come from; auto = --goal, else goal topic, else marker JSON, else hindsight."""
    goal: tuple[float, ...] | None = None
    """A fixed goal X,Y in the odometry frame (metres)."""
    success_radius: float = 0.5
    """Reward 1 and episode end at the first frame within this distance (m) of the goal."""
    max_align_error_s: float = 0.075
    """Frames with no camera image or odometry sample this close in time are dropped (0.075 s
    lets a 15 Hz camera miss one frame without losing a 10 fps frame)."""
    min_episode_frames: int = 2
    """Episodes with fewer aligned frames are skipped (and counted)."""
    task: str = "navigate to the goal"
    """Task string for episodes whose marker carries none."""
    fast_jpeg: bool = True
    """Decode JPEGs at a reduced DCT scale when the target size allows it."""
    overwrite: bool = False
    """Replace an existing output folder that convert wrote (any other folder is refused)."""
    progress: bool = True
    """Show a tqdm progress bar."""
    workers: int = 1
    """Processes converting shards of the bags at once; 1 converts in this process. More cut the bags
    into as many contiguous shards (at most one per bag) that datatrove converts side by side and
    LeRobot's aggregate_datasets merges (lspe_offline.data.shards): the same dataset as one process.
    With slurm or ray: the number of shard jobs, 1 meaning one per bag."""
    executor: Literal["local", "slurm", "ray"] = "local"
    """Who runs the shard jobs: local (this machine, --workers processes), slurm (sbatch from a login
    node: the shards as an array job, the merge as a job after them) or ray (a running Ray cluster)."""
    staging: Path | None = None
    """Folder of the shard datasets and datatrove's logs and completions (default: .NAME.staging beside
    --out; on a cluster, a shared filesystem). Kept after a failure: a rerun converts only the shards
    that did not finish."""
    keep_staging: bool = False
    """Keep the shard datasets in the staging folder after a successful merge."""
    slurm_partition: str = ""
    """Slurm partition of the shard and merge jobs (executor slurm)."""
    slurm_time: str = "04:00:00"
    """Slurm time limit of one shard job (executor slurm)."""


@dataclass
class EpisodeSummary:
    """One converted episode, as the report lists it."""

    episode_index: int
    bag: str
    index_in_bag: int
    length: int
    task: str
    goal_source: str
    success: bool
    frames_dropped: int
    corrupt_images: int
    worst_align_error_ms: float
    marker: dict[str, Any] | None = None


@dataclass
class ConvertReport:
    """What a conversion produced and lost; saved as ``meta/lspe_conversion.json``."""

    out: str
    episodes: int = 0
    frames: int = 0
    frames_dropped: int = 0
    corrupt_images: int = 0
    episodes_skipped: int = 0
    truncated_at_goal: int = 0
    worst_align_error_ms: float = 0.0
    mean_align_error_ms: float = 0.0
    worst_odometry_error_ms: float = 0.0
    messages_read: int = 0
    messages_outside_episodes: int = 0
    bytes_total: int = 0
    bytes_unread: int = 0
    messages_salvaged: int = 0
    truncated_files: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    episode_lengths: list[int] = field(default_factory=list)
    episode_summaries: list[EpisodeSummary] = field(default_factory=list)
    sources: list[dict[str, Any]] = field(default_factory=list)
    images: dict[str, Any] = field(default_factory=dict)
    """Frame size, fit and the camera sizes seen, with what was done to them in words."""
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def format(self) -> str:
        return (f"{self.out}: {self.episodes} episodes, {self.frames} frames "
                f"({self.frames_dropped} dropped, {self.corrupt_images} corrupt images, "
                f"{self.episodes_skipped} episodes skipped); worst alignment error "
                f"{self.worst_align_error_ms:.1f} ms; {self.seconds:.1f} s")


# --- inputs -------------------------------------------------------------------------------


def expand_inputs(paths: Sequence[str | Path]) -> list[Path]:
    """Bags named by the user: ``.mcap`` files, ros2 bag directories, or folders holding them.

    A directory with ``metadata.yaml`` is one bag; any other directory is a
    folder of bags: each ``.mcap`` (or file-compressed ``.mcap.zstd``) file in
    it and each sub-directory that is a bag. Broken files raise here (empty,
    not MCAP) before anything is written.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    out: list[Path] = []
    for p in map(Path, paths):
        if not p.exists():
            raise LspeError(f"{p}: no such file or directory")
        if p.is_file() or (p / "metadata.yaml").is_file():
            bag_files(p)
            out.append(p)
            continue
        found = (sorted([*p.glob("*.mcap"), *p.glob("*.mcap.zstd")])
                 + sorted(d for d in p.iterdir() if d.is_dir() and is_bag(d)))
        for f in found:
            bag_files(f)
        if not found:
            raise LspeError(f"{p}: a folder with no .mcap files or ROS 2 bags in it")
        out.extend(found)
    if not out:
        raise LspeError("no bags given")
    return out


def file_fingerprint(path: Path, sample: int = 1 << 20) -> dict[str, Any]:
    """Size, mtime and a hash of the first and last MiB: cheap, and changes when the file does."""
    st = path.stat()
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        h.update(fh.read(sample))
        if st.st_size > sample:
            fh.seek(max(sample, st.st_size - sample))
            h.update(fh.read(sample))
    return {"name": path.name, "size": st.st_size, "mtime_ns": st.st_mtime_ns,
            "sha256_head_tail": h.hexdigest()}


def bag_fingerprint(path: Path) -> dict[str, Any]:
    return {"path": str(path), "files": [file_fingerprint(f) for f in bag_files(path)]}


# --- images -------------------------------------------------------------------------------


class ImageDecoder:
    """Camera message -> RGB uint8 (size, size, 3), or None for an image that will not decode.

    ``fit`` is :func:`~lspe_offline.data.images.fit_image`'s mode; ``camera_sizes``
    collects the cameras' (height, width), before fitting (a JPEG decoded at a
    reduced DCT scale counts at full scale, to within the scale factor).
    """

    _REDUCTIONS = ((8, cv2.IMREAD_REDUCED_COLOR_8), (4, cv2.IMREAD_REDUCED_COLOR_4),
                   (2, cv2.IMREAD_REDUCED_COLOR_2))

    def __init__(self, size: int, fast_jpeg: bool = True, fit: ImageFit = "crop"):
        self.size = size
        self.fast_jpeg = fast_jpeg
        self.fit = fit
        self.camera_sizes: set[tuple[int, int]] = set()
        self.undecodable = 0
        """Compressed images that would not decode (counted across threads, under a lock)."""
        self._lock = threading.Lock()
        self._reduce_flag: int | None = None

    def start_bag(self) -> None:
        """Forget the JPEG scale: each bag's camera settles its own (a fleet's bags come from several
        cameras), so a bag converts the same whichever bags come before it, in one process or a shard."""
        self._reduce_flag = None

    def __call__(self, msg: Any, topic: str) -> np.ndarray | None:
        if hasattr(msg, "format"):
            img = self._decode_compressed(msg)
            if img is None:
                with self._lock:
                    self.undecodable += 1
                return None
        else:
            img = self._raw(msg, topic)
            self.camera_sizes.add((int(img.shape[0]), int(img.shape[1])))
        return np.ascontiguousarray(fit_image(img, self.size, self.fit))

    def _decode_compressed(self, msg: Any) -> np.ndarray | None:
        buf = np.frombuffer(msg.data, dtype=np.uint8)
        if buf.size == 0:
            return None
        flag = self._reduce_flag if self._reduce_flag is not None else cv2.IMREAD_COLOR
        try:
            img = cv2.imdecode(buf, flag)
        except cv2.error:
            return None
        if img is None or img.ndim != 3:
            return None
        scale = next((f for f, fl in self._REDUCTIONS if fl == flag), 1)
        self.camera_sizes.add((int(img.shape[0]) * scale, int(img.shape[1]) * scale))
        if self._reduce_flag is None and self.fast_jpeg and "jp" in str(msg.format).lower():
            self._reduce_flag = self._pick_reduction(img.shape[0], img.shape[1])
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def _pick_reduction(self, h: int, w: int) -> int:
        # The largest DCT scale that still leaves at least the target size, so
        # the final INTER_AREA step only ever shrinks.
        for factor, flag in self._REDUCTIONS:
            if h // factor >= self.size and w // factor >= self.size:
                return flag
        return cv2.IMREAD_COLOR

    #: sensor_msgs/Image encodings -> (bytes per pixel, OpenCV conversion to RGB or None).
    #: ROS's "yuv422" is UYVY; "yuv422_yuy2" is YUYV; OpenCV-style 8UC1/8UC3 are mono and BGR.
    RAW_ENCODINGS: dict[str, tuple[int, int | None]] = {
        "rgb8": (3, None), "bgr8": (3, cv2.COLOR_BGR2RGB), "8uc3": (3, cv2.COLOR_BGR2RGB),
        "rgba8": (4, cv2.COLOR_RGBA2RGB), "bgra8": (4, cv2.COLOR_BGRA2RGB),
        "mono8": (1, cv2.COLOR_GRAY2RGB), "8uc1": (1, cv2.COLOR_GRAY2RGB),
        "yuv422": (2, cv2.COLOR_YUV2RGB_UYVY), "uyvy": (2, cv2.COLOR_YUV2RGB_UYVY),
        "yuv422_yuy2": (2, cv2.COLOR_YUV2RGB_YUYV), "yuyv": (2, cv2.COLOR_YUV2RGB_YUYV),
    }

    def _raw(self, msg: Any, topic: str) -> np.ndarray:
        enc = str(msg.encoding).lower()
        if enc not in self.RAW_ENCODINGS:
            raise LspeError(f"{topic}: sensor_msgs/Image encoding {msg.encoding!r} not supported "
                            f"(use one of {', '.join(self.RAW_ENCODINGS)})")
        channels, conversion = self.RAW_ENCODINGS[enc]
        h, w, step = int(msg.height), int(msg.width), int(msg.step)
        data = np.frombuffer(msg.data, dtype=np.uint8)
        if data.size < h * step or step < w * channels:
            raise LspeError(f"{topic}: sensor_msgs/Image data has {data.size} bytes, "
                            f"expected {h}x{step}")
        img = data[: h * step].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
        return img if conversion is None else cv2.cvtColor(img, conversion)


def image_summary(cfg: ConvertConfig, camera_sizes: set[tuple[int, int]]) -> dict[str, Any]:
    """What the conversion did to the camera frames, for ``meta/lspe_conversion.json``."""
    sizes = sorted(camera_sizes)
    square = all(h == w for h, w in sizes)
    how = FIT_DESCRIPTIONS[cfg.image_fit].format(size=cfg.image_size)
    return {"size": cfg.image_size, "fit": cfg.image_fit,
            "camera_sizes": [[h, w] for h, w in sizes],
            "how": f"square frames resized to {cfg.image_size}x{cfg.image_size}" if square and sizes else how}


# --- alignment of one episode -------------------------------------------------------------


@dataclass
class EpisodeFrames:
    """One episode on the fps grid: every per-frame array of the dataset's features."""

    t_ns: np.ndarray
    images: np.ndarray
    state: np.ndarray
    pose: np.ndarray
    action: np.ndarray
    goal_world: np.ndarray
    goal_robot: np.ndarray
    reward: np.ndarray
    done: np.ndarray
    success: np.ndarray
    align_error_ns: np.ndarray
    odom_error_ns: np.ndarray
    goal_source: str
    frames_dropped: int
    corrupt_images: int
    truncated_at_goal: bool
    nonfinite_samples: int = 0
    """Odometry and command samples dropped for being NaN or infinite."""
    longest_silence_ns: int = 0
    """The longest stretch of the episode without a camera image (a clock jump shows as hours)."""

    def __len__(self) -> int:
        return len(self.t_ns)


def align_episode(buf: EpisodeBuffer, cfg: ConvertConfig, decoder: ImageDecoder,
                  camera_topic: str, pool: Executor | None = None) -> EpisodeFrames | None:
    """Put one episode on the fps grid; None when nothing aligns (no camera or no odometry).

    Only the images frames pick are decoded (with ``pool``, several at once:
    OpenCV releases the GIL), and only the odometry samples that bracket a
    frame time are decoded for the interpolation.
    """
    cam_t, cam_msgs = buf.sorted_camera()
    odom_t, odom_at = buf.odometry_sampler()
    cmd_t, cmd_v = buf.sorted_commands()
    if len(cam_t) == 0 or len(odom_t) == 0:
        return None
    tol = int(cfg.max_align_error_s * NS)
    period = NS / cfg.fps
    lo = max(int(cam_t[0]) - tol, int(odom_t[0]))
    hi = min(int(cam_t[-1]) + tol, int(odom_t[-1]))
    phase = align.command_phase_ns(cmd_t, int(period))
    # Frames only where the camera has images: a frame further than tol + a period from every image
    # is dropped below anyway, and counted as dropped all the same.
    near_camera = align.spans(cam_t, 2 * (tol + period), margin_ns=tol + period)
    grid = align.frame_grid(lo, hi, cfg.fps, phase, spans=near_camera)
    outside = align.frame_count(lo, hi, cfg.fps, phase) - len(grid)
    if len(grid) == 0:
        return None

    cam_idx, cam_err = align.nearest(cam_t, grid)
    _, odom_err = align.nearest(odom_t, grid)
    keep = (cam_err <= tol) & (odom_err <= tol)

    def decode(j: int) -> np.ndarray | None:
        msg = cam_msgs[j]
        try:
            return decoder(msg.decode() if isinstance(msg, BagMessage) else msg, camera_topic)
        except LspeError as exc:
            raise LspeError(f"{buf.bag}: {exc}") from None

    # Decode the chosen images; a corrupt one falls back to its other neighbour in tolerance.
    first = list(dict.fromkeys(int(j) for j in cam_idx[keep]))
    decoded: dict[int, Any] = {}
    if pool is not None and first:
        # The first image alone, so the decoder settles its JPEG scale before the others run.
        decoded[first[0]] = decode(first[0])
        decoded.update({j: pool.submit(decode, j) for j in first[1:]})
    frames: dict[int, np.ndarray] = {}
    bad: set[int] = set()
    for i in np.flatnonzero(keep):
        img, used, err = None, None, None
        for j in _neighbours(cam_t, int(cam_idx[i]), int(grid[i]), tol):
            if j in bad:
                continue
            if j not in decoded:
                decoded[j] = decode(j)
            img = decoded[j]
            if isinstance(img, Future):
                img = decoded[j] = img.result()
            if img is None:
                bad.add(j)
                continue
            used, err = j, abs(int(cam_t[j]) - int(grid[i]))
            break
        if img is None:
            keep[i] = False
            continue
        frames[i] = img
        cam_idx[i], cam_err[i] = used, err
    decoded.clear()

    dropped = int((~keep).sum()) + outside
    grid, cam_err, odom_err = grid[keep], cam_err[keep], odom_err[keep]
    if len(grid) == 0:
        return None
    images = np.stack([frames[i] for i in np.flatnonzero(keep)])
    frames.clear()
    # np.interp reads only the two samples around each query: decode just those.
    below = np.searchsorted(odom_t, grid, side="right") - 1
    need = np.unique(np.concatenate([below, below + 1]).clip(0, len(odom_t) - 1))
    odom_pose, odom_twist = odom_at(need)
    finite = np.isfinite(odom_pose).all(1) & np.isfinite(odom_twist).all(1)
    cmd_finite = np.isfinite(cmd_v).all(1)
    nonfinite = int((~finite).sum() + (~cmd_finite).sum())
    if not finite.all():
        # A NaN or infinite sample is dropped; a frame with no finite sample left in tolerance goes too.
        need, odom_pose, odom_twist = need[finite], odom_pose[finite], odom_twist[finite]
        _, odom_err = align.nearest(odom_t[need], grid)
        near = odom_err <= tol
        dropped += int((~near).sum())
        grid, images, cam_err, odom_err = grid[near], images[near], cam_err[near], odom_err[near]
        if len(grid) == 0:
            return None
    cmd_t, cmd_v = cmd_t[cmd_finite], cmd_v[cmd_finite]
    pose, twist = align.interpolate_odometry(odom_t[need], odom_pose, odom_twist, grid)
    # A small lookahead absorbs log-time jitter of commands issued at the frame's own step.
    action, _ = align.hold_last(cmd_t, cmd_v, grid, lookahead_ns=int(0.3 * period))
    goal_world, source = _goals(buf, cfg, grid, pose)

    n = len(grid)
    hit = align.first_success(pose, goal_world, cfg.success_radius)
    truncated = hit is not None and hit + 1 < n
    if hit is not None:
        n = hit + 1
    reward = np.zeros(n, dtype=np.float32)
    success = np.zeros(n, dtype=bool)
    done = np.zeros(n, dtype=bool)
    done[-1] = True
    if hit is not None:
        reward[hit] = 1.0
        success[hit] = True
    return EpisodeFrames(
        t_ns=grid[:n], images=images[:n], state=twist[:n], pose=pose[:n], action=action[:n],
        goal_world=goal_world[:n], goal_robot=align.goal_in_robot_frame(goal_world[:n], pose[:n]),
        reward=reward, done=done, success=success, align_error_ns=cam_err[:n],
        odom_error_ns=odom_err[:n], goal_source=source, frames_dropped=dropped,
        corrupt_images=len(bad), truncated_at_goal=truncated, nonfinite_samples=nonfinite,
        longest_silence_ns=int(np.diff(cam_t).max(initial=0)),
    )


def _neighbours(cam_t: np.ndarray, j: int, t: int, tol: int) -> Iterator[int]:
    """Camera indices within tolerance of ``t``, nearest first (the nearest is ``j``)."""
    cands = [k for k in range(max(0, j - 2), min(len(cam_t), j + 3)) if abs(int(cam_t[k]) - t) <= tol]
    yield from sorted(cands, key=lambda k: abs(int(cam_t[k]) - t))


def _goals(buf: EpisodeBuffer, cfg: ConvertConfig, grid: np.ndarray, pose: np.ndarray,
           ) -> tuple[np.ndarray, str]:
    """World-frame goal per frame, and which source gave it (DESIGN.md: topic, command line, hindsight)."""
    n = len(grid)
    marker_goal = (buf.marker_start or {}).get("goal")
    goal_t, goal_v = buf.sorted_goals()
    has_topic = len(goal_t) > 0 or buf.inherited_goal is not None
    source = cfg.goal_source
    if source == "auto":
        if cfg.goal is not None:
            source = "fixed"
        elif has_topic:
            source = "topic"
        elif marker_goal is not None:
            source = "marker"
        else:
            source = "hindsight"
    if source == "fixed":
        if cfg.goal is None or len(cfg.goal) != 2:
            raise LspeError(f"goal_source 'fixed' needs --goal X,Y (got {cfg.goal})")
        return np.tile(np.asarray(cfg.goal, dtype=np.float64), (n, 1)), source
    if source == "topic":
        if len(goal_t):
            held, had = align.hold_last(goal_t, goal_v, grid)
            # Frames before the episode's first goal message take the one that came before it.
            first = np.asarray(buf.inherited_goal if buf.inherited_goal is not None else goal_v[0])
            held[~had] = first
            return held, source
        if buf.inherited_goal is not None:
            return np.tile(np.asarray(buf.inherited_goal, dtype=np.float64), (n, 1)), source
        raise LspeError(f"{buf.bag}: goal_source 'topic' but episode {buf.index_in_bag} has no goal message")
    if source == "marker":
        if marker_goal is None or len(marker_goal) != 2:
            raise LspeError(f"{buf.bag}: goal_source 'marker' but episode {buf.index_in_bag}'s "
                            f"start marker has no 'goal' [x, y]")
        return np.tile(np.asarray(marker_goal, dtype=np.float64), (n, 1)), source
    return np.tile(pose[-1, :2], (n, 1)), "hindsight"


# --- the dataset --------------------------------------------------------------------------


def dataset_features(image_size: int) -> dict[str, dict[str, Any]]:
    """LeRobot feature spec of a converted dataset (names and shapes from :mod:`features`)."""
    return {
        F.IMAGE: {"dtype": "video", "shape": (image_size, image_size, 3),
                  "names": ["height", "width", "channel"]},
        F.STATE: {"dtype": "float32", "shape": (2,), "names": F.STATE_NAMES},
        F.GOAL: {"dtype": "float32", "shape": (2,), "names": F.GOAL_NAMES},
        F.POSE: {"dtype": "float32", "shape": (3,), "names": F.POSE_NAMES},
        F.ACTION: {"dtype": "float32", "shape": (2,), "names": F.ACTION_NAMES},
        F.REWARD: {"dtype": "float32", "shape": (1,), "names": None},
        F.DONE: {"dtype": "bool", "shape": (1,), "names": None},
        F.SUCCESS: {"dtype": "bool", "shape": (1,), "names": None},
    }


def _write_episode(ds: Any, ep: EpisodeFrames, task: str) -> None:
    f32 = np.float32
    state, goal, pose, action = (ep.state.astype(f32), ep.goal_robot.astype(f32),
                                 ep.pose.astype(f32), ep.action.astype(f32))
    for i in range(len(ep)):
        ds.add_frame({
            F.IMAGE: ep.images[i],
            F.STATE: state[i], F.GOAL: goal[i], F.POSE: pose[i], F.ACTION: action[i],
            F.REWARD: ep.reward[i : i + 1], F.DONE: ep.done[i : i + 1],
            F.SUCCESS: ep.success[i : i + 1], "task": task,
        })
    ds.save_episode()


@contextlib.contextmanager
def _lerobot_writer_settings() -> Iterator[None]:
    """Quiet SVT-AV1 and the datasets progress bars; skip LeRobot's no-op per-row image embedding
    and the content hash of each episode's throwaway in-memory ``datasets.Dataset``.

    ``save_episode`` runs ``embed_images`` on every episode: a per-row
    ``datasets.map`` that embeds image files into parquet. A dataset whose
    images are all videos has nothing to embed, yet the map cost more per
    frame than decoding its JPEG (see ``bench/convert.py``), so it is skipped
    exactly when no column needs embedding, and runs unchanged otherwise.

    ``save_episode`` also looks up the task index of every frame through a
    pandas ``.loc`` on the tasks table (0.6 ms a frame, 15% of a conversion);
    the lookup is memoised for tasks already registered, whose index never
    changes (the table is append-only).

    The streaming encoder's per-frame image statistics take the exact uint8
    path of :mod:`lspe_offline.data.image_stats` (18x cheaper a frame; the same
    keys and values to within LeRobot's own histogram binning).
    """
    import datasets
    from datasets import arrow_dataset
    from datasets.fingerprint import generate_random_fingerprint
    from datasets.features.features import require_storage_embed
    from lerobot.datasets import dataset_writer

    from lerobot.datasets import compute_stats
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    from lspe_offline.data.image_stats import uint8_stats_class

    original = dataset_writer.embed_images
    original_fingerprint = arrow_dataset.generate_fingerprint
    original_task_index = LeRobotDatasetMetadata.get_task_index
    original_stats = compute_stats.RunningQuantileStats
    known: dict[tuple[int, str], int] = {}

    def get_task_index(meta: Any, task: str) -> int | None:
        key = (id(meta), task)
        if key not in known:
            index = original_task_index(meta, task)
            if index is None:
                return None  # not registered yet: never memoised
            known[key] = index
        return known[key]

    def embed_images(dataset: Any) -> Any:
        if not any(require_storage_embed(f) for f in dataset.features.values()):
            return dataset
        return original(dataset)

    os.environ.setdefault("SVT_LOG", "1")
    was_enabled = datasets.is_progress_bar_enabled()
    datasets.disable_progress_bars()
    dataset_writer.embed_images = embed_images
    # Each episode's rows become an in-memory datasets.Dataset only to be written to
    # parquet and dropped; hashing its whole table for a cache fingerprint is wasted.
    arrow_dataset.generate_fingerprint = lambda dataset: generate_random_fingerprint()
    LeRobotDatasetMetadata.get_task_index = get_task_index
    # The encoder thread imports the class from the module when it starts an episode.
    compute_stats.RunningQuantileStats = uint8_stats_class(original_stats)
    try:
        yield
    finally:
        dataset_writer.embed_images = original
        arrow_dataset.generate_fingerprint = original_fingerprint
        LeRobotDatasetMetadata.get_task_index = original_task_index
        compute_stats.RunningQuantileStats = original_stats
        if was_enabled:
            datasets.enable_progress_bars()


def _message_total(reader: BagReader, topics: list[str]) -> int | None:
    """Message count of the topics from the files' summaries (None for a file without one)."""
    from lspe_offline.bags.reader import read_summary

    total = 0
    for f in reader.files:
        summary = read_summary(f)
        if summary is None or summary.statistics is None:
            return None
        ids = [c.id for c in summary.channels.values() if c.topic in topics]
        total += sum(summary.statistics.channel_message_counts.get(i, 0) for i in ids)
    return total


class BagPlan(NamedTuple):
    """One input bag with its topics resolved: what a conversion (or one shard of it) reads."""

    path: Path
    roles: dict[str, str]
    split: str


def check_config(cfg: ConvertConfig) -> None:
    """Raise :class:`LspeError` naming the first field that cannot work."""
    if cfg.fps <= 0 or cfg.image_size <= 0:
        raise LspeError(f"fps and image_size must be positive (got {cfg.fps}, {cfg.image_size})")
    if cfg.image_fit not in IMAGE_FITS:
        raise LspeError(f"config field 'image_fit': one of {', '.join(IMAGE_FITS)}, got {cfg.image_fit!r}")
    if cfg.workers < 1:
        raise LspeError(f"workers must be >= 1 (got {cfg.workers})")


def plan_bags(sources: Sequence[Path], topic_map: TopicMap, cfg: ConvertConfig) -> list[BagPlan]:
    """Resolve every bag's topics before writing anything: a missing topic fails fast."""
    plans = []
    for path in sources:
        reader = BagReader(path)
        topics = reader.topics()
        try:
            roles = topic_map.resolve(topics, str(path))
        except LspeError as exc:
            raise LspeError(f"{exc}{reader.cut_note()}") from None
        split = cfg.split
        if split == "auto":
            split = "marker" if "episode" in roles else "gap"
        plans.append(BagPlan(path, roles, split))
    return plans


def convert(bags: Sequence[str | Path] | str | Path, out: str | Path | None = None,
            cfg: ConvertConfig | None = None) -> ConvertReport:
    """Convert bags into one LeRobot v3 dataset at ``out``; returns what was made and lost.

    With ``cfg.workers`` > 1 or a cluster ``cfg.executor``, shards of the bags
    are converted by datatrove and merged (:mod:`lspe_offline.data.shards`).
    """
    cfg = cfg or ConvertConfig()
    out = Path(out if out is not None else (cfg.out or ""))
    if not str(out) or out == Path("."):
        raise LspeError("convert needs an output folder (--out DIR)")
    cfg = dataclasses.replace(cfg, out=out)
    prepare_output(out, OUTPUT, overwrite=cfg.overwrite)
    check_config(cfg)
    sources = expand_inputs(bags if not isinstance(bags, (str, Path)) else [bags])
    topic_map = TopicMap.load(cfg.topic_map)
    plans = plan_bags(sources, topic_map, cfg)
    if cfg.workers > 1 or cfg.executor != "local":
        from lspe_offline.data.shards import convert_in_shards

        return convert_in_shards(plans, out, cfg, topic_map.robot_type)

    started = time.perf_counter()
    with atomic_path(out) as tmp:  # prepare_output allowed it
        report, decoder = write_dataset(plans, tmp, cfg, topic_map.robot_type)
        if report.episodes == 0:
            raise no_episode_error(plans, cfg, decoder.undecodable)
        report.out = str(out)
        report.seconds = time.perf_counter() - started
        save_report(tmp, cfg, report)
    log.debug("%s", report.format())  # debug: the command line prints the report itself
    return report


def write_dataset(plans: Sequence[BagPlan], root: Path, cfg: ConvertConfig, robot_type: str | None,
                  ) -> tuple[ConvertReport, ImageDecoder]:
    """Convert ``plans``' bags, in order, into a new LeRobot dataset at ``root`` (which must not exist).

    Returns the report (``out`` and ``seconds`` left to the caller) and the
    image decoder, which counted the camera images that would not decode. A
    dataset of no episode is left for the caller to refuse.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    report = ConvertReport(out=str(root), sources=[bag_fingerprint(plan.path) for plan in plans])
    decoder = ImageDecoder(cfg.image_size, cfg.fast_jpeg, cfg.image_fit)
    errors_ms: list[np.ndarray] = []
    pool = ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1)),
                              thread_name_prefix="lspe-jpeg")
    with pool, _lerobot_writer_settings():
        ds = LeRobotDataset.create(
            repo_id=cfg.repo_id, fps=cfg.fps, features=dataset_features(cfg.image_size),
            root=root, robot_type=robot_type, use_videos=True,
            video_backend="pyav", streaming_encoding=True,
            # LeRobot drops a frame whose put waits 0.1 s on a full queue: on a busy machine
            # the encoder may lag, so the queue holds a whole episode (already in memory).
            encoder_queue_maxsize=1 << 20,
        )
        try:
            for path, roles, split in plans:
                _convert_bag(ds, path, roles, split, cfg, decoder, report, errors_ms, pool)
        except BaseException:
            if ds.has_pending_frames():
                ds.clear_episode_buffer()
            raise
        finally:
            ds.finalize()
    if errors_ms:
        all_err = np.concatenate(errors_ms)
        report.mean_align_error_ms = float(all_err.mean())
    report.images = image_summary(cfg, decoder.camera_sizes)
    return report, decoder


def no_episode_error(plans: Sequence[BagPlan], cfg: ConvertConfig, undecodable: int) -> LspeError:
    """The error of a conversion that aligned no episode long enough, with what may explain it."""
    cameras = ", ".join(sorted({plan.roles["camera"] for plan in plans}))
    why = f"; {undecodable} camera images on {cameras} would not decode" if undecodable else ""
    cut = "".join(BagReader(plan.path).cut_note() for plan in plans)
    return LspeError(f"{', '.join(str(plan.path) for plan in plans)}: no episode with at least "
                     f"{cfg.min_episode_frames} aligned frames{why}{cut}")


def save_report(root: Path, cfg: ConvertConfig, report: ConvertReport) -> None:
    """The resolved config and the conversion report, in the dataset's ``meta/``."""
    save_config(cfg, root / Path(CONFIG_FILE).parent, Path(CONFIG_FILE).name)
    write_json(root / REPORT_FILE, {"config": to_dict(cfg), **report.to_dict()})


def _duration(ns: int) -> str:
    seconds = ns / NS
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds:.1f} s"


def _ahead(items: Iterator[Any], depth: int = 1) -> Iterator[Any]:
    """``items`` produced in a background thread, at most ``depth`` ahead of the consumer (convert
    uses 2: a second episode of slack absorbs the producer's stalls).

    Converting one episode (reading and decoding the bag, aligning, JPEG
    decoding) then overlaps with writing the one before (LeRobot's encoder
    thread and ``save_episode``), which mostly runs outside the GIL. Memory
    stays bounded by a few episodes, whatever the bag's length. An exception
    in the producer is raised here, in the consumer, in order.
    """
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    end = object()

    def put(item: Any) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put((None, item)):
                    return
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            put((exc, None))
            return
        put((None, end))

    thread = threading.Thread(target=produce, name="lspe-convert-read", daemon=True)
    thread.start()
    try:
        while True:
            exc, item = q.get()
            if exc is not None:
                raise exc
            if item is end:
                return
            yield item
    finally:
        stop.set()
        thread.join()


def _convert_bag(ds: Any, path: Path, roles: dict[str, str], split: str, cfg: ConvertConfig,
                 decoder: ImageDecoder, report: ConvertReport, errors_ms: list[np.ndarray],
                 pool: Executor | None = None) -> None:
    reader = BagReader(path)
    topics = sorted(set(roles.values()))
    stats = SplitStats()
    warnings: list[str] = []
    nonfinite = 0
    undecodable = decoder.undecodable
    decoder.start_bag()
    sizes_before, decoder.camera_sizes = decoder.camera_sizes, set()  # this bag's sizes, merged below
    # Camera and odometry are read with their header alone decoded; the rest on demand.
    lazy = [roles[r] for r in ("camera", "odometry") if r in roles]
    bar = tqdm(reader.messages(topics, lazy=lazy), total=_message_total(reader, topics), unit="msg",
               desc=f"convert {path.name}", disable=None if cfg.progress else True,
               mininterval=0.5, leave=False)
    try:
        def aligned() -> Iterator[tuple[EpisodeBuffer, EpisodeFrames | None]]:
            for buf in split_episodes(bar, roles, path, split, cfg.gap_s, cfg.duration_s, stats):
                clock_set_back = max(buf.stamp_backstep_ns.values(), default=0) > CLOCK_STEP_NS
                yield buf, None if clock_set_back else align_episode(buf, cfg, decoder, roles["camera"], pool)

        for buf, ep in _ahead(aligned(), depth=2):
            back = {roles[r]: ns for r, ns in buf.stamp_backstep_ns.items() if ns > CLOCK_STEP_NS}
            if back:
                warnings.append(f"{path}: episode {buf.index_in_bag}: header stamps step back "
                                + ", ".join(f"{ns / NS:.2f} s on {t}" for t, ns in sorted(back.items()))
                                + " (a clock set back?); the episode is skipped")
            if ep is not None:
                nonfinite += ep.nonfinite_samples
                if ep.longest_silence_ns > cfg.gap_s * NS:
                    silence = _duration(ep.longest_silence_ns)
                    warnings.append(f"{path}: episode {buf.index_in_bag}: no camera image for {silence} "
                                    f"(a camera dropout, or a clock jump); its frames there are dropped")
            if ep is None or len(ep) < cfg.min_episode_frames:
                report.episodes_skipped += 1
                if ep is not None:
                    report.frames_dropped += ep.frames_dropped + len(ep)
                    report.corrupt_images += ep.corrupt_images
                continue
            task = str((buf.marker_start or {}).get("task") or cfg.task)
            _write_episode(ds, ep, task)
            err_ms = ep.align_error_ns / 1e6
            errors_ms.append(err_ms)
            summary = EpisodeSummary(
                episode_index=report.episodes, bag=str(path), index_in_bag=buf.index_in_bag,
                length=len(ep), task=task, goal_source=ep.goal_source,
                success=bool(ep.success.any()), frames_dropped=ep.frames_dropped,
                corrupt_images=ep.corrupt_images, worst_align_error_ms=float(err_ms.max()),
                marker={**(buf.marker_start or {}), **{f"end_{k}": v for k, v in
                                                       (buf.marker_end or {}).items()}} or None,
            )
            report.episode_summaries.append(summary)
            report.episode_lengths.append(len(ep))
            report.episodes += 1
            report.frames += len(ep)
            report.frames_dropped += ep.frames_dropped
            report.corrupt_images += ep.corrupt_images
            report.truncated_at_goal += int(ep.truncated_at_goal)
            report.worst_align_error_ms = max(report.worst_align_error_ms, summary.worst_align_error_ms)
            report.worst_odometry_error_ms = max(report.worst_odometry_error_ms,
                                                 float(ep.odom_error_ns.max() / 1e6))
    finally:
        bar.close()
        bag_sizes, decoder.camera_sizes = decoder.camera_sizes, sizes_before | decoder.camera_sizes
    heights, widths = [h for h, _ in bag_sizes], [w for _, w in bag_sizes]
    # Sizes of JPEGs decoded at a reduced DCT scale are known to within the scale (8 px).
    if bag_sizes and (max(heights) - min(heights) > 8 or max(widths) - min(widths) > 8):
        seen = ", ".join(f"{w}x{h}" for h, w in sorted(bag_sizes))
        warnings.append(f"{path}: camera frame size changes within the bag ({seen}); every frame was "
                        f"fitted to {cfg.image_size}x{cfg.image_size} by {cfg.image_fit}")
    if decoder.undecodable > undecodable:
        warnings.append(f"{path}: {decoder.undecodable - undecodable} camera images on {roles['camera']} "
                        f"would not decode; their frames took the next image in tolerance, or were dropped")
    if nonfinite:
        warnings.append(f"{path}: dropped {nonfinite} NaN or infinite samples of {roles['odometry']} and "
                        f"{roles['command']} (and the frames with no finite sample near them)")
    if stats.empty_episodes:
        report.episodes_skipped += stats.empty_episodes
        warnings.append(f"{path}: {stats.empty_episodes} episode(s) with no messages between their "
                        f"markers skipped")
    warnings.extend(reader.report.corrupt_chunks)
    for warning in warnings:
        log.warning("%s", warning)
    report.warnings.extend(warnings)
    report.messages_read += reader.report.messages
    report.messages_outside_episodes += stats.outside_episodes
    report.bytes_total += reader.report.bytes_total
    report.bytes_unread += reader.report.bytes_unread
    report.messages_salvaged += reader.report.messages_salvaged
    if reader.report.truncated:
        lost = reader.report.bytes_unread
        pct = 100.0 * lost / max(1, reader.report.bytes_total)
        msg = (f"{path}: truncated; converted what its complete chunks hold and "
               f"{reader.report.messages_salvaged} messages recovered from the cut chunk; "
               f"{lost} bytes ({pct:.1f}%) from the cut on could not be read whole")
        log.warning("%s", msg)
        report.warnings.append(msg)
        report.truncated_files.extend(str(p) for p in reader.report.truncated)
    if report.corrupt_images:
        log.debug("%s: %d corrupt images skipped so far", path, report.corrupt_images)
    if stats.unmatched_markers:
        report.warnings.append(f"{path}: {stats.unmatched_markers} episode start/end marker(s) unmatched")
