"""Recording Go2-style ROS 2 bags from the simulator: ``simulate(SimConfig) -> SimResult``.

A bag holds several runs, each a stretch of driving by an
:class:`~lspe_offline.sim.behaviour.Operator`, separated by ``gap_seconds`` of
silence. Topics and types are those of go2_ros2_sdk:

- ``/camera/image_raw/compressed`` sensor_msgs/msg/CompressedImage (JPEG, ``camera_hz``), or
  ``/camera/image_raw`` sensor_msgs/msg/Image (bgr8) with ``raw_image``;
- ``/odom`` nav_msgs/msg/Odometry (``odom_hz``): pose in the ``odom`` frame and the body twist, as
  the robot's odometry reports them (:mod:`lspe_offline.sim.odometry`: ``odometry="exact"``, the
  layout's world frame; ``"go2"``, integrated from the achieved motion with drift, restarting at
  (0, 0, 0) on every run with ``odometry_origin="run"``);
- ``/lspe/truth/odom`` nav_msgs/msg/Odometry (``cmd_hz``): the simulator's ground truth in the world
  frame, beside ``/odom`` for measurement only (a map's ATE, the privileged diagnostics); the topic
  map names it ``truth``, and nothing reads it as odometry;
- ``/cmd_vel`` geometry_msgs/msg/Twist (``cmd_hz``, also the control rate);
- ``/goal_pose`` geometry_msgs/msg/PoseStamped, once at the start of each run, in the ``odom`` frame
  (where the odometry places the goal at the run's start);
- ``/lspe/episode`` std_msgs/msg/String, JSON ``{"event": "start", ...}`` and ``{"event": "end", ...}``.

Header stamps are the true sample times (camera frames with a little timer
jitter); each message's log time is its stamp plus a per-topic transport
latency (a base plus exponential jitter, kept monotonic per topic, as a
subscriber's queue would), and ``drop_prob`` of the camera frames never arrive.
Messages are written in log-time order through a small reorder buffer. The
camera is rendered only at camera times, at the pose interpolated inside the
control step.

**Where runs start.** With ``starts="layout"`` (the default) every run is set
down within 0.3 m of its layout's start pose, facing any way, and drives
toward (or wanders away from) the layout's one goal; wandering runs keep out
of the goal room. With ``starts="anywhere"`` each run is set down where an
operator would put the robot in a building they know: a uniformly random
room, a uniform point at least ``inset`` from its walls, any heading; and it
gets a goal of its own, a uniform point of another room. Goal runs drive to it
as before; wandering runs may then visit every room, the goal's included.
This is the paper's real-robot setting, where one building is recorded and
then evaluated on new start/goal pairs
(:func:`lspe_offline.evaluation.pairs.target_pairs`, seeded apart from the
recorder's generators). A run's start and goal are in its episode-start
marker (in the odometry frame, and in the world frame under ``truth``) and its ``/goal_pose`` in
both modes.

The resolved config is written beside the bag: ``<out>.config.yaml`` next to
a file bag, ``config.yaml`` inside a directory bag. Nothing is left behind if
recording fails (:class:`~lspe_offline.bags.writer.BagWriter` writes to a
temporary and moves it into place on success).
"""

from __future__ import annotations

import contextlib
import heapq
import json
import logging
import math
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from lspe_offline.bags import topics
from lspe_offline.bags.messages import header, yaw_quaternion
from lspe_offline.bags.writer import BagWriter
from lspe_offline.config import save_config
from lspe_offline.errors import LspeError
from lspe_offline.patches import patch_applies, replaced
from lspe_offline.progress import ProgressBar
from lspe_offline.sim.appearance import Camera, check_appearance, recording_day, step_aside
from lspe_offline.sim.behaviour import Operator
from lspe_offline.sim.layout import Layout, check_level, generate_layout
from lspe_offline.sim.odometry import Odometer, OdometryConfig, check_odometry

log = logging.getLogger(__name__)

BASE_TIME_NS = 1_717_200_000 * 1_000_000_000
"""Wall-clock time of the first run (2024-06-01 UTC), so stamps look like a real recording's."""

