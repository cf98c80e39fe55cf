"""Closed-loop evaluation: metric maths, scripted policies of known outcome, pictures, any-env support."""

from __future__ import annotations

import dataclasses
import json
import math

import cv2
import gymnasium as gym
import numpy as np
import pytest
from lspe_offline_cli.main import main

from lspe_offline.errors import LspeError
from lspe_offline.evaluation.metrics import (
    CoverageGrid,
    densify,
    episode_result,
    path_length,
    spl,
    summarize,
)
from lspe_offline.evaluation.plots import bar_chart, frame_strip, learning_curve
from lspe_offline.evaluation.rollout import (
    EVAL_SEED_BASE,
    EvaluateConfig,
    body_velocity,
    evaluate,
    goal_in_robot_frame,
    heldout_layout_seeds,
    measured_on,
    rollout,
)

# --- maths ------------------------------------------------------------------------------


def test_spl_is_success_times_shortest_over_driven():
    assert spl(True, 5.0, 10.0) == pytest.approx(0.5)
    assert spl(True, 5.0, 5.0) == pytest.approx(1.0)
    # Driving less than the shortest path (it is measured between waypoints) cannot beat 1.
    assert spl(True, 5.0, 4.0) == pytest.approx(1.0)
    assert spl(False, 5.0, 5.0) == 0.0
    assert spl(True, 0.0, 3.0) == 1.0


def test_path_length_and_densify():
    xy = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 0.0]])
    assert path_length(xy) == pytest.approx(9.0)
    assert path_length(xy[:1]) == 0.0
    dense = densify(xy, 0.5)
    assert np.allclose(dense[0], xy[0]) and np.allclose(dense[-1], xy[-1])
    assert np.linalg.norm(np.diff(dense, axis=0), axis=1).max() <= 0.5 + 1e-9
    assert path_length(dense) == pytest.approx(9.0)


def test_coverage_counts_free_cells_crossed_even_in_one_jump():
    free = np.ones((4, 4), dtype=bool)
    free[3, :] = False  # a wall row: never in the denominator, never counted
    grid = CoverageGrid.from_mask(free, origin=(0.0, 0.0), cell=1.0)
    # One straight jump across row 0 (y = 0.5) from x = 0.2 to x = 3.8: four cells.
    assert grid.coverage(np.array([[0.2, 0.5], [3.8, 0.5]])) == pytest.approx(4 / 12)
    # Points outside the grid and on non-free cells add nothing.
    assert grid.coverage(np.array([[-5.0, -5.0], [0.5, 3.5]])) == pytest.approx(0.0)
    assert grid.visits(np.array([[0.5, 0.5], [0.5, 0.5]]))[0, 0] == 2


def test_pose_grid_of_an_unknown_floor_is_the_union_of_visits():
    a = np.array([[0.1, 0.1], [1.9, 0.1]])
    b = np.array([[0.1, 0.1], [0.1, 1.9]])
    grid = CoverageGrid.around([a, b], cell=1.0)
    assert grid.free.sum() == 3
    assert grid.coverage(a) == pytest.approx(2 / 3)


def test_summary_means_and_steps_to_goal_over_successes_only():
    grid = CoverageGrid.from_mask(np.ones((2, 2), bool), (0.0, 0.0), 1.0)
    ok = episode_result(0, 1, True, np.array([[0.5, 0.5], [1.5, 0.5]]), 1.0, 0, grid, steps=10)
    bad = episode_result(1, 2, False, np.array([[0.5, 0.5], [0.5, 0.5]]), 1.0, 3, grid, steps=30)
    s = summarize([ok, bad])
    assert s["success_rate"] == 0.5
    assert s["spl"] == pytest.approx(0.5)
    assert s["steps_to_goal"] == 10
    assert s["collisions"] == pytest.approx(1.5)
    assert s["collision_rate"] == pytest.approx(3 / 40)
    assert s["coverage"] == pytest.approx((0.5 + 0.25) / 2)
    assert summarize([bad])["steps_to_goal"] is None
    assert s["success_by_doors"] == {}  # no episode knows its doors


