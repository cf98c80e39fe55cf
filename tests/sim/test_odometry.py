"""The simulated robot's odometry: exact is the truth; go2 drifts, creeps standing still, restarts per run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from lspe_offline.bags.messages import quaternion_yaw
from lspe_offline.bags.reader import BagReader
from lspe_offline.bags.topics import EPISODE, GOAL, ODOM, TRUTH
from lspe_offline.errors import LspeError
from lspe_offline.se2 import compose, inverse, relative
from lspe_offline.sim.odometry import Odometer, OdometryConfig


def drive(odometer: Odometer, start: np.ndarray, seconds: float, vx: float, wz: float, dt: float = 0.02):
    """True poses of a unicycle from ``start`` and the odometry's poses along them."""
    true, odom = [start.copy()], [odometer.start_run(start)]
    pose = start.copy()
    for _ in range(round(seconds / dt)):
        pose = np.array([pose[0] + vx * dt * math.cos(pose[2]), pose[1] + vx * dt * math.sin(pose[2]),
                         (pose[2] + wz * dt + math.pi) % (2 * math.pi) - math.pi])
        true.append(pose)
        odom.append(odometer.step(pose, dt))
    return np.array(true), np.array(odom)


def end_error(true: np.ndarray, odom: np.ndarray) -> tuple[float, float]:
    """(position m, heading rad) error at the end, the odometry frame put on the truth at the start."""
    frame = compose(true[0], inverse(odom[0]))
    end = compose(frame, odom[-1])
    return (float(np.linalg.norm(end[:2] - true[-1, :2])),
            abs((end[2] - true[-1, 2] + math.pi) % (2 * math.pi) - math.pi))


def test_exact_odometry_is_the_truth_and_restarts_only_when_asked():
    start = np.array([3.0, -2.0, 0.7])
    true, odom = drive(Odometer(OdometryConfig(odometry="exact"), np.random.default_rng(0)), start, 5, 0.6, 0.4)
    assert np.allclose(odom, true, atol=1e-9)
    cfg = OdometryConfig(odometry="exact", odometry_origin="run")
    true, odom = drive(Odometer(cfg, np.random.default_rng(0)), start, 5, 0.6, 0.4)
    assert np.allclose(odom[0], 0.0) and end_error(true, odom)[0] < 1e-9


def test_go2_odometry_drifts_with_distance_and_its_heading_creeps_standing_still():
    cfg = OdometryConfig(odometry="go2", odometry_origin="run", odom_scale_error=0.03, odom_gyro_bias=2.0)
    errors = []
    for seed in range(8):
        true, odom = drive(Odometer(cfg, np.random.default_rng(seed)), np.zeros(3), 40, 0.5, 0.2)
        errors.append(end_error(true, odom)[0])
    # 20 m driven: some drift every time, of the order of the scale error, never a jump.
    assert min(errors) > 0.01 and np.median(errors) < 0.1 * 20
    heavy = OdometryConfig(odometry="go2", odometry_origin="run", odom_gyro_bias=10.0)
    creep = []
    for seed in range(8):
        odometer = Odometer(heavy, np.random.default_rng(seed))
        true, odom = drive(odometer, np.zeros(3), 60, 0.0, 0.0)
        assert np.allclose(true, 0.0)
        creep.append(end_error(true, odom)[1])
        assert creep[-1] == pytest.approx(abs(odometer.bias) * 60, abs=math.radians(0.6))
    assert np.median(creep) > math.radians(1.0)  # a minute standing: about 7 degrees at 10 deg/min