#: Per topic: (base latency ms, share of ``jitter_ms`` as the mean of the exponential part).
LATENCY = {
    topics.CAMERA_COMPRESSED: (12.0, 1.0),
    topics.CAMERA_RAW: (15.0, 1.5),
    topics.ODOM: (1.5, 0.25),
    topics.TRUTH: (5.0, 0.0),  # after the run's start marker, so its first pose is the run's
    topics.CMD_VEL: (0.8, 0.15),
    topics.GOAL: (0.8, 0.1),
    topics.EPISODE: (0.5, 0.1),
}
TASK = "navigate to the goal"
ODOMETRY_TAG = 0x0D0
"""SeedSequence tag of the odometry's drift draws (one stream for the whole bag: a session's frame
carries on across runs)."""
APPEARANCE_TAG = 0xDA7
"""SeedSequence tag of a run's day with ``appearance="varied"`` (its own stream, so the motion, the
timestamps and the drops stay those of a fixed recording)."""
PLACEMENT_TAG = 0x57A27
"""SeedSequence tag of a run's start and goal draws with ``starts="anywhere"`` (the evaluation pairs
use another, :data:`lspe_offline.evaluation.pairs.PAIRS_TAG`)."""


@dataclass
class RecordingConfig:
    """How much a simulated recording holds: its runs, the layouts they cycle through, how long they last
    and how many drive to the goal."""

    runs: int = 20
    """Number of runs (episodes) to record."""
    layouts: int = 4
    """Distinct layouts the runs cycle through (their seeds derive from seed)."""
    max_run_seconds: float = 90.0
    """Longest run; a run also ends on reaching the goal."""
    success_share: float = 0.5
    """Share of runs that drive to the goal (the others wander)."""


@dataclass
class SimConfig(RecordingConfig, OdometryConfig):
    """What ``lspe-offline simulate`` records."""

    level: Literal["easy", "medium", "hard"] = "easy"
    """Layout difficulty: easy (4 rooms), medium (6), hard (9+, narrow doors, distractors)."""
    seed: int = 0
    """Seed of every random choice (layouts, behaviour, jitter, drops)."""
    out: Path = Path("go2_runs.mcap")
    """Output bag: a path ending in .mcap is one file; any other path a ROS 2 bag directory."""
    image_width: int = 64
    """Camera image width in pixels (up to 640)."""
    image_height: int = 64
    """Camera image height in pixels (up to 480)."""
    camera_hz: float = 15.0
    """Camera frame rate."""
    odom_hz: float = 50.0
    """Odometry rate."""
    cmd_hz: float = 10.0
    """Velocity command rate, which is also the control rate."""
    raw_image: bool = False
    """Write raw sensor_msgs/Image (bgr8) on /camera/image_raw instead of JPEGs."""
    drop_prob: float = 0.02
    """Probability that a camera frame is dropped."""
    jitter_ms: float = 4.0
    """Scale of the transport-latency jitter added to log times (ms)."""
    jpeg_quality: int = 90
    """JPEG quality of compressed frames (1-100)."""
    success_radius: float = 0.5
    """Distance to the goal (m) that counts as reaching it."""
    gap_seconds: float = 5.0
    """Silence between runs, so that splitting by time gap also finds the episodes."""
    appearance: Literal["fixed", "varied"] = "fixed"
    """fixed: every run under MiniWorld's default light, each box where the layout puts it, nobody
    about; varied: each run a day of its own (light within MiniWorld's randomisation range, boxes
    slid along their walls, people walking by, camera gain noise and blur;
    :mod:`lspe_offline.sim.appearance`), with the same poses, commands and timestamps as fixed."""
    starts: Literal["layout", "anywhere"] = "layout"
    """Where runs start: "layout" near each layout's start pose, all driving for its one goal;
    "anywhere" in a random room at a random point and heading, each run with its own goal in
    another room (one building recorded all over, as for the target-domain evaluation)."""


@dataclass
class RunTruth:
    """What really happened in one run, at the control steps: for round-trip tests and evaluation."""

    episode: int
    layout_seed: int
    level: str
    goal: tuple[float, float]
    success: bool
    t_ns: np.ndarray
    """(N,) int64 stamp of each control step."""
    pose: np.ndarray
    """(N, 3) float (x, y, yaw) at each control step, before its command acts."""
    cmd: np.ndarray
    """(N, 2) float (vx, wz) commanded at each step (zero on the step that reaches the goal)."""
    collisions: int = 0
    camera_frames: int = 0
    end: np.ndarray | None = None
    """(3,) the true pose after the last step (where the next run of a robot left in place starts)."""
    stopped: str | None = None
    """Why a driver ended the run early (its end marker's ``stopped``); None when it ran its course."""


