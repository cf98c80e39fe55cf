"""Properties (issue #14, faults) of episode splitting, alignment and the bag reader, over random inputs.

- :func:`~lspe_offline.data.episodes.split_episodes` files every message of a random stream into at
  most one episode, in arrival order, never across a boundary (a gap, or a marker pair);
- :func:`~lspe_offline.data.convert.align_episode` then emits no frame twice, none out of order,
  each from an image of its own episode within the tolerance, and episodes' frames do not overlap;
- the frame grid with ``spans`` is the plain grid restricted to them;
- :class:`~lspe_offline.bags.reader.BagReader` raises nothing but :class:`LspeError` on random bytes,
  nor on a small valid bag cut short or with bytes flipped.
"""

from __future__ import annotations

import json
import tempfile
from itertools import pairwise
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from lspe_offline.bags.messages import header, stamp, yaw_quaternion
from lspe_offline.bags.reader import MCAP_MAGIC, BagMessage, BagReader
from lspe_offline.bags.topics import CAMERA_COMPRESSED, CMD_VEL, EPISODE, ODOM
from lspe_offline.data import align
from lspe_offline.data.convert import ConvertConfig, align_episode
from lspe_offline.data.episodes import SplitStats, split_episodes
from lspe_offline.errors import LspeError

NS = 1_000_000_000
ROLES = {"camera": CAMERA_COMPRESSED, "odometry": ODOM, "command": CMD_VEL, "episode": EPISODE}
CFG = ConvertConfig(fps=10, goal_source="fixed", goal=(1e3, 1e3), min_episode_frames=1, progress=False)
TOL = int(CFG.max_align_error_s * NS)
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# --- random recordings --------------------------------------------------------------------------


def _stamped(t: int) -> SimpleNamespace:
    return SimpleNamespace(stamp=SimpleNamespace(**stamp(t)), frame_id="")


def _message(topic: str, log_t: int, decoded: SimpleNamespace) -> BagMessage:
    return BagMessage(topic=topic, msgtype="", log_time_ns=log_t, publish_time_ns=log_t, data=b"",
                      decoded=decoded)


