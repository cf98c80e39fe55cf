"""``convert``: bags to LeRobot datasets, checked against the known truth of synthetic bags.

:func:`write_bag` records Go2-style runs with BagWriter whose every value is
known: commands per control step, a unicycle trajectory, odometry sampled from
it, and camera frames whose green channel encodes the camera frame's number (so
the test can tell which image a frame got).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pytest

from lspe_offline.bags.messages import header, yaw_quaternion
from lspe_offline.bags.topics import CAMERA_COMPRESSED, CAMERA_RAW, CMD_VEL, EPISODE, GOAL, ODOM
from lspe_offline.bags.writer import BagWriter
from lspe_offline.data import align
from lspe_offline.data import features as F
from lspe_offline.data.convert import REPORT_FILE, ConvertConfig, convert
from lspe_offline.errors import LspeError

NS = 1_000_000_000
IMG = 32


@dataclass
class Truth:
    """Ground truth of one synthetic run, at its 10 Hz control steps."""

    t_ns: np.ndarray
    pose: np.ndarray
    cmd: np.ndarray
    goal: tuple[float, float]
    cam_t: list[int] = field(default_factory=list)


def camera_green(index: int) -> int:
    """The green value that camera frame ``index`` carries (wraps so JPEG/AV1 error stays small)."""
    return 20 + (index * 9) % 200


def write_bag(path: Path, runs: int = 2, steps: int = 40, *, raw: bool = False, markers: bool = True,
              goal_topic: bool = True, gap_s: float = 5.0, seed: int = 0, odom_shuffle_ms: float = 0.0,
              corrupt: tuple[int, ...] = (), drop_camera: float = 0.0, chunk_size: int = 64 * 1024,
              goal_step: int | None = None, compression: str = "zstd") -> list[Truth]:
    """Record ``runs`` runs of ``steps`` control steps; returns each run's truth."""
    rng = np.random.default_rng(seed)
    truths: list[Truth] = []
    rows: list[tuple[int, str, str, dict]] = []
    t_run = 1 * NS
    cam_count = 0
    dt = 0.002
    for r in range(runs):
        k = np.arange(steps)
        cmd = np.stack([0.5 + 0.3 * np.sin(k / 5.0 + r), 0.8 * np.sin(k / 7.0 + r)], axis=1)
        # Integrate the unicycle finely between control steps.
        sub = int(round(0.1 / dt))
        x = y = 0.0
        yaw = 0.3 * r
        fine_t, fine = [], []
        for s in range(steps * sub + 1):
            fine_t.append(t_run + int(round(s * dt * NS)))
            fine.append((x, y, yaw, *cmd[min(s // sub, steps - 1)]))
            v, w = cmd[min(s // sub, steps - 1)]
            x += v * math.cos(yaw) * dt
            y += v * math.sin(yaw) * dt
            yaw += w * dt
        fine_t, fine = np.array(fine_t), np.array(fine)
        t_steps = t_run + k * (NS // 10)
        pose_steps = fine[k * sub, :3]
        gstep = goal_step if goal_step is not None else steps + 5
        goal = tuple(fine[min(gstep * sub, len(fine) - 1), :2]) if gstep < steps else (50.0, 50.0)
        truth = Truth(t_steps, pose_steps, cmd, goal)
        end = t_run + steps * NS // 10
        if markers:
            rows.append((t_run - 1_000_000, EPISODE, "std_msgs/msg/String", {"data": json.dumps(
                {"event": "start", "episode": r, "level": "easy", "layout_seed": r,
                 "goal": list(goal), "task": f"reach goal {r}"})}))
            rows.append((end + 50_000_000, EPISODE, "std_msgs/msg/String",
                         {"data": json.dumps({"event": "end", "episode": r, "success": False})}))
        if goal_topic:
            rows.append((t_run - 500_000, GOAL, "geometry_msgs/msg/PoseStamped", {
                "header": header(t_run, "odom"),
                "pose": {"position": {"x": goal[0], "y": goal[1], "z": 0.0},
                         "orientation": yaw_quaternion(0.0)}}))
        for j, tk in enumerate(t_steps):
            rows.append((int(tk) + int(rng.integers(0, 3_000_000)), CMD_VEL, "geometry_msgs/msg/Twist",
                         {"linear": {"x": cmd[j, 0], "y": 0.0, "z": 0.0},
                          "angular": {"x": 0.0, "y": 0.0, "z": cmd[j, 1]}}))
        for s in range(0, len(fine_t), 10):  # 50 Hz
            xx, yy, th, v, w = fine[s]
            log_t = int(fine_t[s]) + int(rng.integers(1_000_000, 4_000_000))
            if odom_shuffle_ms:
                log_t += int(rng.uniform(0, odom_shuffle_ms) * 1e6)
            rows.append((log_t, ODOM, "nav_msgs/msg/Odometry", {
                "header": header(int(fine_t[s]), "odom"), "child_frame_id": "base_link",
                "pose": {"pose": {"position": {"x": xx, "y": yy, "z": 0.0},
                                  "orientation": yaw_quaternion(th)}, "covariance": [0.0] * 36},
                "twist": {"twist": {"linear": {"x": v, "y": 0.0, "z": 0.0},
                                    "angular": {"x": 0.0, "y": 0.0, "z": w}},
                          "covariance": [0.0] * 36}}))
        tc = t_run + 5_000_000
        while tc <= end:
            g = camera_green(cam_count)
            bgr = np.zeros((IMG, IMG, 3), np.uint8)
            bgr[..., 0], bgr[..., 1], bgr[..., 2] = 30, g, 200
            keep = rng.random() >= drop_camera
            if keep:
                truth.cam_t.append(tc)
                if raw:
                    msg = {"header": header(tc, "camera"), "height": IMG, "width": IMG,
                           "encoding": "bgr8", "is_bigendian": 0, "step": IMG * 3,
                           "data": bgr.tobytes()}
                    rows.append((tc + 2_000_000, CAMERA_RAW, "sensor_msgs/msg/Image", msg))
                else:
                    data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
                    if cam_count in corrupt:
                        data = b"\xff\xd8 not a jpeg at all" + bytes(20)
                    rows.append((tc + 2_000_000, CAMERA_COMPRESSED, "sensor_msgs/msg/CompressedImage",
                                 {"header": header(tc, "camera"), "format": "jpeg", "data": data}))
            cam_count += 1
            tc += NS // 15
        truths.append(truth)
        t_run = end + int(gap_s * NS)
    rows.sort(key=lambda row: row[0])
    with BagWriter(path, chunk_size=chunk_size, compression=compression) as w:
        for log_t, topic, msgtype, msg in rows:
            w.write(topic, msgtype, msg, log_t)
    return truths


def load(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("local/test", root=root, video_backend="pyav")


def columns(ds) -> dict[str, np.ndarray]:
    hf = ds.hf_dataset.with_format("numpy")
    return {k: np.asarray(hf[k]) for k in (F.ACTION, F.REWARD, F.DONE, F.POSE, F.GOAL,
                                          "episode_index", "frame_index")}


def cfg(**kw) -> ConvertConfig:
    return ConvertConfig(image_size=IMG, progress=False, **kw)


# --- round trip -------------------------------------------------------------------------------


def test_round_trip_matches_truth(tmp_path: Path) -> None:
    bag = tmp_path / "runs.mcap"
    truths = write_bag(bag, runs=2, steps=40, goal_step=30, drop_camera=0.03, seed=1)
    report = convert(bag, tmp_path / "ds", cfg())
    ds = load(tmp_path / "ds")
    col = columns(ds)
    assert ds.meta.robot_type == "unitree_go2"
    assert ds.num_episodes == 2 == report.episodes
    assert ds.meta.features[F.IMAGE]["shape"] in ([IMG, IMG, 3], (IMG, IMG, 3))
    for e, truth in enumerate(truths):
        sel = col["episode_index"] == e
        actions, poses, rewards = col[F.ACTION][sel], col[F.POSE][sel], col[F.REWARD][sel].ravel()
        # The episode ends at the first step within the success radius of the goal.
        dist = np.hypot(*(truth.pose[:, :2] - np.asarray(truth.goal)).T)
        hit = int(np.flatnonzero(dist <= 0.5)[0])
        assert abs(len(actions) - (hit + 1)) <= 1
        n = min(len(actions), hit + 1)
        np.testing.assert_allclose(actions[:n], truth.cmd[:n], atol=1e-5)
        np.testing.assert_allclose(poses[:n, :2], truth.pose[:n, :2], atol=0.02)
        assert rewards[-1] == 1.0 and rewards[:-1].sum() == 0
        assert col[F.DONE][sel].ravel()[-1] and not col[F.DONE][sel].ravel()[:-1].any()
    assert report.worst_align_error_ms <= 100.0
    saved = json.loads((tmp_path / "ds" / REPORT_FILE).read_text())
    assert saved["episode_lengths"] == report.episode_lengths
    assert saved["sources"][0]["files"][0]["size"] == bag.stat().st_size
    assert (tmp_path / "ds" / "meta" / "lspe_convert_config.yaml").is_file()
    item = ds[3]
    assert item[F.IMAGE].shape == (3, IMG, IMG)
    assert item["task"] == "reach goal 0"


def test_image_is_nearest_camera_frame_in_rgb(tmp_path: Path) -> None:
    bag = tmp_path / "b.mcap"
    truths = write_bag(bag, runs=1, steps=20)
    convert(bag, tmp_path / "ds", cfg())
    ds = load(tmp_path / "ds")
    cam_t = np.array(truths[0].cam_t)
    grid = truths[0].t_ns
    for i in (0, 5, 13):
        img = (ds[i][F.IMAGE].numpy() * 255).round()
        j = int(np.argmin(np.abs(cam_t - grid[i])))
        assert abs(img[0].mean() - 200) < 8 and abs(img[2].mean() - 30) < 8  # R and B: RGB order
        assert abs(img[1].mean() - camera_green(j)) < 8


def test_goal_in_robot_frame_and_hindsight(tmp_path: Path) -> None:
    bag = tmp_path / "b.mcap"
    write_bag(bag, runs=1, steps=30, markers=False, goal_topic=False)
    convert(bag, tmp_path / "ds", cfg())
    col = columns(load(tmp_path / "ds"))
    pose = col[F.POSE].astype(float)
    # One world goal explains every frame's robot-frame goal.
    c, s = np.cos(pose[0, 2]), np.sin(pose[0, 2])
    fwd, left = col[F.GOAL][0]
    world = pose[0, :2] + np.array([c * fwd - s * left, s * fwd + c * left])
    expect = align.goal_in_robot_frame(np.tile(world, (len(pose), 1)), pose)
    np.testing.assert_allclose(col[F.GOAL], expect, atol=1e-3)
    # Hindsight: the goal is where the run ended, and the episode stops on reaching it.
    dist = np.hypot(*(pose[:, :2] - world).T)
    assert dist[-1] <= 0.5 and (dist[:-1] > 0.5).all()
    assert col[F.REWARD].ravel()[-1] == 1.0


def test_fixed_goal_from_command_line(tmp_path: Path) -> None:
    bag = tmp_path / "b.mcap"
    write_bag(bag, runs=1, steps=20)
    convert(bag, tmp_path / "ds", cfg(goal=(100.0, 0.0)))
    col = columns(load(tmp_path / "ds"))
    assert col[F.REWARD].sum() == 0
    f = align.goal_in_robot_frame(np.array([[100.0, 0.0]]), col[F.POSE][:1].astype(float))
    np.testing.assert_allclose(col[F.GOAL][0], f[0], atol=1e-3)


# --- split modes ------------------------------------------------------------------------------


@pytest.mark.parametrize("split,expected", [("marker", 3), ("gap", 3), ("bag", 1), ("duration", None)])
def test_split_modes(tmp_path: Path, split: str, expected: int | None) -> None:
    bag = tmp_path / "b.mcap"
    write_bag(bag, runs=3, steps=20, goal_topic=False, markers=split == "marker")
    c = cfg(split=split, duration_s=1.0, goal=(99.0, 99.0))
    report = convert(bag, tmp_path / "ds", c)
    ds = load(tmp_path / "ds")
    if expected is None:
        # 3 runs of 2 s in 1 s windows (each run's second window may be a bit short).
        assert 6 <= ds.num_episodes <= 7
        assert max(report.episode_lengths) <= 10
    else:
        assert ds.num_episodes == expected
    assert sum(report.episode_lengths) == ds.num_frames


def test_auto_split_uses_marker_when_present(tmp_path: Path) -> None:
    bag = tmp_path / "b.mcap"
    write_bag(bag, runs=2, steps=15, gap_s=0.5)  # gaps too short to split by silence
    assert convert(bag, tmp_path / "a", cfg()).episodes == 2
    assert convert(bag, tmp_path / "b", cfg(split="gap")).episodes == 1


def test_folder_of_bags_and_bag_directory(tmp_path: Path) -> None:
    folder = tmp_path / "bags"
    write_bag(folder / "one.mcap", runs=1, steps=15)
    write_bag(folder / "two", runs=1, steps=15)  # a ros2 bag directory
    report = convert(folder, tmp_path / "ds", cfg())
    assert report.episodes == 2 and len(report.sources) == 2


# --- input kinds and bad input ------------------------------------------------------------------


def test_raw_image_bag(tmp_path: Path) -> None:
    bag = tmp_path / "raw.mcap"
    truths = write_bag(bag, runs=1, steps=20, raw=True)
    convert(bag, tmp_path / "ds", cfg())
    ds = load(tmp_path / "ds")
    assert ds.num_frames == len(truths[0].t_ns)
    img = (ds[4][F.IMAGE].numpy() * 255)
    assert abs(img[0].mean() - 200) < 8 and abs(img[2].mean() - 30) < 8


def test_missing_topic_lists_bag_topics(tmp_path: Path) -> None:
    bag = tmp_path / "b.mcap"
    with BagWriter(bag) as w:
        w.write(CMD_VEL, "geometry_msgs/msg/Twist", {"linear": {"x": 0.1, "y": 0.0, "z": 0.0},
                                                      "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}, NS)
    with pytest.raises(LspeError, match=r"camera.*the bag has /cmd_vel"):
        convert(bag, tmp_path / "ds", cfg())
    assert not (tmp_path / "ds").exists()


def test_empty_and_not_mcap_files(tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LspeError, match="empty file"):
        convert(empty, tmp_path / "ds", cfg())
    text = tmp_path / "notes.mcap"
    text.write_text("hello, I am not a bag\n")
    with pytest.raises(LspeError, match="not an MCAP"):
        convert(text, tmp_path / "ds", cfg())
    assert not (tmp_path / "ds").exists()
    assert list(tmp_path.iterdir()) == sorted([empty, text]) or len(list(tmp_path.iterdir())) == 2


def test_cli_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from lspe_offline_cli.main import main

    bad = tmp_path / "x.mcap"
    bad.write_text("nope")
    assert main(["convert", str(bad), "--out", str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not an MCAP" in err[0]


def cut_bag(tmp_path: Path, **kw):
    """A bag cut at 60% of its bytes: (bag, cut, bag bytes, its messages, the cut's reader, its messages)."""
    from lspe_offline.bags.reader import BagReader

    bag = tmp_path / "full.mcap"
    write_bag(bag, runs=2, steps=40, **kw)
    data = bag.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    reader = BagReader(cut)
    return (bag, cut, data, list(BagReader(bag).messages(decode=False)), reader,
            list(reader.messages(decode=False)))


def test_truncated_bag_recovers_messages_before_cut(tmp_path: Path) -> None:
    # Many small chunks: a chunk is as small a share of this bag as rosbag2's 768 KiB one of a long run.
    bag, cut, data, full_msgs, _, got = cut_bag(tmp_path, chunk_size=1024)
    # "Before the cut": every message of a chunk that starts before the cut byte, from the intact
    # file's own chunk index (chunks are written in log-time order), the chunk cut in two included.
    from mcap.reader import make_reader

    with open(bag, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    cut_at = int(len(data) * 0.6)
    started = [c for c in chunks if c.chunk_start_offset < cut_at]
    assert 0 < len(started) < len(chunks)
    last_t = max(c.message_end_time for c in started)
    before = [m for m in full_msgs if m.log_time_ns <= last_t]
    assert len(got) >= 0.99 * len(before) and len(got) < len(full_msgs)
    report = convert(cut, tmp_path / "ds", cfg())
    assert report.truncated_files and report.bytes_unread > 0
    assert any("truncated" in w for w in report.warnings)
    assert report.frames > 0


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_the_chunk_a_bag_was_cut_in_is_salvaged(tmp_path: Path, compression: str) -> None:
    """One chunk holds the whole bag (a short run at rosbag2's chunk size): cut, it still converts."""
    _, cut, data, full, reader, got = cut_bag(tmp_path, chunk_size=1 << 24, compression=compression)
    # What comes back is exactly the start of the recording, nothing made up or reordered.
    assert 0.3 * len(full) < len(got) < len(full)
    assert reader.report.messages_salvaged == len(got)
    assert [(m.topic, m.log_time_ns, m.data) for m in got] == [
        (m.topic, m.log_time_ns, m.data) for m in full[: len(got)]]
    if compression == "none":  # every message record wholly before the cut byte, but at most one
        assert sum(len(m.data) + 31 for m in full[: len(got) + 1]) > 0.6 * len(data) - 4096
    report = convert(cut, tmp_path / "ds", cfg())
    assert report.frames > 0 and any("recovered from the cut chunk" in w for w in report.warnings)


def test_out_of_order_stamps_give_the_same_dataset(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_bag(a, runs=1, steps=30, seed=3)
    write_bag(b, runs=1, steps=30, seed=3, odom_shuffle_ms=60.0)
    ra = convert(a, tmp_path / "da", cfg())
    rb = convert(b, tmp_path / "db", cfg())
    ca, cb = columns(load(tmp_path / "da")), columns(load(tmp_path / "db"))
    assert ra.frames == rb.frames
    np.testing.assert_allclose(ca[F.POSE], cb[F.POSE], atol=1e-6)
    np.testing.assert_allclose(ca[F.ACTION], cb[F.ACTION], atol=1e-6)


def test_corrupt_jpeg_is_skipped_and_counted(tmp_path: Path) -> None:
    bag = tmp_path / "b.mcap"
    # Three corrupt frames next to each other: at least one grid frame loses every candidate.
    truths = write_bag(bag, runs=1, steps=30, corrupt=(10, 11, 12, 20))
    report = convert(bag, tmp_path / "ds", cfg())
    assert report.corrupt_images >= 3
    assert report.frames_dropped >= 1
    assert report.frames + report.frames_dropped == len(truths[0].t_ns)


def test_existing_output_is_refused_and_failure_leaves_nothing(tmp_path: Path) -> None:
    bag = tmp_path / "b.mcap"
    write_bag(bag, runs=1, steps=10)
    out = tmp_path / "ds"
    out.mkdir()
    (out / "notes.txt").write_text("kept")  # an empty folder is free; a non-empty one is refused
    with pytest.raises(LspeError, match="already exists"):
        convert(bag, out, cfg())
    with pytest.raises(LspeError, match="goal_source 'marker'"):
        convert(bag, tmp_path / "ds2", cfg(goal_source="marker", split="gap"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.mcap", "ds"]


# --- alignment maths ----------------------------------------------------------------------------


def test_yaw_interpolates_through_pi() -> None:
    t = np.array([0, 100], dtype=np.int64)
    pose = np.array([[0.0, 0.0, math.pi - 0.1], [0.0, 0.0, -math.pi + 0.1]])
    p, _ = align.interpolate_odometry(t, pose, np.zeros((2, 2)), np.array([50]))
    assert abs(abs(p[0, 2]) - math.pi) < 1e-9


def test_hold_last_and_grid_phase() -> None:
    cmd_t = np.array([1_003_000_000, 1_102_000_000, 1_201_000_000])
    assert abs(align.command_phase_ns(cmd_t, 100_000_000) - 2_000_000) < 1_000
    grid = align.frame_grid(1_000_000_000, 1_300_000_000, 10, 2_000_000)
    assert grid[0] == 1_002_000_000 and len(grid) == 3
    vals, had = align.hold_last(cmd_t, np.array([[1.0], [2.0], [3.0]]), grid, lookahead_ns=30_000_000)
    assert vals.ravel().tolist() == [1.0, 2.0, 3.0] and had.all()


# --- against the simulator --------------------------------------------------------------------


def test_simulator_round_trip(tmp_path: Path) -> None:
    from lspe_offline import sim  # the project's own: a missing module fails, it is not skipped

    result = sim.simulate(sim.SimConfig(level="easy", runs=2, seed=0, out=tmp_path / "sim.mcap",
                                        max_run_seconds=6.0, image_width=64, image_height=64))
    report = convert(result.path, tmp_path / "ds", cfg())
    ds = load(tmp_path / "ds")
    col = columns(ds)
    assert ds.num_episodes == len(result.runs)
    for e, run in enumerate(result.runs):
        sel = col["episode_index"] == e
        assert abs(int(sel.sum()) - len(run.t_ns)) <= 1
        n = min(int(sel.sum()), len(run.t_ns))
        np.testing.assert_allclose(col[F.ACTION][sel][:n], run.cmd[:n], atol=1e-4)
        np.testing.assert_allclose(col[F.POSE][sel][:n, :2], run.pose[:n, :2], atol=0.05)
        assert bool(col[F.REWARD][sel].sum() > 0) == run.success
    assert report.worst_align_error_ms < 75.0


# --- LeRobot's image statistics -----------------------------------------------------------------


def test_exact_uint8_stats_match_lerobot_and_defer_for_floats() -> None:
    from lerobot.datasets.compute_stats import RunningQuantileStats

    from lspe_offline.data.image_stats import uint8_stats_class

    exact_cls = uint8_stats_class(RunningQuantileStats)
    rng = np.random.default_rng(3)
    frames = [np.clip(rng.normal(90 + 3 * i, 35, (IMG * IMG, 3)), 0, 255).astype(np.uint8)
              for i in range(40)]
    ours, theirs = exact_cls(), RunningQuantileStats()
    for f in frames:
        ours.update(f)
        theirs.update(f)
    got, want = ours.get_statistics(), theirs.get_statistics()
    assert got.keys() == want.keys()
    every = np.concatenate(frames).astype(np.float64)
    np.testing.assert_array_equal(got["count"], want["count"])
    np.testing.assert_array_equal(got["min"], every.min(axis=0))
    np.testing.assert_array_equal(got["max"], every.max(axis=0))
    np.testing.assert_allclose(got["mean"], every.mean(axis=0), rtol=1e-6)
    np.testing.assert_allclose(got["std"], every.std(axis=0), rtol=1e-5)
    for key in ("q01", "q10", "q50", "q90", "q99"):
        np.testing.assert_allclose(got[key], want[key], atol=0.1)  # LeRobot's bins: 255/5000 wide
        assert got[key].dtype == want[key].dtype and got[key].shape == want[key].shape
    # Float vectors (state, action) take LeRobot's own path unchanged.
    floats = rng.normal(size=(50, 2)).astype(np.float32)
    ours_f, theirs_f = exact_cls(), RunningQuantileStats()
    ours_f.update(floats)
    theirs_f.update(floats)
    for key, value in theirs_f.get_statistics().items():
        np.testing.assert_array_equal(ours_f.get_statistics()[key], value)


def test_converted_image_stats_describe_the_frames(tmp_path: Path) -> None:
    from lerobot.datasets import compute_stats

    before = compute_stats.RunningQuantileStats
    bag = tmp_path / "b.mcap"
    write_bag(bag, runs=2, steps=20, seed=2)
    convert(bag, tmp_path / "ds", cfg())
    assert compute_stats.RunningQuantileStats is before  # the patch is scoped to convert
    ds = load(tmp_path / "ds")
    stats = ds.meta.stats[F.IMAGE]
    frames = np.stack([ds[i][F.IMAGE].numpy() for i in range(ds.num_frames)])  # (N, 3, H, W) in [0, 1]
    np.testing.assert_allclose(np.ravel(stats["mean"]), frames.mean(axis=(0, 2, 3)), atol=0.01)
    np.testing.assert_allclose(np.ravel(stats["max"]), frames.max(axis=(0, 2, 3)), atol=0.03)
    assert int(np.ravel(stats["count"])[0]) == ds.num_frames * IMG * IMG


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8", "yuv422", "yuv422_yuy2"])
def test_raw_image_encodings_decode_to_rgb(encoding: str) -> None:
    from types import SimpleNamespace

    from lspe_offline.data.convert import ImageDecoder

    rgb = np.zeros((8, 16, 3), dtype=np.uint8)
    rgb[:, :8] = (200, 60, 30)  # an orange left half, a black right half
    if encoding == "mono8":
        rgb = np.repeat(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)[..., None], 3, axis=2)
    if encoding.startswith("yuv"):
        r, g, b = (rgb[..., i].astype(float) for i in range(3))  # BT.601, video range
        y, u, v = (np.clip(np.round(c), 0, 255).astype(np.uint8) for c in (
            16 + 0.257 * r + 0.504 * g + 0.098 * b, 128 - 0.148 * r - 0.291 * g + 0.439 * b,
            128 + 0.439 * r - 0.368 * g - 0.071 * b))
        # 4:2:2 packing, chroma of each pixel pair from its first pixel.
        pairs = [u[:, 0::2], y[:, 0::2], v[:, 0::2], y[:, 1::2]]
        if encoding == "yuv422_yuy2":
            pairs = [pairs[1], pairs[0], pairs[3], pairs[2]]
        data = np.stack(pairs, axis=-1).reshape(8, 32)
    else:
        data = {"rgb8": rgb, "bgr8": rgb[..., ::-1], "mono8": rgb[..., 0]}[encoding]
    data = np.ascontiguousarray(data)
    msg = SimpleNamespace(encoding=encoding, height=8, width=16, step=data.nbytes // 8,
                          data=data.tobytes())
    got = ImageDecoder(8)._raw(msg, "/camera")
    assert got.shape == (8, 16, 3)
    np.testing.assert_allclose(got.astype(float), rgb.astype(float), atol=6)


def test_unknown_raw_encoding_names_the_topic() -> None:
    from types import SimpleNamespace

    from lspe_offline.data.convert import ImageDecoder

    msg = SimpleNamespace(encoding="32FC1", height=2, width=2, step=8, data=bytes(16))
    with pytest.raises(LspeError, match=r"/camera: sensor_msgs/Image encoding '32FC1' not supported"):
        ImageDecoder(8)._raw(msg, "/camera")


def test_info_on_a_converted_dataset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from lspe_offline_cli.main import main

    bag = tmp_path / "b.mcap"
    write_bag(bag, runs=2, steps=30, goal_step=20, drop_camera=0.05, seed=4)
    report = convert(bag, tmp_path / "ds", cfg())
    assert main(["info", str(tmp_path / "ds"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["robot_type"] == "unitree_go2" and info["fps"] == 10
    assert info["episodes"] == 2 and info["frames"] == report.frames
    assert sum(report.episode_lengths) == report.frames
    assert info["episode_frames"][0] == min(report.episode_lengths)
    assert info["episode_frames"][2] == max(report.episode_lengths)
    assert info["camera"] == {"key": F.IMAGE, "dtype": "video", "height": IMG, "width": IMG, "codec": "av1"}
    assert info["reward_key"] == F.REWARD and info["reward_total"] == pytest.approx(2.0)  # both reach it
    assert info["usable"] == {"pretrain": "yes", "relabel": "yes", "train-policy": "yes", "map": "yes"}
    assert info["conversion"]["frames_dropped"] == report.frames_dropped
    assert main(["info", str(tmp_path / "ds")]) == 0
    text = capsys.readouterr().out
    assert "episodes:  2," in text and f"{F.POSE:<28} float32" in text


def test_file_compressed_ros2_bag_converts_like_the_plain_one(tmp_path: Path) -> None:
    """``ros2 bag record --compression-mode file --compression-format zstd``: ``*.mcap.zstd`` files."""
    import yaml
    import zstandard

    bag = tmp_path / "plain.mcap"
    # rosbag2 compresses the file instead of its chunks; zstd decodes it in 128 KiB blocks.
    write_bag(bag, runs=2, steps=30, seed=5, compression="none")
    folder = tmp_path / "compressed_bag"
    folder.mkdir()
    packed = zstandard.ZstdCompressor().compress(bag.read_bytes())
    (folder / "compressed_bag_0.mcap.zstd").write_bytes(packed)
    (folder / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": {
        "version": 5, "storage_identifier": "mcap", "compression_format": "zstd",
        "compression_mode": "FILE", "relative_file_paths": ["compressed_bag_0.mcap.zstd"]}}))
    plain = convert(bag, tmp_path / "ds_plain", cfg())
    report = convert(folder, tmp_path / "ds_zstd", cfg())
    assert report.frames == plain.frames > 0 and report.episode_lengths == plain.episode_lengths
    a, b = columns(load(tmp_path / "ds_plain")), columns(load(tmp_path / "ds_zstd"))
    for key in (F.ACTION, F.POSE, F.REWARD):
        np.testing.assert_array_equal(a[key], b[key])
    # Cut short, it keeps what the stream held, with a warning; garbage is refused by name.
    cut = tmp_path / "cut.mcap.zstd"
    cut.write_bytes(packed[: len(packed) * 2 // 3])
    partial = convert(cut, tmp_path / "ds_cut", cfg())
    assert 0 < partial.frames < plain.frames and partial.truncated_files == [str(cut)]
    bad = tmp_path / "bad.mcap.zstd"
    bad.write_bytes(b"not zstd at all")
    with pytest.raises(LspeError, match="bad.mcap.zstd: not a zstd-compressed MCAP file"):
        convert(bad, tmp_path / "ds_bad", cfg())
    early = tmp_path / "early.mcap.zstd"
    early.write_bytes(packed[:100])
    with pytest.raises(LspeError, match="early.mcap.zstd: zstd-compressed file cut before its first"):
        convert(early, tmp_path / "ds_early", cfg())


def test_the_encoders_lines_show_only_when_verbose(tmp_path: Path, capfd: pytest.CaptureFixture[str],
                                                   caplog: pytest.LogCaptureFixture) -> None:
    """LeRobot's codec INFO lines and libav's per-file ``[mp4 @ 0x…] Starting second pass`` (printed by
    FFmpeg itself, on the process's stderr) appear with ``--verbose`` (lspe_offline at DEBUG) alone."""
    bag = tmp_path / "b.mcap"
    write_bag(bag, runs=3, steps=20)
    for verbose in (False, True):
        caplog.clear()
        with caplog.at_level(logging.DEBUG if verbose else logging.INFO):
            convert(bag, tmp_path / f"ds-{verbose}", cfg())
        err = capfd.readouterr().err
        codec = [r for r in caplog.records if r.name == "lerobot.configs.video"]
        assert ("Starting second pass" in err) == verbose, err
        assert bool(codec) == verbose