@dataclass
class SimResult:
    """A finished recording: where it is, the ground truth of every run, and where the time went."""

    path: Path
    runs: list[RunTruth]
    config: SimConfig
    config_path: Path
    seconds: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)
    """Wall seconds spent building worlds (setup), rendering, encoding images, writing messages
    (CDR + MCAP), and the rest (simulating: kinematics, behaviour, message assembly)."""

    @property
    def steps(self) -> int:
        return sum(len(r.t_ns) for r in self.runs)

    @property
    def successes(self) -> int:
        return sum(r.success for r in self.runs)


def check_config(cfg: SimConfig) -> None:
    """Raise :class:`LspeError` naming the first field that cannot work."""
    check_level(cfg.level)
    check_odometry(cfg, "sim config")
    check_appearance(cfg.appearance, "sim config field 'appearance'")
    checks = [
        ("runs", cfg.runs >= 1, "must be at least 1"),
        ("image_width", 16 <= cfg.image_width <= 640, "must be in 16..640"),
        ("image_height", 16 <= cfg.image_height <= 480, "must be in 16..480"),
        ("camera_hz", 0 < cfg.camera_hz <= 120, "must be in (0, 120]"),
        ("odom_hz", 0 < cfg.odom_hz <= 1000, "must be in (0, 1000]"),
        ("cmd_hz", 0 < cfg.cmd_hz <= 100, "must be in (0, 100]"),
        ("success_share", 0.0 <= cfg.success_share <= 1.0, "must be in [0, 1]"),
        ("max_run_seconds", cfg.max_run_seconds >= 1.0, "must be at least 1 s"),
        ("drop_prob", 0.0 <= cfg.drop_prob < 1.0, "must be in [0, 1)"),
        ("jitter_ms", 0.0 <= cfg.jitter_ms <= 100.0, "must be in [0, 100]"),
        ("layouts", cfg.layouts >= 1, "must be at least 1"),
        ("jpeg_quality", 1 <= cfg.jpeg_quality <= 100, "must be in 1..100"),
        ("success_radius", cfg.success_radius > 0, "must be positive"),
        ("gap_seconds", cfg.gap_seconds >= 0, "must not be negative"),
        ("starts", cfg.starts in ("layout", "anywhere"), "must be layout or anywhere"),
    ]
    for name, ok, why in checks:
        if not ok:
            raise LspeError(f"sim config field '{name}': {why}, got {getattr(cfg, name)!r}")


def layout_seeds(cfg: SimConfig) -> list[int]:
    """The layout seeds runs cycle through, derived from ``cfg.seed``."""
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x1A70]))
    return [int(s) for s in rng.integers(0, 2**31 - 1, size=cfg.layouts)]


def config_path_for(out: Path) -> Path:
    """Where the resolved config goes: ``<out>.config.yaml`` beside a file, ``config.yaml`` in a directory."""
    return out / "config.yaml" if out.suffix != ".mcap" else out.with_name(out.name + ".config.yaml")


class _Timer:
    def __init__(self) -> None:
        self.totals = {"setup": 0.0, "render": 0.0, "encode": 0.0, "write": 0.0}

    def add(self, key: str, since: float) -> float:
        now = time.perf_counter()
        self.totals[key] += now - since
        return now


class _Outbox:
    """Messages waiting to be written, popped in log-time order once no earlier one can come."""

    def __init__(self, writer: BagWriter, timer: _Timer):
        self.writer = writer
        self.timer = timer
        self._heap: list[tuple[int, int, str, str, dict]] = []
        self._n = 0

    def put(self, log_ns: int, topic: str, msgtype: str, msg: dict) -> None:
        heapq.heappush(self._heap, (log_ns, self._n, topic, msgtype, msg))
        self._n += 1

    def flush(self, before_ns: int | None = None) -> None:
        t = time.perf_counter()
        while self._heap and (before_ns is None or self._heap[0][0] < before_ns):
            log_ns, _, topic, msgtype, msg = heapq.heappop(self._heap)
            self.writer.write(topic, msgtype, msg, log_ns)
        self.timer.add("write", t)


