"""A building's day: varied recordings change pixels only; people are obstacles; a changed day looks changed."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from lspe_offline.errors import LspeError
from lspe_offline.evaluation.rollout import EvaluateConfig, deployment_day_of, rollout
from lspe_offline.sim import appearance as A
from lspe_offline.sim.env import NavEnv
from lspe_offline.sim.layout import generate_layout
from lspe_offline.sim.recorder import SimConfig, simulate


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as fh:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(fh).iter_messages()]


def test_a_varied_recording_changes_the_frames_but_not_the_poses_commands_or_timestamps(tmp_path):
    runs = {}
    for look in ("fixed", "varied"):
        cfg = SimConfig(level="medium", seed=4, runs=3, max_run_seconds=12, image_width=32, image_height=32,
                        starts="anywhere", odometry="go2", odometry_origin="run", appearance=look,
                        out=tmp_path / f"{look}.mcap")
        runs[look] = (simulate(cfg, progress=False), _messages(cfg.out))
    (fixed, fixed_msgs), (varied, varied_msgs) = runs["fixed"], runs["varied"]
    for a, b in zip(fixed.runs, varied.runs, strict=True):
        assert np.array_equal(a.pose, b.pose) and np.array_equal(a.cmd, b.cmd)
        assert np.array_equal(a.t_ns, b.t_ns) and a.collisions == b.collisions
    # Every message at the same log time on the same topic; only the camera's bytes (and the
    # episode marker, which says what the day was) differ.
    assert [(t, lt) for t, lt, _ in fixed_msgs] == [(t, lt) for t, lt, _ in varied_msgs]
    differ = {t for (t, _, x), (_, _, y) in zip(fixed_msgs, varied_msgs) if x != y}
    assert differ == {"/camera/image_raw/compressed", "/lspe/episode"}
    frames = [(x, y) for (t, _, x), (_, _, y) in zip(fixed_msgs, varied_msgs) if t.startswith("/camera")]
    assert sum(x != y for x, y in frames) > 0.9 * len(frames)


def _standing_person(at: tuple[float, float]) -> A.Walker:
    return A.Walker(np.array([at, at]), speed=0.0)


def test_a_person_is_an_obstacle_the_robot_collides_with():
    env = NavEnv(level="easy", layout_seed=3, width=32, height=32)
    env.reset(seed=0)
    room = env.layout.rooms[0]  # every easy room is at least 4 m wide: 1 m in, facing east
    start = np.array([room.x0 + 1.0, room.center[1], 0.0])
    ahead = (start[0] + 1.2, start[1])

    def collisions(day) -> int:
        env.reset(seed=0, options={"day": day, "start": start})
        hits = 0
        for _ in range(15):  # 1.5 m at 1 m/s, straight ahead
            hits += env.step(np.array([1.0, 0.0]))[4]["collision"]
        return hits

    # The floor ahead is free without the person (the test would pass vacuously if it were not).
    assert collisions(None) == 0
    person = A.Day(people=[_standing_person(ahead)], solid_people=True, kind="test")
    assert collisions(person) > 0
    # A recording's person steps aside for the robot instead.
    assert collisions(dataclasses.replace(person, people=[_standing_person(ahead)], solid_people=False)) == 0
    env.close()


def test_a_walking_person_waits_for_the_robot_instead_of_walking_into_it():
    w = A.Walker(np.array([[0.0, 0.0], [4.0, 0.0]]), speed=1.0)
    w.advance(0.5, np.array([2.0, 0.0, 0.0]))
    assert w.travelled == pytest.approx(0.5)
    w.travelled = 1.2
    w.advance(0.5, np.array([2.0, 0.0, 0.0]))  # 1.7 m would be within the clearance of the robot at 2 m
    assert w.travelled == pytest.approx(1.2)
    w.advance(0.5, None)
    assert w.travelled == pytest.approx(1.7)
    # To and fro along the route.
    assert np.allclose(w.position_at(4.0 + 1.0), [3.0, 0.0]) and np.allclose(w.position_at(8.5), [0.5, 0.0])


def test_a_person_kept_waiting_by_the_robot_turns_back_after_their_patience():
    w = A.Walker(np.array([[0.0, 0.0], [4.0, 0.0]]), speed=1.0)
    w.travelled = 1.3  # 0.7 m from the robot; one more step would be within the clearance
    robot = np.array([2.0, 0.0, 0.0])  # stands in the way for good
    steps = int(round(A.PATIENCE / 0.1))
    for _ in range(steps - 1):
        w.advance(0.1, robot)
    assert np.allclose(w.position, [1.3, 0.0]) and w.waited == pytest.approx(A.PATIENCE - 0.1)
    w.advance(0.1, robot)  # patience spent: they turn and walk back toward the route's start
    assert np.allclose(w.position, [1.2, 0.0]) and w.waited == 0.0
    for _ in range(5):
        w.advance(0.1, robot)
    assert np.allclose(w.position, [0.7, 0.0])
    assert abs(abs(w.heading()) - np.pi) < 1e-6  # facing west, the way they now walk
    # Waiting is counted per encounter: a robot that went off (beyond the yield radius) starts it anew.
    w2 = A.Walker(np.array([[0.0, 0.0], [4.0, 0.0]]), speed=1.0)
    w2.travelled = 1.3
    for _ in range(steps - 1):
        w2.advance(0.1, robot)
    w2.advance(0.1, np.array([9.0, 0.0, 0.0]))
    assert w2.waited == 0.0 and np.allclose(w2.position, [1.4, 0.0])


def test_a_deployment_day_of_renders_differently_from_the_same_day_for_the_same_pair():
    layout = generate_layout("easy", 11)
    start, goal = np.array(layout.start), np.array(layout.goal)
    cfg = EvaluateConfig(level="easy", seed=2, deploy_day="changed")
    day = deployment_day_of(cfg, 0, layout.seed, None)
    env = NavEnv(level="easy", layout_seed=layout.seed, width=32, height=32)
    same, info_same = env.reset(seed=0, options={"start": start, "goal": goal})
    changed, info_changed = env.reset(seed=0, options={"start": start, "goal": goal, "day": day})
    assert np.array_equal(info_same["pose"], info_changed["pose"])
    assert np.abs(same.astype(int) - changed.astype(int)).mean() > 3.0
    # Darker on even episodes, brighter on odd ones, outside every recorded day's light.
    darker, brighter = day, deployment_day_of(cfg, 1, layout.seed, None)
    assert darker.kind == "darker" and max(darker.light.diffuse) < A.RECORDED_DIFFUSE[0]
    assert brighter.kind == "brighter" and min(brighter.light.diffuse) > A.RECORDED_DIFFUSE[1]
    # People keep off the start and the goal; seeded: the same episode gets the same day.
    for w in darker.people:
        assert A._far_from(w.route, [start[:2], goal], 1.0)
    # A same day repeats the recording's kind: nothing after a fixed one, a recorded-like day after a
    # varied one (through the bag's JPEG).
    assert deployment_day_of(dataclasses.replace(cfg, deploy_day="same"), 0, layout.seed, None) is None
    like = deployment_day_of(dataclasses.replace(cfg, deploy_day="same", appearance="varied"), 0, layout.seed, None)
    assert like.kind == "recorded" and like.jpeg == A.JPEG_QUALITY and not like.solid_people
    assert A.RECORDED_DIFFUSE[0] - A.TINT <= min(like.light.diffuse) <= A.RECORDED_DIFFUSE[1] + A.TINT
    again = deployment_day_of(cfg, 0, layout.seed, None)
    assert again.light == darker.light and [w.route.tolist() for w in again.people] == \
        [w.route.tolist() for w in darker.people]
    env.close()


def test_evaluate_on_a_deployment_day_of_runs_closed_loop_and_says_so():
    cfg = EvaluateConfig(policy="scripted:oracle", level="easy", episodes=2, num_envs=2, max_steps=300,
                         image_size=32, progress=False, odometry="exact")
    same = rollout(cfg)
    changed = rollout(dataclasses.replace(cfg, deploy_day="changed"))
    assert same.summary["deploy_day"] == "same" and changed.summary["deploy_day"] == "changed"
    first_same, first_changed = same.episodes[0].frames[0], changed.episodes[0].frames[0]
    assert not np.array_equal(first_same, first_changed)
    with pytest.raises(LspeError, match="deploy_day"):
        rollout(dataclasses.replace(cfg, deploy_day="tuesday"))


def test_recorded_days_keep_to_the_recorded_range_and_moved_boxes_keep_off_the_path():
    layout = generate_layout("hard", 7)
    assert layout.distractors
    rng = np.random.default_rng(0)
    path = np.array([[d.x, d.y] for d in layout.distractors[:2]])  # the run drove past two boxes
    for _ in range(10):
        day = A.recording_day(layout, rng, path, np.array(layout.goal), seed=1)
        assert A.RECORDED_DIFFUSE[0] - A.TINT <= min(day.light.diffuse)
        assert max(day.light.diffuse) <= A.RECORDED_DIFFUSE[1] + A.TINT
        assert day.boxes[0] == layout.distractors[0] and day.boxes[1] == layout.distractors[1]
        assert not day.solid_people and len(day.people) <= A.people_count(layout)
    moved = A.moved_boxes(layout, rng, (0.3, 0.6))
    assert sum(b != o for b, o in zip(moved, layout.distractors)) > len(layout.distractors) // 2
    with pytest.raises(LspeError, match="appearance"):
        simulate(SimConfig(appearance="sometimes", out=Path("/nonexistent/x.mcap")), progress=False)