def test_success_by_doors_buckets_only_the_door_counts_that_occur():
    grid = CoverageGrid.from_mask(np.ones((2, 2), bool), (0.0, 0.0), 1.0)
    xy = np.array([[0.5, 0.5], [1.5, 0.5]])
    eps = [episode_result(i, 0, ok, xy, 1.0, 0, grid, steps=5, doors=d, max_steps=50)
           for i, (ok, d) in enumerate([(True, 0), (False, 1), (True, 1), (True, 1), (False, 3), (True, 5)])]
    by = summarize(eps)["success_by_doors"]
    assert list(by) == ["0", "1", "3+"]
    assert by["0"] == {"episodes": 1, "success_rate": 1.0}
    assert by["1"] == {"episodes": 3, "success_rate": pytest.approx(2 / 3)}
    assert by["3+"] == {"episodes": 2, "success_rate": 0.5}
    assert eps[0].to_dict()["doors"] == 0 and eps[0].to_dict()["max_steps"] == 50


def test_goal_in_robot_frame_and_body_velocity():
    # Facing north (+y), a goal 2 m north is 2 m ahead; one 1 m east is 1 m to the right.
    pose = np.array([1.0, 1.0, math.pi / 2])
    assert np.allclose(goal_in_robot_frame(pose, np.array([1.0, 3.0])), [2.0, 0.0], atol=1e-6)
    assert np.allclose(goal_in_robot_frame(pose, np.array([2.0, 1.0])), [0.0, -1.0], atol=1e-6)
    # Driving 0.05 m forward while turning 0.1 rad in 0.1 s: vx 0.5, wz 1.0 (across the ±π wrap too).
    prev = np.array([0.0, 0.0, math.pi - 0.05])
    now = np.array([0.05 * math.cos(math.pi), 0.05 * math.sin(math.pi), -math.pi + 0.05])
    assert np.allclose(body_velocity(prev, now, 0.1), [0.5, 1.0], atol=1e-3)


def test_heldout_layouts_never_meet_training_layouts():
    from lspe_offline.sim.recorder import SimConfig, layout_seeds

    held = heldout_layout_seeds(3, 50)
    assert len(set(held)) == 50 and min(held) >= EVAL_SEED_BASE
    assert set(held).isdisjoint(heldout_layout_seeds(4, 50))
    for seed in range(5):
        assert max(layout_seeds(SimConfig(seed=seed, layouts=64))) < EVAL_SEED_BASE


# --- closed loop on the simulator ---------------------------------------------------------


def test_oracle_reaches_easy_goals_with_spl_near_one(tmp_path):
    cfg = EvaluateConfig(policy="scripted:oracle", level="easy", episodes=3, seed=0, out=tmp_path,
                         image_size=32, num_envs=3, progress=False)
    evaluation, paths = evaluate(cfg)
    s = evaluation.summary
    assert s["success_rate"] == 1.0
    assert s["spl"] > 0.95
    assert s["collisions"] == 0
    assert 0.0 < s["coverage"] < 0.5
    assert s["steps_to_goal"] < cfg.max_steps

    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["summary"]["success_rate"] == 1.0
    assert len(metrics["episodes"]) == 3
    assert min(metrics["layout_seeds"]) >= EVAL_SEED_BASE
    # The held-out protocol: each layout's own start and goal, the doors between their rooms.
    assert metrics["protocol"] == "heldout"
    for ep, row, pair in zip(evaluation.episodes, metrics["episodes"], metrics["pairs"]):
        lay = ep.layout
        assert row["doors"] == pair["doors"] == lay.room_hops(lay.start_room)[lay.goal_room] >= 1
        assert row["max_steps"] == pair["max_steps"] == cfg.max_steps
        assert pair["goal"] == pytest.approx(list(lay.goal)) and pair["start"] == pytest.approx(list(lay.start))
    assert sum(r["episodes"] for r in s["success_by_doors"].values()) == 3
    picture = cv2.imread(str(paths["paths"]))
    assert paths["paths"].name == "paths.png" and picture is not None and picture.shape[1] > 3 * 200
    assert (tmp_path / "config.yaml").is_file()
    heat = cv2.imread(str(paths["heatmap"]))
    assert heat is not None and heat.shape[0] > 100 and heat.shape[1] > 3 * 100
    frames = cv2.imread(str(paths["frames"]))
    # 8 frames of 32 px enlarged 3x to reach 96 px, 2 px gaps between them; a heading band above
    # (which episode) and a caption band beneath (each frame's step).
    assert frames.shape == (22 + 96 + 18, 8 * 96 + 7 * 2, 3)
    assert not list(tmp_path.glob(".*tmp*"))