class _Latency:
    """Per-topic log time = stamp + base + exponential jitter, never earlier than the topic's last."""

    def __init__(self, rng: np.random.Generator, jitter_ms: float):
        self.rng = rng
        self.jitter_ms = jitter_ms
        self._last: dict[str, int] = {}

    def log_time(self, topic: str, stamp_ns: int) -> int:
        base, share = LATENCY[topic]
        extra = self.rng.exponential(self.jitter_ms * share) if self.jitter_ms > 0 and share > 0 else 0.0
        t = stamp_ns + round((base + extra) * 1e6)
        t = max(t, self._last.get(topic, -1) + 1000)
        self._last[topic] = t
        return t


@contextlib.contextmanager
def bulk_float64_arrays() -> Iterator[None]:
    """While recording, encode CDR float64 arrays in one ``struct.pack`` instead of value by value.

    mcap-ros2-support coerces and packs each array element with its own calls;
    an Odometry's two 36-value covariances are then most of its encoding time,
    and odometry is 5 of the 7.5 messages of a control step. The bytes are the
    same (``tests/sim/test_sim.py`` compares them); the originals are restored after. Guarded by
    :func:`~lspe_offline.patches.patch_applies` (``mcap-ros2-float64``).
    """
    from mcap_ros2 import _dynamic

    if not patch_applies("mcap-ros2-float64", (_dynamic, "_coerce_values"), (_dynamic, "ARRAY_WRITERS"),
                         (getattr(_dynamic, "ARRAY_WRITERS", {}), "float64"),
                         *((getattr(_dynamic, "CdrWriter", None), a)
                           for a in ("_align", "output", "little_endian", "offset"))):
        yield
        return
    coerce = _dynamic._coerce_values

    def write_float64_array(writer, values) -> None:
        n = len(values)
        if n:
            writer._align(8)  # CDR aligns each float64; consecutive ones stay aligned
            writer.output.write(struct.pack(f"{'<' if writer.little_endian else '>'}{n}d", *values))
            writer.offset += 8 * n

    def coerce_values(values, type_name, default_value):
        if type_name == "float64" and None not in values:
            return values
        return coerce(values, type_name, default_value)

    with (replaced(_dynamic.ARRAY_WRITERS, "float64", write_float64_array),
          replaced(_dynamic, "_coerce_values", coerce_values)):
        yield


def _odometry(t_ns: int, pose: np.ndarray, twist: tuple[float, float], frame: str = "odom") -> dict:
    zero36 = [0.0] * 36
    return {
        "header": header(t_ns, frame),
        "child_frame_id": "base_link",
        "pose": {"pose": {"position": {"x": float(pose[0]), "y": float(pose[1]), "z": 0.0},
                          "orientation": yaw_quaternion(float(pose[2]))},
                 "covariance": zero36},
        "twist": {"twist": {"linear": {"x": twist[0], "y": 0.0, "z": 0.0},
                            "angular": {"x": 0.0, "y": 0.0, "z": twist[1]}},
                  "covariance": zero36},
    }


def _twist(cmd: np.ndarray) -> dict:
    return {"linear": {"x": float(cmd[0]), "y": 0.0, "z": 0.0},
            "angular": {"x": 0.0, "y": 0.0, "z": float(cmd[1])}}