@st.composite
def recordings(draw, markers: bool) -> tuple[list[BagMessage], list[int]]:
    """A stream of 1-4 runs (camera, odometry, commands; markers around each run when ``markers``),
    in log-time order, and the run each message was recorded in (-1 for markers).

    Every message's ``decoded.id`` is its place in the stream; header stamps trail log times by a
    jittered latency; runs are more than 2 s apart when split by gaps, any time apart (a few frames at
    least) when split by markers; camera frames are dropped at random and some will not decode.
    """
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    runs = draw(st.integers(1, 4))
    rows: list[tuple[int, str, object, int]] = []
    t = NS
    for r in range(runs):
        length = draw(st.integers(0, 30)) * NS // 10
        cam_hz, odom_hz = draw(st.sampled_from([10, 15, 30])), draw(st.sampled_from([20, 50]))
        drop = draw(st.floats(0.0, 0.5))
        if markers:
            rows.append((t - NS // 1000, "start", None, -1))
            rows.append((t + length + NS // 1000, "end", None, -1))
        for kind, hz in (("camera", cam_hz), ("odometry", odom_hz), ("command", 10)):
            for s in range(t, t + length + 1, NS // hz):
                if kind == "camera" and rng.random() < drop:
                    continue
                rows.append((s + int(rng.integers(1, 20)) * NS // 1000, kind, s, r))
        gap = draw(st.floats(2.5, 8.0) if not markers else st.floats(0.4, 4.0))
        t += length + int(gap * NS)
    rows.sort(key=lambda row: row[0])
    messages, run_of = [], []
    for i, (log_t, kind, s, r) in enumerate(rows):
        if kind in ("start", "end"):
            msg = _message(EPISODE, log_t, SimpleNamespace(data=json.dumps({"event": kind}), id=i))
        elif kind == "camera":
            msg = _message(CAMERA_COMPRESSED, log_t, SimpleNamespace(header=_stamped(s), id=i))
        elif kind == "odometry":
            pose = SimpleNamespace(position=SimpleNamespace(x=float(i), y=0.0, z=0.0),
                                   orientation=SimpleNamespace(**yaw_quaternion(0.1)))
            twist = SimpleNamespace(linear=SimpleNamespace(x=float(i)), angular=SimpleNamespace(z=0.0))
            msg = _message(ODOM, log_t, SimpleNamespace(header=_stamped(s), pose=SimpleNamespace(pose=pose),
                                                        twist=SimpleNamespace(twist=twist), id=i))
        else:
            msg = _message(CMD_VEL, log_t, SimpleNamespace(linear=SimpleNamespace(x=float(i)),
                                                           angular=SimpleNamespace(z=0.0), id=i))
        messages.append(msg)
        run_of.append(r)
    return messages, run_of


def filed_ids(buf) -> list[int]:
    """The stream places of an episode's camera, odometry and command messages, each list in filing
    order (odometry and command rows carry their place as x / vx)."""
    return [d.id for _, d in buf.camera], [int(row[1]) for row in buf.odom], [int(row[1]) for row in buf.cmd]


class ImageOfId:
    """An image decoder that writes the camera message's stream place into the frame, and refuses a
    share of them (a corrupt JPEG)."""

    def __init__(self, corrupt: set[int]):
        self.corrupt = corrupt

    def __call__(self, msg, topic: str):
        if msg.id in self.corrupt:
            return None
        return np.frombuffer(int(msg.id).to_bytes(3, "little"), np.uint8).reshape(1, 1, 3).copy()


def image_id(image: np.ndarray) -> int:
    return int.from_bytes(bytes(image.reshape(-1)[:3]), "little")


# --- splitting ----------------------------------------------------------------------------------


def check_split(messages: list[BagMessage], buffers: list, stats: SplitStats) -> None:
    stream = [m.decoded.id for m in messages if m.topic != EPISODE]
    seen: list[int] = []
    for buf in buffers:
        for ids in filed_ids(buf):
            assert ids == sorted(ids), "filed out of arrival order"
        episode = sorted(i for ids in filed_ids(buf) for i in ids)
        assert episode, "an empty episode was handed out"
        seen.extend(episode)
    assert len(seen) == len(set(seen)), "a message filed twice"
    assert len(seen) + stats.outside_episodes == len(stream), "a message lost"


@FAST
@given(recordings(markers=False))
def test_gap_split_files_each_message_once_in_order_and_cuts_only_at_gaps(recording) -> None:
    messages, _ = recording
    stats = SplitStats()
    buffers = list(split_episodes(messages, ROLES, Path("bag"), "gap", gap_s=2.0, stats=stats))
    check_split(messages, buffers, stats)
    assert stats.outside_episodes == 0
    log_time = {m.decoded.id: m.log_time_ns for m in messages}
    blocks = [sorted(i for ids in filed_ids(buf) for i in ids) for buf in buffers]
    for before, after in pairwise(blocks):
        assert before[-1] < after[0], "episodes interleave"
        assert log_time[after[0]] - log_time[before[-1]] > 2 * NS, "a cut without a gap"
    for block in blocks:
        assert all(log_time[b] - log_time[a] <= 2 * NS for a, b in pairwise(block)), "a gap inside"


@FAST
@given(recordings(markers=True))
def test_marker_split_files_each_message_once_between_its_own_markers(recording) -> None:
    messages, run_of = recording
    stats = SplitStats()
    buffers = list(split_episodes(messages, ROLES, Path("bag"), "marker", stats=stats))
    check_split(messages, buffers, stats)
    place = {m.decoded.id: k for k, m in enumerate(messages)}
    starts = [k for k, m in enumerate(messages) if m.topic == EPISODE and "start" in m.decoded.data]
    ends = [k for k, m in enumerate(messages) if m.topic == EPISODE and "end" in m.decoded.data]
    for buf in buffers:
        ids = sorted(i for group in filed_ids(buf) for i in group)
        runs = {run_of[place[i]] for i in ids}
        assert len(runs) == 1, "an episode holds messages of two runs"
        (run,) = runs
        assert all(starts[run] < place[i] < ends[run] for i in ids), "a message outside its markers"


# --- alignment ----------------------------------------------------------------------------------


@FAST
@given(recordings(markers=False), st.floats(0.0, 0.3), st.integers(0, 2**32 - 1))
def test_aligned_frames_are_unique_ordered_and_from_their_own_episode(recording, corrupt_share, seed) -> None:
    messages, _ = recording
    rng = np.random.default_rng(seed)
    cameras = [m.decoded.id for m in messages if m.topic == CAMERA_COMPRESSED]
    decoder = ImageOfId({i for i in cameras if rng.random() < corrupt_share})
    stamp_of = {m.decoded.id: m.decoded.header.stamp.sec * NS + m.decoded.header.stamp.nanosec
                for m in messages if m.topic == CAMERA_COMPRESSED}
    last_frame = None
    for buf in split_episodes(messages, ROLES, Path("bag"), "gap", gap_s=2.0):
        ep = align_episode(buf, CFG, decoder, CAMERA_COMPRESSED)
        if ep is None:
            continue
        t = ep.t_ns
        assert np.all(np.diff(t) > 0), "a frame twice, or out of order"
        assert (ep.align_error_ns <= TOL).all() and (ep.odom_error_ns <= TOL).all()
        own = {d.id for _, d in buf.camera}
        for frame_t, image in zip(t, ep.images):
            i = image_id(image)
            assert i in own and i not in decoder.corrupt, "an image from another episode, or a corrupt one"
            assert abs(stamp_of[i] - int(frame_t)) <= TOL, "an image further than the tolerance"
        if last_frame is not None:
            assert t[0] > last_frame, "episodes' frames overlap"
        last_frame = int(t[-1])
        assert ep.done[-1] and not ep.done[:-1].any()


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 10**12), st.integers(0, 10**10), st.sampled_from([3, 7, 10, 15, 30]),
       st.integers(0, 10**9), st.lists(st.tuples(st.integers(0, 10**10), st.integers(0, 10**9)), max_size=5))
def test_frame_grid_on_spans_is_the_grid_restricted_to_them(lo, length, fps, phase, raw_spans) -> None:
    hi = lo + length
    full = align.frame_grid(lo, hi, fps, phase)
    assert len(full) == align.frame_count(lo, hi, fps, phase)
    assert np.all(np.diff(full) > 0) and (len(full) == 0 or (full[0] >= lo and full[-1] <= hi))
    spans = sorted((lo + a, lo + a + w) for a, w in raw_spans)
    part = align.frame_grid(lo, hi, fps, phase, spans=spans)
    # Away from a span's very edge (float rounding of one frame there is allowed).
    period = NS / fps
    inside = np.array([any(a + period <= x <= b - period for a, b in spans) for x in full], dtype=bool)
    assert set(full[inside].tolist()) <= set(part.tolist()) <= set(full.tolist())
    assert np.all(np.diff(part) > 0)


# --- the bag reader on damaged bytes ------------------------------------------------------------


def small_bag(compression: str) -> bytes:
    """One 1 s run (markers, 10 Hz commands, 50 Hz odometry, a 10 Hz 8x8 JPEG camera) in 1 KiB chunks."""
    from lspe_offline.bags.writer import BagWriter

    with tempfile.TemporaryDirectory() as scratch:
        path = Path(scratch) / "small.mcap"
        with BagWriter(path, chunk_size=1024, compression=compression) as writer:
            writer.write(EPISODE, "std_msgs/msg/String", {"data": json.dumps({"event": "start"})}, NS - 1)
            jpeg = cv2.imencode(".jpg", np.full((8, 8, 3), 90, np.uint8))[1].tobytes()
            for k in range(51):
                t = NS + k * NS // 50
                writer.write(ODOM, "nav_msgs/msg/Odometry", {
                    "header": header(t, "odom"), "child_frame_id": "base",
                    "pose": {"pose": {"position": {"x": k * 0.01, "y": 0.0, "z": 0.0},
                                      "orientation": yaw_quaternion(0.0)}, "covariance": [0.0] * 36},
                    "twist": {"twist": {"linear": {"x": 0.5, "y": 0.0, "z": 0.0},
                                        "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                              "covariance": [0.0] * 36}}, t + 1000)
                if k % 5 == 0:
                    writer.write(CMD_VEL, "geometry_msgs/msg/Twist",
                                 {"linear": {"x": 0.5, "y": 0.0, "z": 0.0},
                                  "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}, t + 2000)
                    writer.write(CAMERA_COMPRESSED, "sensor_msgs/msg/CompressedImage",
                                 {"header": header(t, "camera"), "format": "jpeg", "data": jpeg}, t + 3000)
            writer.write(EPISODE, "std_msgs/msg/String", {"data": json.dumps({"event": "end"})}, 3 * NS)
        return path.read_bytes()


BAGS = {c: small_bag(c) for c in ("zstd", "none")}
SCRATCH = Path(tempfile.mkdtemp(prefix="lspe_properties_"))


def read_all(data: bytes) -> None:
    """Everything a verb reads of a bag: its topics, each message decoded (the camera and odometry
    lazily, as convert reads them), and ``info``. Only :class:`LspeError` may come out."""
    from lspe_offline.bags.info import bag_info

    path = SCRATCH / "damaged.mcap"
    path.write_bytes(data)
    try:
        reader = BagReader(path)
        reader.topics()
        for msg in reader.messages(lazy=[CAMERA_COMPRESSED, ODOM]):
            msg.decode()
        bag_info(path)
    except LspeError as exc:
        assert "\n" not in str(exc)


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=4096), st.booleans())
def test_reader_on_random_bytes_raises_only_its_own_error(data, with_magic) -> None:
    read_all(MCAP_MAGIC + data if with_magic else data)


@settings(max_examples=120, deadline=None)
@given(st.sampled_from(sorted(BAGS)), st.floats(0.0, 1.0))
def test_reader_on_a_cut_bag_raises_only_its_own_error(compression, share) -> None:
    data = BAGS[compression]
    read_all(data[: int(len(data) * share)])


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(sorted(BAGS)), st.lists(st.tuples(st.floats(0.0, 1.0, exclude_max=True),
                                                         st.integers(1, 255)), min_size=1, max_size=6),
       st.floats(0.5, 1.0))
# Found by a random search: a string field damaged in the chunk the cut was in (no CRC can catch it).
@example("none", [(0.27521847477299105, 42), (0.5158479552126716, 250), (0.1426828019389636, 181)],
         0.5379011017256674)
def test_reader_on_flipped_bytes_raises_only_its_own_error(compression, flips, keep) -> None:
    data = bytearray(BAGS[compression])
    for where, mask in flips:
        data[int(where * len(data))] ^= mask
    read_all(bytes(data[: int(len(data) * keep)]))


def test_the_small_bag_reads_whole() -> None:
    for data in BAGS.values():
        path = SCRATCH / "whole.mcap"
        path.write_bytes(data)
        reader = BagReader(path)
        assert len(list(reader.messages())) == 2 + 51 + 11 + 11 and not reader.report.problems


@pytest.fixture(scope="module", autouse=True)
def _scratch():
    yield
    import shutil

    shutil.rmtree(SCRATCH, ignore_errors=True)