def test_still_policy_fails_and_covers_almost_nothing(tmp_path):
    cfg = EvaluateConfig(policy="scripted:still", level="easy", episodes=2, out=tmp_path,
                         image_size=32, max_steps=20, progress=False)
    s = rollout(cfg).summary
    assert s["success_rate"] == 0.0 and s["spl"] == 0.0
    assert s["steps_to_goal"] is None
    assert s["path_length"] == 0.0
    assert s["coverage"] < 0.02


def test_random_policy_is_seeded(tmp_path):
    cfg = EvaluateConfig(policy="scripted:random", level="easy", episodes=1, out=tmp_path,
                         image_size=32, max_steps=25, progress=False)
    a, b = rollout(cfg), rollout(cfg)
    assert np.allclose(a.episodes[0].xy, b.episodes[0].xy)
    assert a.summary["path_length"] > 0


# --- any Gymnasium environment -------------------------------------------------------------


class PointEnv(gym.Env):
    """A point robot on an open plane: RGB noise for eyes, pose and goal in info."""

    def __init__(self, size: int = 16):
        self.observation_space = gym.spaces.Box(0, 255, (size, size, 3), np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.size = size
        self.dt = 0.1

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pose = np.zeros(3)
        self.goal = np.array([1.0, 0.0])
        return self._obs(), self._info()

    def step(self, action):
        vx, wz = float(action[0]), float(action[1])
        self.pose = self.pose + np.array([vx * math.cos(self.pose[2]) * self.dt,
                                          vx * math.sin(self.pose[2]) * self.dt, wz * self.dt])
        success = bool(np.linalg.norm(self.pose[:2] - self.goal) < 0.2)
        return self._obs(), float(success), success, False, self._info() | {"success": success}

    def _obs(self):
        return self.np_random.integers(0, 255, (self.size, self.size, 3), dtype=np.uint8)

    def _info(self):
        return {"pose": self.pose.copy(), "goal": self.goal.copy()}


def test_any_env_with_pose_and_goal_in_info(tmp_path):
    cfg = EvaluateConfig(policy="scripted:random", env=f"{__name__}:PointEnv", env_kwargs={"size": 16},
                         episodes=3, num_envs=2, max_steps=40, out=tmp_path, image_size=16,
                         progress=False)
    evaluation, paths = evaluate(cfg)
    assert evaluation.summary["episodes"] == 3
    assert 0.0 < evaluation.summary["coverage"] <= 1.0
    assert paths["heatmap"].is_file() and paths["frames"].is_file()
    assert json.loads(paths["metrics"].read_text())["env"] == cfg.env
    with pytest.raises(LspeError, match="layout"):
        rollout(EvaluateConfig(policy="scripted:oracle", env=cfg.env, episodes=1, out=tmp_path,
                               progress=False))


def test_greedy_reference_drives_straight_to_an_open_goal(tmp_path):
    """scripted:greedy steers by the goal vector alone: on an open plane it reaches the goal."""
    env = f"{__name__}:PointEnv"
    s = rollout(EvaluateConfig(policy="scripted:greedy", env=env, episodes=2, out=tmp_path,
                               max_steps=60, progress=False)).summary
    assert s["success_rate"] == 1.0
    assert s["spl"] > 0.8
    still = rollout(EvaluateConfig(policy="scripted:still", env=env, episodes=1, out=tmp_path / "still",
                                   max_steps=60, progress=False)).summary
    assert still["success_rate"] == 0.0


def test_bad_inputs_are_one_line_errors(tmp_path, capsys):
    assert main(["evaluate", "--policy", "scripted:teleport", "--out", str(tmp_path)]) == 2
    assert "scripted:oracle" in capsys.readouterr().err
    assert main(["evaluate", "--policy", str(tmp_path / "missing"), "--out", str(tmp_path)]) == 2
    assert main(["evaluate", "--env", "no_such_module:Env", "--policy", "scripted:still",
                 "--out", str(tmp_path)]) == 2
    with pytest.raises(LspeError, match="episodes"):
        rollout(EvaluateConfig(episodes=0, out=tmp_path))


# --- pictures -----------------------------------------------------------------------------


def test_frame_strip_bars_and_curves_are_written(tmp_path):
    frames = [np.full((64, 64, 3), i * 20, np.uint8) for i in range(5)]
    strip = cv2.imread(str(frame_strip(frames, tmp_path / "f.png", count=8)))
    assert strip.shape == (128, 5 * 128 + 4 * 2, 3)
    table = {"LSPE": {"easy": (0.9, 0.1), "hard": (0.5, 0.2)}, "RND": {"easy": (0.6, 0.1)}}
    assert cv2.imread(str(bar_chart(table, tmp_path / "bars.png"))) is not None
    curves = {"easy": {"LSPE": [(0, 0.1, 0.0), (100, 0.5, 0.1)], "RND": [(100, 0.2, 0.05)]}}
    assert cv2.imread(str(learning_curve(curves, tmp_path / "curve.png"))) is not None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bars.png", "curve.png", "f.png"]


def test_pictures_and_tables_say_what_they_were_measured_on():
    """The words come from the config: its protocol, and the odometry and day where it has them."""
    from types import SimpleNamespace

    assert measured_on(EvaluateConfig()) == "held-out protocol: floor plans never recorded · go2 odometry"
    target = EvaluateConfig(protocol="target", layouts_of="bags", odometry="go2")
    assert measured_on(target) == "target protocol: new start/goal pairs in the recorded building · go2 odometry"
    assert "sanity row" in measured_on(EvaluateConfig(layouts_of="bags"))
    later = SimpleNamespace(protocol="target", odometry="go2", odometry_origin="session", deploy_day="same",
                            appearance="varied")
    assert measured_on(later) == ("target protocol: new start/goal pairs in the recorded building · go2 "
                                  "odometry (origin per session) · recorded days varied · deployment day: same")
    assert measured_on(EvaluateConfig(deploy_day="changed")).endswith("go2 odometry · deployment day: changed")
    assert measured_on(SimpleNamespace(protocol="heldout", odometry="exact")).endswith("· exact odometry")


def test_layouts_of_a_simulated_bag_replays_its_training_layouts(tmp_path):
    from lspe_offline.evaluation.rollout import recorded_layout_seeds
    from lspe_offline.sim import SimConfig, simulate
    from lspe_offline.sim.recorder import layout_seeds

    sim_cfg = SimConfig(level="easy", runs=3, seed=11, layouts=2, out=tmp_path / "runs.mcap",
                        max_run_seconds=2.0, image_width=32, image_height=32)
    simulate(sim_cfg, progress=False)
    trained_in = layout_seeds(sim_cfg)
    assert recorded_layout_seeds(sim_cfg.out, "easy", 5) == [trained_in[i % 2] for i in range(5)]
    cfg = EvaluateConfig(policy="scripted:oracle", level="easy", episodes=2, out=tmp_path / "ev",
                         image_size=32, num_envs=2, layouts_of=str(sim_cfg.out), progress=False)
    evaluate(cfg)
    metrics = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert metrics["layout_seeds"] == trained_in and metrics["layouts"].startswith("recorded in")
    assert metrics["summary"]["success_rate"] == 1.0
    with pytest.raises(LspeError, match="its runs are easy layouts; pass --level easy"):
        recorded_layout_seeds(sim_cfg.out, "hard", 2)
    # A robot's bag has episode markers but no simulator layouts.
    from lspe_offline.bags.topics import EPISODE
    from lspe_offline.bags.writer import BagWriter

    robot = tmp_path / "robot.mcap"
    with BagWriter(robot) as w:
        w.write(EPISODE, "std_msgs/msg/String", {"data": json.dumps({"event": "start", "episode": 0})},
                log_time_ns=1_000_000_000)
    with pytest.raises(LspeError, match="robot.mcap: no simulator layout seeds"):
        recorded_layout_seeds(robot, "easy", 2)


class FarPointEnv(PointEnv):
    """PointEnv with its goal a few metres off, so that the odometry drifts on the way."""

    def reset(self, *, seed=None, options=None):
        obs, _ = super().reset(seed=seed, options=options)
        self.goal = np.array([4.0, 2.5])
        return obs, self._info()


class GoalRecorder:
    """scripted:greedy that also keeps what it was given each step, and the truth beside it."""

    name = "goal recorder"

    def __init__(self):
        from lspe_offline.evaluation.scripted import GreedyAgent

        self.greedy = GreedyAgent(0)
        self.seen: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def begin(self, slot, env, info):
        self.greedy.begin(slot, env, info)

    def act(self, slots, images, goals, states, infos):
        self.seen.append((np.array(goals[0], np.float64), np.array(infos[0]["pose"], np.float64),
                          np.array(infos[0]["goal"], np.float64)))
        return self.greedy.act(slots, images, goals, states, infos)


def test_the_goal_is_carried_by_the_robots_drifting_odometry_never_read_from_the_truth(tmp_path):
    """With go2 odometry the goal the policy is given is the start's goal carried by the simulated
    odometry (reproduced here from its seed), not the truth, which it leaves by the drift."""
    from lspe_offline.evaluation.rollout import ODOMETRY_TAG
    from lspe_offline.sim.odometry import Odometer

    cfg = EvaluateConfig(env=f"{__name__}:FarPointEnv", episodes=1, num_envs=1, max_steps=80, out=tmp_path,
                         odometry="go2", odom_scale_error=0.05, odom_gyro_bias=10.0, seed=4,
                         progress=False)
    agent = GoalRecorder()
    summary = rollout(cfg, agent).summary
    given = np.array([g for g, _, _ in agent.seen])
    truth = np.array([goal_in_robot_frame(p, goal) for _, p, goal in agent.seen])
    assert len(given) > 20
    assert np.allclose(given[0], truth[0], atol=1e-6)  # given once, at the start, in the robot's frame
    gap = np.linalg.norm(given - truth, axis=1)
    assert gap[-1] > 0.01 and gap[-1] < 1.0  # the drift of a few metres driven, not a jump
    odometer = Odometer(cfg, np.random.default_rng(np.random.SeedSequence([cfg.seed, 0, ODOMETRY_TAG])))
    odom = odometer.start_run(agent.seen[0][1])
    odom_goal = odometer.to_odom(agent.seen[0][2])
    expected = [goal_in_robot_frame(odom, odom_goal)]
    for _, pose, _ in agent.seen[1:]:
        expected.append(goal_in_robot_frame(odometer.step(pose, 0.1), odom_goal))
    assert np.allclose(given, np.array(expected), atol=1e-5)
    assert summary["odometry"] == "go2" and summary["goal_drift_m"]["max"] > 0.01

    exact = GoalRecorder()
    rollout(dataclasses.replace(cfg, odometry="exact"), exact)
    assert np.allclose([g for g, _, _ in exact.seen],
                       [goal_in_robot_frame(p, goal) for _, p, goal in exact.seen], atol=1e-6)