def place_run(layout: Layout, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Start pose (x, y, yaw) and goal (x, y) of a ``starts="anywhere"`` run.

    The start is a uniform point (at least ``layout.inset`` from the walls) of a
    uniformly chosen room, with a uniform heading; the goal a uniform point of
    a uniformly chosen *other* room (the start's own in a one-room layout).
    """
    start_room = int(rng.integers(len(layout.rooms)))
    sx, sy = layout.random_point(rng, start_room)
    yaw = float(rng.uniform(-math.pi, math.pi))
    others = [r.index for r in layout.rooms if r.index != start_room] or [start_room]
    goal_room = others[int(rng.integers(len(others)))]
    return np.array([sx, sy, yaw]), np.array(layout.random_point(rng, goal_room))


def simulate(cfg: SimConfig, progress: bool = True) -> SimResult:
    """Record ``cfg.runs`` runs into the bag at ``cfg.out`` and return their ground truth."""
    check_config(cfg)
    from lspe_offline.sim.world import LayoutWorld  # opens a GL context

    out = Path(cfg.out)
    seeds = layout_seeds(cfg)
    layouts: dict[int, Layout] = {}
    timer = _Timer()
    started = time.perf_counter()
    goal_runs = set(np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x5C5]))
                    .permutation(cfg.runs)[: round(cfg.success_share * cfg.runs)].tolist())
    world = None
    odometer = Odometer(cfg, np.random.default_rng(np.random.SeedSequence([cfg.seed, ODOMETRY_TAG])))
    truths: list[RunTruth] = []
    clock = BASE_TIME_NS
    log.info("recording %d %s runs to %s", cfg.runs, cfg.level, out)

    with bulk_float64_arrays(), BagWriter(out) as writer:
        outbox = _Outbox(writer, timer)
        bar = ProgressBar(range(cfg.runs), desc="simulate", unit="run", disable=not progress)
        for episode in bar:
            ts = time.perf_counter()
            lseed = seeds[episode % len(seeds)]
            layout = layouts.get(lseed) or layouts.setdefault(lseed, generate_layout(cfg.level, lseed))
            if world is None:
                world = LayoutWorld(layout, cfg.image_width, cfg.image_height)
            elif world.layout is not layout:
                world.load(layout)
            timer.add("setup", ts)
            truth, t_end = record_run(cfg, episode, lseed, world, outbox, timer, clock,
                                      to_goal=episode in goal_runs, odometer=odometer)
            truths.append(truth)
            bar.set_postfix(steps=sum(len(r.t_ns) for r in truths), reached=sum(r.success for r in truths))
            clock = t_end + int(cfg.gap_seconds * 1e9)
        bar.close()
    if world is not None:
        world.close()

    cfg_path = config_path_for(out)
    save_config(cfg, cfg_path.parent, cfg_path.name)
    seconds = time.perf_counter() - started
    timings = dict(timer.totals)
    timings["simulate"] = max(0.0, seconds - sum(timings.values()))
    result = SimResult(out, truths, cfg, cfg_path, seconds, timings)
    # debug: the command line prints this summary itself, with more in it.
    log.debug("wrote %s: %d runs, %d reached the goal, %d control steps in %.1f s",
              out, len(truths), result.successes, result.steps, seconds)
    return result


def run_start(cfg: SimConfig, layout: Layout, episode: int, rng: np.random.Generator
              ) -> tuple[np.ndarray, np.ndarray]:
    """(start pose (x, y, yaw), goal (x, y)) of run ``episode``."""
    if cfg.starts == "anywhere":
        return place_run(layout, np.random.default_rng(np.random.SeedSequence([cfg.seed, episode,
                                                                               PLACEMENT_TAG])))
    # The robot is set down near the layout's start, facing any way.
    pose = np.array([layout.start[0] + rng.uniform(-0.3, 0.3), layout.start[1] + rng.uniform(-0.3, 0.3),
                     rng.uniform(-math.pi, math.pi)])
    return pose, np.array(layout.goal)


class StopRun(Exception):
    """Raised by a seeing driver's ``command`` to end its run now (Ctrl-C, a collision budget spent):
    the run is closed cleanly, its last step a stop, and ``reason`` goes into its end marker."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def record_run(cfg: SimConfig, episode: int, lseed: int, world, outbox: _Outbox, timer: _Timer, t0: int,
               to_goal: bool, odometer: Odometer | None = None, driver=None,
               placed: tuple[np.ndarray, np.ndarray] | None = None,
               marker: dict | None = None) -> tuple[RunTruth, int]:
    """Drive run ``episode`` in ``world`` from bag time ``t0``, posting its markers, goal, commands,
    odometry, ground truth and camera frames; (its ground truth, the bag time it ended). ``odometer``
    carries a session's odometry frame from run to run (a new one per run when None).

    Without ``driver`` an :class:`Operator` drives (it knows the building: it is given the true pose)
    and the motion is simulated before the messages. A ``driver`` is the robot itself: before each
    command it is shown what the robot has then, ``driver.see(frame, odom_pose, twist)`` (the last
    camera frame that arrived, the last odometry pose and body velocity), and is asked
    ``driver.command(odom_pose, bumped)``; it may raise :class:`StopRun` to end the run. ``placed``
    (start pose, goal) in the world frame replaces the recorder's own draw, and ``marker`` adds its
    keys to the run's start marker. A driver needs the fixed appearance (a varied day is drawn around
    the whole path, known only afterwards).
    """
    dt_ns = round(1e9 / cfg.cmd_hz)
    dt = dt_ns / 1e9
    odom_ns = round(1e9 / cfg.odom_hz)
    cam_ns = round(1e9 / cfg.camera_hz)
    cam_topic = topics.CAMERA_RAW if cfg.raw_image else topics.CAMERA_COMPRESSED
    cam_type = "sensor_msgs/msg/Image" if cfg.raw_image else "sensor_msgs/msg/CompressedImage"
    layout = world.layout
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, episode, 0xB1]))
    noise_rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, episode, 0x7E]))
    latency = _Latency(noise_rng, cfg.jitter_ms)
    pose, goal = run_start(cfg, layout, episode, rng) if placed is None else (
        np.asarray(placed[0], dtype=np.float64), np.asarray(placed[1], dtype=np.float64))
    if odometer is None:
        odometer = Odometer(cfg, np.random.default_rng(np.random.SeedSequence([cfg.seed, ODOMETRY_TAG,
                                                                               episode])))
    odom_pose = odometer.start_run(pose)
    odom_goal = odometer.to_odom(goal)
    if driver is not None and cfg.appearance != "fixed":
        raise LspeError("a driver that sees records with appearance 'fixed' only")
    steps = max(1, int(cfg.max_run_seconds * cfg.cmd_hz))
    moves = []
    collided = success = False
    stopped = None
    if driver is None:
        operator = Operator(layout, goal, rng, to_goal=to_goal, dt=dt, avoid_goal_room=cfg.starts == "layout")
        # The motion first, in the building as its layout has it: a day's look never changes it.
        for _k in range(steps):
            success = math.hypot(pose[0] - goal[0], pose[1] - goal[1]) < cfg.success_radius
            cmd = np.zeros(2) if success else operator.command(pose, collided)
            move = world.drive(pose, cmd, dt)
            collided = move.collided
            moves.append(move)
            pose = move.end
            if success:
                break
    day = camera = None
    if cfg.appearance == "varied":
        path = np.array([m.start for m in moves] + [moves[-1].end])
        day = recording_day(layout, np.random.default_rng(np.random.SeedSequence(
            [cfg.seed, episode, APPEARANCE_TAG])), path, goal, seed=_day_seed(cfg.seed, episode),
            seconds=len(moves) * dt)
        world.set_day(day)
        camera = Camera(day)
    start_pose = moves[0].start if moves else pose
    start_msg = {"event": "start", "episode": episode, "level": cfg.level, "layout_seed": lseed,
                 "goal": [float(odom_goal[0]), float(odom_goal[1])], "task": TASK,
                 "start": [float(v) for v in odom_pose],
                 "truth": {"start": [float(v) for v in start_pose], "goal": [float(goal[0]), float(goal[1])]}}
    if day is not None:
        start_msg["day"] = day.describe(layout)
    start_msg.update(marker or {})
    outbox.put(latency.log_time(topics.EPISODE, t0), topics.EPISODE, "std_msgs/msg/String",
               {"data": json.dumps(start_msg)})
    outbox.put(latency.log_time(topics.GOAL, t0), topics.GOAL, "geometry_msgs/msg/PoseStamped",
               {"header": header(t0, "odom"),
                "pose": {"position": {"x": float(odom_goal[0]), "y": float(odom_goal[1]), "z": 0.0},
                         "orientation": yaw_quaternion(0.0)}})
    state = {"odom_at": t0, "next_odom": t0, "next_cam": t0 + int(noise_rng.integers(0, cam_ns)),
             "frames": 0, "frame": None, "odom": odom_pose, "twist": (0.0, 0.0)}
    t_list, pose_list, cmd_list = [], [], []

    def post(k: int, move) -> None:
        """Post step ``k``'s command, ground truth, odometry and camera frames (rendered here)."""
        t_k = t0 + k * dt_ns
        outbox.flush(before_ns=t_k)
        pose = move.start
        t_list.append(t_k)
        pose_list.append(pose.copy())
        cmd_list.append(move.cmd.copy())
        outbox.put(latency.log_time(topics.CMD_VEL, t_k), topics.CMD_VEL, "geometry_msgs/msg/Twist",
                   _twist(move.cmd))
        twist = move.body_twist()
        t_next = t_k + dt_ns
        outbox.put(latency.log_time(topics.TRUTH, t_k), topics.TRUTH, "nav_msgs/msg/Odometry",
                   _odometry(t_k, pose, twist, frame="world"))
        while state["next_odom"] < t_next:
            next_odom = state["next_odom"]
            p = move.pose_at((next_odom - t_k) / 1e9)
            if odometer.drifts or odometer.origin == "run":
                p = odometer.step(p, (next_odom - state["odom_at"]) / 1e9)
                state["odom_at"] = next_odom
                if odometer.drifts:
                    twist = odometer.twist()
            outbox.put(latency.log_time(topics.ODOM, next_odom), topics.ODOM,
                       "nav_msgs/msg/Odometry", _odometry(next_odom, p, twist))
            state["odom"], state["twist"] = p, twist
            state["next_odom"] = next_odom + odom_ns
        while state["next_cam"] < t_next:
            # The camera's own clock wanders a little around its nominal period.
            stamp = state["next_cam"]
            state["next_cam"] = stamp + cam_ns + int(noise_rng.normal(0.0, 0.3e6))
            if noise_rng.random() < cfg.drop_prob:
                continue
            tr = time.perf_counter()
            at = move.pose_at(min(max(stamp - t_k, 0), dt_ns) / 1e9)
            if day is not None and day.people:
                since = (stamp - t0) / 1e9
                world.place_people([step_aside(w.at_time(since), at) for w in day.people],
                                   [w.heading() for w in day.people])
            rgb = world.render_at(at)
            if camera is not None:
                rgb = camera(rgb, float(move.cmd[1]))
            te = timer.add("render", tr)
            msg = _camera_message(rgb, stamp, cfg)
            timer.add("encode", te)
            outbox.put(latency.log_time(cam_topic, stamp), cam_topic, cam_type, msg)
            state["frames"] += 1
            state["frame"] = rgb

    if driver is None:
        for k, move in enumerate(moves):
            post(k, move)
    else:
        # The robot drives itself: each command is chosen from what it has seen so far (its first
        # look is a frame from where it stands, taken before the recording's camera starts).
        state["frame"] = world.render_at(pose)
        for k in range(steps):
            success = math.hypot(pose[0] - goal[0], pose[1] - goal[1]) < cfg.success_radius
            cmd = np.zeros(2)
            if not success:
                try:
                    driver.see(state["frame"], np.asarray(state["odom"], dtype=np.float64), state["twist"])
                    cmd = driver.command(np.asarray(state["odom"], dtype=np.float64), collided)
                except StopRun as stop:
                    stopped, cmd = stop.reason, np.zeros(2)
            move = world.drive(pose, cmd, dt)
            collided = move.collided
            moves.append(move)
            post(k, move)
            pose = move.end
            if success or stopped:
                break
    if day is not None:
        world.set_day(None)
    collisions = sum(int(m.collided) for m in moves)
    t_end = t0 + len(t_list) * dt_ns
    end_msg = {"event": "end", "episode": episode, "success": bool(success)}
    if stopped:
        end_msg["stopped"] = stopped
    outbox.put(latency.log_time(topics.EPISODE, t_end), topics.EPISODE, "std_msgs/msg/String",
               {"data": json.dumps(end_msg)})
    outbox.flush()
    return RunTruth(
        episode=episode, layout_seed=lseed, level=cfg.level,
        goal=(float(goal[0]), float(goal[1])), success=bool(success),
        t_ns=np.array(t_list, dtype=np.int64), pose=np.array(pose_list, dtype=np.float64),
        cmd=np.array(cmd_list, dtype=np.float64), collisions=collisions, camera_frames=state["frames"],
        end=moves[-1].end.copy(), stopped=stopped), t_end


def _day_seed(seed: int, episode: int) -> int:
    """Seed of run ``episode``'s camera noise."""
    return int(np.random.SeedSequence([seed, episode, APPEARANCE_TAG, 1]).generate_state(1)[0])


def _camera_message(rgb: np.ndarray, stamp: int, cfg: SimConfig) -> dict:
    """A rendered frame as the camera topic's message: raw bgr8, or JPEG at ``cfg.jpeg_quality``."""
    import cv2

    bgr = np.ascontiguousarray(rgb[:, :, ::-1])
    if cfg.raw_image:
        return {"header": header(stamp, "camera_link"), "height": bgr.shape[0], "width": bgr.shape[1],
                "encoding": "bgr8", "is_bigendian": 0, "step": bgr.shape[1] * 3, "data": bgr.tobytes()}
    ok, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
    if not ok:
        raise LspeError(f"{Path(cfg.out)}: JPEG encoding of a camera frame failed")
    return {"header": header(stamp, "camera_link"), "format": "jpeg", "data": jpg.tobytes()}