def test_go2_odometry_is_seeded():
    cfg = OdometryConfig(odometry="go2")
    a = drive(Odometer(cfg, np.random.default_rng(5)), np.zeros(3), 3, 0.5, 0.3)[1]
    b = drive(Odometer(cfg, np.random.default_rng(5)), np.zeros(3), 3, 0.5, 0.3)[1]
    c = drive(Odometer(cfg, np.random.default_rng(6)), np.zeros(3), 3, 0.5, 0.3)[1]
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_bad_odometry_fields_are_named():
    with pytest.raises(LspeError, match="odometry_origin"):
        Odometer(OdometryConfig(odometry="go2", odometry_origin="boot"), np.random.default_rng(0))
    with pytest.raises(LspeError, match="odom_scale_error"):
        Odometer(OdometryConfig(odometry="go2", odom_scale_error=-1), np.random.default_rng(0))


def _pose(d) -> np.ndarray:
    p = d.pose.pose
    return np.array([p.position.x, p.position.y, quaternion_yaw(p.orientation)])


def read_runs(path: Path) -> list[dict]:
    """Per run of a simulated bag: its start marker, /goal_pose, truth poses and /odom poses (by stamp:
    a run's first odometry sample may arrive just before its marker)."""
    runs: list[dict] = []
    odom: list[tuple[int, np.ndarray]] = []
    for msg in BagReader(path).messages([EPISODE, ODOM, GOAL, TRUTH]):
        d = msg.decoded if msg.decoded is not None else msg.decode()
        if msg.topic == EPISODE:
            event = json.loads(d.data)
            if event["event"] == "start":
                runs.append({"marker": event, "truth": [], "t0": None})
        elif msg.topic == GOAL:
            runs[-1]["goal"] = np.array([d.pose.position.x, d.pose.position.y])
        elif msg.topic == TRUTH:
            runs[-1]["truth"].append(_pose(d))
            runs[-1]["t0"] = runs[-1]["t0"] or d.header.stamp.sec * 10**9 + d.header.stamp.nanosec
        else:
            odom.append((d.header.stamp.sec * 10**9 + d.header.stamp.nanosec, _pose(d)))
    bounds = [run["t0"] for run in runs] + [2**63]
    for k, run in enumerate(runs):
        run["odom"] = [p for t, p in odom if bounds[k] <= t < bounds[k + 1]]
    return runs


@pytest.mark.parametrize("origin", ["run", "session"])
def test_a_go2_bag_restarts_odometry_per_run_or_once_and_keeps_the_truth_beside_it(tmp_path, origin):
    from lspe_offline.sim import SimConfig, simulate

    out = tmp_path / "go2.mcap"
    result = simulate(SimConfig(runs=3, layouts=1, max_run_seconds=4, starts="anywhere", odometry="go2",
                                odometry_origin=origin, out=out, image_width=32, image_height=32,
                                seed=3), progress=False)
    runs = read_runs(out)
    assert len(runs) == 3
    for k, (run, truth) in enumerate(zip(runs, result.runs, strict=True)):
        # The truth topic is the simulator's ground truth at every control step, never /odom.
        assert np.allclose(np.array(run["truth"]), truth.pose, atol=1e-6)
        first = run["odom"][0]
        starts_at_zero = np.allclose(first, 0.0, atol=1e-6)
        assert starts_at_zero == (origin == "run" or k == 0)
        true_start = np.array(run["marker"]["truth"]["start"])
        assert np.allclose(true_start, truth.pose[0], atol=1e-6)
        # The goal is published where the odometry places it: the true goal seen from the true start,
        # put in the odometry frame at the run's first pose.
        true_goal = np.array(run["marker"]["truth"]["goal"])
        seen = relative(true_start, np.array([*true_goal, 0.0]))
        assert np.allclose(run["goal"], compose(first, seen)[:2], atol=1e-5)
        assert np.allclose(run["marker"]["goal"], run["goal"], atol=1e-6)
        # It drifted: the odometry at the last control step (50 Hz odometry, 10 Hz control: every fifth
        # sample), put on the truth at the run's start, is off it.
        odom = np.array(run["odom"])[::5][: len(truth.pose)]
        frame = compose(true_start, inverse(first))
        drifted = np.array([compose(frame, p) for p in odom])
        assert np.linalg.norm(drifted[-1, :2] - truth.pose[len(odom) - 1, :2]) > 1e-4
