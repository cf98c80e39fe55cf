"""The simulator: layouts, the Gymnasium env, and the Go2-style bags the recorder writes."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np
import pytest
import yaml
from lspe_offline_cli.main import main

from lspe_offline.bags import topics
from lspe_offline.bags.messages import quaternion_yaw, stamp_ns
from lspe_offline.bags.reader import BagReader
from lspe_offline.errors import LspeError
from lspe_offline.sim import ENV_ID, NavEnv, SimConfig, generate_layout, simulate
from lspe_offline.sim.behaviour import follow_path
from lspe_offline.sim.layout import AGENT_RADIUS

HARD = {"level": "hard", "runs": 4, "seed": 1, "max_run_seconds": 8.0, "layouts": 2, "image_width": 80,
        "image_height": 60}


@pytest.fixture(scope="module")
def hard_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("hard") / "go2_runs.mcap"
    return simulate(SimConfig(out=out, **HARD), progress=False)


def read_all(path: Path) -> dict[str, list]:
    by_topic = defaultdict(list)
    for msg in BagReader(path).messages():
        by_topic[msg.topic].append(msg)
    return by_topic


# --- the bag ------------------------------------------------------------------------------


def test_hard_bag_types_counts_and_stamps(hard_bag) -> None:
    msgs = read_all(hard_bag.path)
    types = {t: {m.msgtype for m in ms} for t, ms in msgs.items()}
    assert types == {
        topics.CAMERA_COMPRESSED: {"sensor_msgs/msg/CompressedImage"},
        topics.ODOM: {"nav_msgs/msg/Odometry"},
        topics.CMD_VEL: {"geometry_msgs/msg/Twist"},
        topics.GOAL: {"geometry_msgs/msg/PoseStamped"},
        topics.EPISODE: {"std_msgs/msg/String"},
        topics.TRUTH: {"nav_msgs/msg/Odometry"},
    }
    steps = hard_bag.steps
    assert len(msgs[topics.CMD_VEL]) == steps
    assert len(msgs[topics.TRUTH]) == steps  # the ground truth at every control step
    assert len(msgs[topics.ODOM]) == 5 * steps  # 50 Hz odometry over 10 Hz control steps
    n_cam = len(msgs[topics.CAMERA_COMPRESSED])
    assert 1.5 * steps * 0.9 <= n_cam <= 1.5 * steps * 1.02  # 15 Hz, about 2% dropped
    assert n_cam == sum(r.camera_frames for r in hard_bag.runs)
    assert len(msgs[topics.GOAL]) == len(hard_bag.runs)
    assert len(msgs[topics.EPISODE]) == 2 * len(hard_bag.runs)

    for topic in (topics.CAMERA_COMPRESSED, topics.ODOM, topics.CMD_VEL):
        stamps = np.array([stamp_ns(m.decoded.header.stamp) if topic != topics.CMD_VEL else m.log_time_ns
                           for m in msgs[topic]])
        logs = np.array([m.log_time_ns for m in msgs[topic]])
        assert np.all(np.diff(stamps) > 0), f"{topic}: stamps not increasing"
        assert np.all(np.diff(logs) > 0), f"{topic}: log times not increasing"
        if topic != topics.CMD_VEL:
            latency_ms = (logs - stamps) / 1e6
            assert latency_ms.min() > 0 and latency_ms.max() < 100, topic
            assert latency_ms.std() > 0.1, f"{topic}: no latency jitter"
        # Rate inside runs: the median period, which gaps between runs and drops do not move.
        period = np.median(np.diff(stamps)) / 1e9
        hz = {topics.CAMERA_COMPRESSED: 15.0, topics.ODOM: 50.0, topics.CMD_VEL: 10.0}[topic]
        assert period == pytest.approx(1 / hz, rel=0.1), topic

    for m in msgs[topics.CAMERA_COMPRESSED][:20]:
        assert m.decoded.format == "jpeg"
        img = cv2.imdecode(np.frombuffer(bytes(m.decoded.data), np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape == (60, 80, 3)
    assert float(np.std(img)) > 5  # a rendered room, not a blank frame


def test_hard_bag_matches_ground_truth(hard_bag) -> None:
    msgs = read_all(hard_bag.path)
    events = [json.loads(m.decoded.data) for m in msgs[topics.EPISODE]]
    starts = [e for e in events if e["event"] == "start"]
    ends = [e for e in events if e["event"] == "end"]
    assert [e["episode"] for e in starts] == [r.episode for r in hard_bag.runs]
    for e, run in zip(starts, hard_bag.runs):
        assert e["level"] == "hard" and e["layout_seed"] == run.layout_seed and e["task"]
        assert e["goal"] == pytest.approx(list(run.goal))
    assert [e["success"] for e in ends] == [r.success for r in hard_bag.runs]
    for g, run in zip(msgs[topics.GOAL], hard_bag.runs):
        p = g.decoded.pose.position
        assert (p.x, p.y) == pytest.approx(run.goal)
        assert stamp_ns(g.decoded.header.stamp) == run.t_ns[0]

    t_ns = np.concatenate([r.t_ns for r in hard_bag.runs])
    pose = np.concatenate([r.pose for r in hard_bag.runs])
    cmd = np.concatenate([r.cmd for r in hard_bag.runs])
    twists = np.array([[m.decoded.linear.x, m.decoded.angular.z] for m in msgs[topics.CMD_VEL]])
    np.testing.assert_allclose(twists, cmd)
    assert np.all(cmd[:, 0] >= -0.5) and np.all(cmd[:, 0] <= 1.0) and np.all(np.abs(cmd[:, 1]) <= 1.5)
    # Odometry sampled at a control step's stamp is that step's true pose.
    odom = {stamp_ns(m.decoded.header.stamp): m.decoded.pose.pose for m in msgs[topics.ODOM]}
    at = np.array([[odom[t].position.x, odom[t].position.y, quaternion_yaw(odom[t].orientation)]
                   for t in t_ns])
    np.testing.assert_allclose(at[:, :2], pose[:, :2], atol=1e-9)
    np.testing.assert_allclose(np.cos(at[:, 2] - pose[:, 2]), 1.0, atol=1e-9)
    # Runs are apart by the configured gap, so splitting on silence finds them.
    gaps = [b.t_ns[0] - a.t_ns[-1] for a, b in zip(hard_bag.runs, hard_bag.runs[1:])]
    assert min(gaps) >= 5e9
    assert hard_bag.config_path.name == "go2_runs.mcap.config.yaml"
    assert yaml.safe_load(hard_bag.config_path.read_text())["level"] == "hard"


def test_the_robot_moves_and_the_runs_differ(hard_bag) -> None:
    for run in hard_bag.runs:
        travelled = np.linalg.norm(np.diff(run.pose[:, :2], axis=0), axis=1).sum()
        assert travelled > 1.0, f"run {run.episode} barely moved"
    assert len({r.layout_seed for r in hard_bag.runs}) == 2
    assert not np.allclose(hard_bag.runs[0].cmd[:20], hard_bag.runs[2].cmd[:20])


def test_directory_bag_raw_images_and_cli(tmp_path: Path) -> None:
    out = tmp_path / "bag_dir"
    rc = main(["simulate", "--level", "medium", "--runs", "2", "--max-run-seconds", "2", "--raw-image",
               "--image-width", "32", "--image-height", "24", "--out", str(out)])
    assert rc == 0
    assert (out / "metadata.yaml").is_file() and (out / "config.yaml").is_file()
    info = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["storage_identifier"] == "mcap"
    msgs = read_all(out)
    assert topics.CAMERA_COMPRESSED not in msgs
    img = msgs[topics.CAMERA_RAW][0].decoded
    assert (img.encoding, img.height, img.width, img.step, len(img.data)) == ("bgr8", 24, 32, 96, 24 * 32 * 3)
    assert len(msgs[topics.CMD_VEL]) == 2 * 20
    assert not list(tmp_path.glob(".*partial*"))


def test_bad_config_and_failed_recording_leave_nothing(tmp_path: Path, monkeypatch) -> None:
    with pytest.raises(LspeError, match="image_width"):
        simulate(SimConfig(out=tmp_path / "a.mcap", image_width=1000))
    with pytest.raises(LspeError, match="drop_prob"):
        simulate(SimConfig(out=tmp_path / "a.mcap", drop_prob=1.5))
    from lspe_offline.sim import world

    calls = {"n": 0}
    real = world.LayoutWorld.render_at

    def flaky(self, pose):
        calls["n"] += 1
        if calls["n"] > 10:
            raise RuntimeError("renderer died")
        return real(self, pose)

    monkeypatch.setattr(world.LayoutWorld, "render_at", flaky)
    with pytest.raises(RuntimeError):
        simulate(SimConfig(out=tmp_path / "b.mcap", runs=1, max_run_seconds=5), progress=False)
    assert list(tmp_path.iterdir()) == []


def test_sim_bag_fixture(sim_bag) -> None:
    assert sim_bag.path.is_file() and len(sim_bag.runs) == 3
    assert all(r.level == "easy" and len(r.t_ns) <= 200 for r in sim_bag.runs)
    assert any(r.success for r in sim_bag.runs), "no run of the shared fixture reaches its goal"


def test_runs_can_start_anywhere_in_one_building(tmp_path: Path) -> None:
    """starts="anywhere": any room, any heading, each run its own goal in another room; seeded."""
    import hashlib

    opts = {"level": "easy", "runs": 8, "seed": 3, "layouts": 1, "max_run_seconds": 2.0,
            "image_width": 32, "image_height": 32}
    result = simulate(SimConfig(out=tmp_path / "a.mcap", starts="anywhere", **opts), progress=False)
    lay = generate_layout("easy", result.runs[0].layout_seed)
    start_rooms = [lay.room_at(*r.pose[0, :2]) for r in result.runs]
    goal_rooms = [lay.room_at(*r.goal) for r in result.runs]
    assert len(set(start_rooms)) >= 3 and len(set(goal_rooms)) >= 3
    assert all(a != b for a, b in zip(start_rooms, goal_rooms))
    assert len({round(r.pose[0, 2], 6) for r in result.runs}) == 8
    for r, room in zip(result.runs, start_rooms):
        assert lay.rooms[room].contains(*r.pose[0, :2], margin=lay.inset - 1e-9)
    events = [json.loads(m.decoded.data) for m in read_all(result.path)[topics.EPISODE]]
    for e, r in zip([e for e in events if e["event"] == "start"], result.runs):
        assert e["start"] == pytest.approx(list(r.pose[0])) and e["goal"] == pytest.approx(list(r.goal))
    # The same config through the command line records the same bytes.
    flags = [x for k, v in opts.items() for x in (f"--{k.replace('_', '-')}", str(v))]
    assert main(["simulate", *flags, "--starts", "anywhere", "--out", str(tmp_path / "b.mcap")]) == 0
    digest = [hashlib.sha256((tmp_path / n).read_bytes()).hexdigest() for n in ("a.mcap", "b.mcap")]
    assert digest[0] == digest[1]
    # The default keeps every run at the layout's start, driving for the layout's goal.
    assert SimConfig().starts == "layout"
    layout_mode = simulate(SimConfig(out=tmp_path / "c.mcap", **opts), progress=False)
    for r in layout_mode.runs:
        assert np.all(np.abs(r.pose[0, :2] - np.array(lay.start[:2])) <= 0.3) and r.goal == lay.goal
    with pytest.raises(LspeError, match="starts"):
        simulate(SimConfig(out=tmp_path / "d.mcap", starts="nowhere"))


def test_wandering_avoids_the_goal_room_only_where_runs_share_it() -> None:
    from lspe_offline.sim.behaviour import Operator

    lay = generate_layout("medium", 4)
    for avoid in (True, False):
        op = Operator(lay, np.array(lay.goal), np.random.default_rng(0), to_goal=False,
                      avoid_goal_room=avoid)
        here = np.array(lay.rooms[lay.goal_room].center + (0.0,))
        visited = {op._wander_room(np.array(lay.rooms[r].center + (0.0,))) for r in range(len(lay.rooms))
                   for _ in range(30)} | {op._wander_room(here) for _ in range(30)}
        assert (lay.goal_room in visited) != avoid
        assert len(visited) >= len(lay.rooms) - 1


# --- layouts ------------------------------------------------------------------------------


def test_layouts_are_reproducible_from_their_seed() -> None:
    for level in ("easy", "medium", "hard"):
        a, b, c = generate_layout(level, 7), generate_layout(level, 7), generate_layout(level, 8)
        assert a == b
        assert a != c
        np.testing.assert_array_equal(a.floor_plan(10)[0], b.floor_plan(10)[0])
        assert len({r.wall_texture for r in a.rooms}) == len(a.rooms)  # each room its own texture


def test_levels_differ_in_rooms_doors_and_path_length() -> None:
    stats = {}
    for level in ("easy", "medium", "hard"):
        lays = [generate_layout(level, s) for s in range(12)]
        stats[level] = (np.mean([len(x.rooms) for x in lays]), np.mean([x.door_widths.mean() for x in lays]),
                        np.mean([x.goal_distance for x in lays]), np.mean([len(x.distractors) for x in lays]))
        assert all(x.goal_room != x.start_room for x in lays)
        assert all(len(x.doors) >= len(x.rooms) - 1 for x in lays)  # a spanning tree at least
    (re, de, le, oe), (rm, dm, lm, om), (rh, dh, lh, oh) = stats["easy"], stats["medium"], stats["hard"]
    assert re == 4 and rm == 6 and rh >= 9
    assert de > dm + 0.2 and dm > dh + 0.15
    assert le < lm < lh and lh > 1.4 * le
    assert oe == 0 and oh > om > 0


def test_shortest_path_and_floor_plan() -> None:
    lay = generate_layout("hard", 3)
    path = lay.shortest_path(lay.start[:2], lay.goal)
    np.testing.assert_allclose(path[0], lay.start[:2])
    np.testing.assert_allclose(path[-1], lay.goal)
    length = lay.shortest_path_length(lay.start[:2], lay.goal)
    assert length >= math.dist(lay.start[:2], lay.goal)
    assert lay.shortest_path_length(lay.goal, lay.start[:2]) == pytest.approx(length)
    # Every waypoint keeps the inset from its room's walls.
    for p in path:
        room = lay.rooms[lay.room_at(*p)]
        assert room.contains(p[0], p[1], margin=lay.inset - 1e-9)
    img, tf = lay.floor_plan(px_per_m=20)
    x0, _y0, x1, _y1 = lay.bounds
    assert img.dtype == np.uint8 and img.shape[2] == 3
    assert img.shape[1] == pytest.approx((x1 - x0 + 1.0) * 20, abs=2)
    col, row = np.round(tf.to_pixel(np.array(lay.goal))).astype(int)
    assert tuple(img[row, col]) == (220, 40, 40)
    np.testing.assert_allclose(tf.matrix @ np.array([*lay.goal, 1.0]), tf.to_pixel(np.array(lay.goal)))


# --- the environment ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def env():
    e = NavEnv(level="easy", layout_seed=2, max_episode_steps=400)
    yield e
    e.close()


def test_env_spaces_reset_and_step(env) -> None:
    obs, info = env.reset(seed=0)
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8 and env.observation_space.contains(obs)
    np.testing.assert_allclose(env.action_space.low, [-0.5, -1.5])
    np.testing.assert_allclose(env.action_space.high, [1.0, 1.5])
    assert set(info) >= {"pose", "goal", "success", "collision", "layout_seed", "level"}
    assert info["pose"].dtype == np.float32 and info["pose"].shape == (3,) and info["goal"].shape == (2,)
    assert (info["layout_seed"], info["level"]) == (2, "easy")
    obs2, reward, terminated, truncated, info2 = env.step(np.array([1.0, 0.0], np.float32))
    assert obs2.shape == obs.shape and reward == 0.0 and not terminated and not truncated
    assert math.dist(info2["pose"][:2], info["pose"][:2]) == pytest.approx(0.1, abs=1e-5)
    _, _, _, _, info3 = env.step(np.array([5.0, 9.0]))  # clipped to the Go2's limits
    assert info3["pose"][2] - info2["pose"][2] == pytest.approx(0.15, abs=1e-5)
    assert not np.array_equal(obs, obs2)
    env.reset(options={"level": "medium", "layout_seed": 5})
    assert env.unwrapped.layout.level == "medium" and len(env.unwrapped.layout.rooms) == 6


def test_driving_into_a_wall_collides_and_stops(env) -> None:
    env.reset(options={"level": "easy", "layout_seed": 2})
    lay = env.unwrapped.layout
    room = max(lay.rooms, key=lambda r: r.x1)  # its east wall is an outer wall, without doors
    cy = room.y0 + (room.y1 - room.y0) / 2
    env.reset(options={"level": "easy", "layout_seed": 2, "start": (room.x1 - 1.5, cy, 0.0)})
    hits = 0
    for _ in range(30):
        _, _, _, _, info = env.step(np.array([1.0, 0.0]))
        hits += info["collision"]
        assert info["pose"][0] <= room.x1 - AGENT_RADIUS + 1e-6
    assert hits > 10 and info["collisions"] == hits
    assert info["pose"][0] > room.x1 - AGENT_RADIUS - 0.11  # it got right up to the wall


@pytest.mark.parametrize("level,seed", [("easy", 2), ("hard", 3)])
def test_oracle_on_the_shortest_path_reaches_the_goal(env, level: str, seed: int) -> None:
    _, info = env.reset(options={"level": level, "layout_seed": seed})
    lay = env.unwrapped.layout
    oracle = follow_path(lay, info["pose"], info["goal"])
    travelled, steps = 0.0, 0
    for steps in range(1, 400):
        prev = info["pose"]
        _obs, reward, terminated, truncated, info = env.step(oracle.command(info["pose"]))
        travelled += math.dist(prev[:2], info["pose"][:2])
        assert not info["collision"], f"oracle hit something at {info['pose']}"
        if terminated or truncated:
            break
    assert terminated and info["success"] and reward == 1.0
    assert travelled <= 1.15 * lay.goal_distance


def test_gymnasium_make() -> None:
    env = gym.make(ENV_ID, level="hard", layout_seed=4, width=48, height=32)
    obs, _info = env.reset(seed=1)
    assert obs.shape == (32, 48, 3) and env.unwrapped.layout.level == "hard"
    assert len(env.unwrapped.layout.distractors) > 0
    env.close()


def test_fast_paths_match_what_they_replace() -> None:
    """The vectorised collision test and the bulk CDR float64 packing give MiniWorld's and mcap-ros2's
    answers."""
    from mcap_ros2._dynamic import serialize_dynamic

    from lspe_offline.bags.messages import DEFINITIONS
    from lspe_offline.sim.recorder import _odometry, bulk_float64_arrays
    from lspe_offline.sim.world import LayoutWorld

    lay = generate_layout("hard", 3)
    world = LayoutWorld(lay, 32, 32)
    x0, y0, x1, y1 = lay.bounds
    pts = np.random.default_rng(0).uniform([x0 - 1, y0 - 1], [x1 + 1, y1 + 1], size=(1500, 2))
    ours = np.array([world.blocked(x, y) for x, y in pts])
    theirs = np.array([bool(world.intersect(world.agent, np.array([x, 0.0, -y]), AGENT_RADIUS))
                       for x, y in pts])
    np.testing.assert_array_equal(ours, theirs)
    assert 0.05 < ours.mean() < 0.95
    world.close()

    odom_type = "nav_msgs/msg/Odometry"
    encode = serialize_dynamic(odom_type, DEFINITIONS[odom_type])[odom_type]
    msg = _odometry(1_717_200_000_123_456_789, np.array([1.5, -2.25, 0.3]), (0.5, -0.1))
    msg["pose"]["covariance"] = [0.01 * i for i in range(36)]
    reference = encode(msg)
    with bulk_float64_arrays():
        fast = encode(msg)
    assert fast == reference and encode(msg) == reference
