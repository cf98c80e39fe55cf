"""The target-domain protocol: evaluation start/goal pairs in a recorded building, and evaluate on them."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from lspe_offline.errors import LspeError
from lspe_offline.evaluation.pairs import (
    DISTINCT_M,
    RECORDED_M,
    recorded_runs,
    step_limit,
    target_pairs,
)
from lspe_offline.sim import generate_layout


def _near(a, b, radius: float) -> bool:
    return math.dist(a[:2], b[:2]) < radius


def _same(p, q, radius: float) -> bool:
    return _near(p.start, q.start, radius) and _near(p.goal, q.goal, radius)


# --- the pairs ------------------------------------------------------------------------------


def test_pairs_are_distinct_even_where_chance_would_repeat_them() -> None:
    # Hard rooms are small (1-2.5 m inside the inset): 300 pairs drawn blindly would hold dozens
    # of starts and goals within 0.5 m of another pair's.
    lay = generate_layout("hard", 5)
    pairs = target_pairs(lay, seed=0, count=300)
    assert len(pairs) == 300
    clashes = [(i, j) for i in range(len(pairs)) for j in range(i) if _same(pairs[i], pairs[j], DISTINCT_M)]
    assert clashes == []


def test_pairs_are_seeded_and_drawn_one_after_another() -> None:
    lay = generate_layout("easy", 3)
    a, b = target_pairs(lay, seed=1, count=12), target_pairs(lay, seed=1, count=12)
    assert a == b
    assert target_pairs(lay, seed=1, count=5) == a[:5]  # a larger count only adds pairs
    other_seed = target_pairs(lay, seed=2, count=12)
    other_layout = target_pairs(generate_layout("easy", 4), seed=1, count=12)
    for other in (other_seed, other_layout):
        assert not any(_same(p, q, 0.01) for p, q in zip(a, other))


def test_pairs_repeat_no_recorded_run() -> None:
    lay = generate_layout("medium", 2)
    drawn = target_pairs(lay, seed=0, count=10)
    recorded = [(p.start, p.goal) for p in drawn[:5]]
    fresh = target_pairs(lay, seed=0, count=10, recorded=recorded)
    for p in fresh:
        assert not any(_near(p.start, s, RECORDED_M) and _near(p.goal, g, RECORDED_M) for s, g in recorded)
    assert not set(drawn[:5]) & set(fresh)


@pytest.mark.parametrize("level", ["easy", "medium", "hard"])
def test_pairs_mostly_cross_rooms_and_are_placed_like_a_recording(level: str) -> None:
    lay = generate_layout(level, 7)
    pairs = target_pairs(lay, seed=3, count=200, cross_room_share=0.8, min_distance=1.5)
    crossing = np.mean([p.goal_room != p.start_room for p in pairs])
    assert crossing >= 0.8 - 0.07
    assert crossing < 1.0  # some stay in their room
    assert len({p.start_room for p in pairs}) == len(lay.rooms)
    yaws = np.array([p.start[2] for p in pairs])
    assert yaws.min() < -2.5 and yaws.max() > 2.5
    for p in pairs:
        assert math.dist(p.start[:2], p.goal) >= 1.5
        assert lay.room_at(*p.start[:2]) == p.start_room and lay.room_at(*p.goal) == p.goal_room
        for point, room in ((p.start, p.start_room), (p.goal, p.goal_room)):
            assert lay.rooms[room].contains(point[0], point[1], margin=lay.inset - 1e-9)
        assert p.doors == lay.room_hops(p.start_room)[p.goal_room]
        assert (p.doors == 0) == (p.start_room == p.goal_room)
        assert p.shortest == pytest.approx(lay.shortest_path_length(p.start[:2], p.goal))
        assert p.max_steps == step_limit(p.shortest) and p.layout_seed == lay.seed
    same = target_pairs(lay, seed=3, count=30, cross_room_share=0.0)
    assert all(p.goal_room == p.start_room for p in same)
    assert all(p.goal_room != p.start_room for p in target_pairs(lay, seed=3, count=30, cross_room_share=1.0))


def test_step_limit_and_bad_arguments() -> None:
    assert step_limit(0.0) == 150  # 15 s of slack at 10 Hz
    assert step_limit(8.0) == 350  # 2 x 8 m at 0.8 m/s, + 15 s
    assert step_limit(8.0, dt=0.2) == 175
    assert step_limit(3.0) < step_limit(3.1)
    lay = generate_layout("easy", 0)
    with pytest.raises(LspeError, match="cross_room_share"):
        target_pairs(lay, 0, 3, cross_room_share=1.5)
    with pytest.raises(LspeError, match="count"):
        target_pairs(lay, 0, 3, min_distance=100.0)  # no goal is that far from any start


def test_the_oracle_finishes_every_pair_well_within_its_limit() -> None:
    from lspe_offline.sim import NavEnv
    from lspe_offline.sim.behaviour import follow_path

    env = NavEnv(level="easy", width=16, height=16, max_episode_steps=10_000)
    try:
        for level, seed, count in (("easy", 1, 4), ("hard", 3, 4)):
            for pair in target_pairs(generate_layout(level, seed), seed=0, count=count):
                _, info = env.reset(options={"level": level, "layout_seed": seed, "start": pair.start,
                                             "goal": pair.goal})
                oracle = follow_path(env.layout, info["pose"], info["goal"])
                for steps in range(1, pair.max_steps + 1):
                    _, _, terminated, _, info = env.step(oracle.command(info["pose"]))
                    assert not info["collision"], f"{level}/{seed} {pair}: the oracle hit something"
                    if terminated:
                        break
                assert info["success"], f"{level}/{seed} {pair}: not reached in {pair.max_steps} steps"
                assert steps <= 0.6 * pair.max_steps, (steps, pair)
    finally:
        env.close()


# --- the recorded building -------------------------------------------------------------------


@pytest.fixture(scope="module")
def building(tmp_path_factory):
    """A small easy recording of one building, runs starting anywhere."""
    from lspe_offline.sim import SimConfig, simulate

    out = tmp_path_factory.mktemp("building") / "runs.mcap"
    return simulate(SimConfig(level="easy", runs=4, seed=5, layouts=1, starts="anywhere", out=out,
                              max_run_seconds=3.0, image_width=32, image_height=32), progress=False)


def test_recorded_runs_read_the_start_markers(building) -> None:
    runs = recorded_runs(building.path, "easy")
    assert [r["layout_seed"] for r in runs] == [t.layout_seed for t in building.runs]
    for r, truth in zip(runs, building.runs):
        assert r["start"] == pytest.approx(tuple(truth.pose[0])) and r["goal"] == pytest.approx(truth.goal)
    with pytest.raises(LspeError, match="its runs are easy layouts; pass --level easy"):
        recorded_runs(building.path, "hard")


def test_target_protocol_evaluates_new_pairs_in_the_recorded_building(building, tmp_path) -> None:
    from lspe_offline.evaluation.rollout import EvaluateConfig, evaluate, recorded_target_pairs, rollout

    cfg = EvaluateConfig(policy="scripted:oracle", protocol="target", layouts_of=str(building.path),
                         episodes=6, num_envs=3, image_size=32, out=tmp_path / "ev", progress=False)
    evaluation, paths = evaluate(cfg)
    s = evaluation.summary
    assert s["success_rate"] == 1.0 and s["collisions"] == 0
    assert sum(row["episodes"] for row in s["success_by_doors"].values()) == 6
    assert set(s["success_by_doors"]) <= {"0", "1", "2", "3+"}

    lseed = building.runs[0].layout_seed
    pairs = recorded_target_pairs(building.path, "easy", 0, 6)
    recorded = [(tuple(t.pose[0]), t.goal) for t in building.runs]
    metrics = json.loads(paths["metrics"].read_text())
    assert metrics["protocol"] == "target" and metrics["layout_seeds"] == [lseed] * 6
    for ep, pair, row, written in zip(evaluation.episodes, pairs, metrics["episodes"], metrics["pairs"]):
        np.testing.assert_allclose(ep.poses[0], pair.start, atol=1e-5)  # reset at the pair's start
        np.testing.assert_allclose(ep.goal, pair.goal, atol=1e-5)
        assert row["doors"] == pair.doors and row["max_steps"] == min(cfg.max_steps, pair.max_steps)
        assert written == {"start": pytest.approx(list(pair.start)), "goal": pytest.approx(list(pair.goal)),
                           "doors": pair.doors, "shortest": pytest.approx(pair.shortest),
                           "max_steps": row["max_steps"]}
        assert not any(_near(pair.start, a, RECORDED_M) and _near(pair.goal, b, RECORDED_M)
                       for a, b in recorded)
    picture = cv2.imread(str(paths["paths"]))
    assert picture is not None and min(picture.shape[:2]) > 300

    # Each episode stops at its own step limit, or at max_steps when that is smaller.
    still = rollout(EvaluateConfig(policy="scripted:still", protocol="target", layouts_of=str(building.path),
                                   episodes=2, num_envs=2, image_size=16, max_steps=1000, progress=False))
    assert [e.steps for e in still.episodes] == [p.max_steps for p in pairs[:2]]
    capped = rollout(EvaluateConfig(policy="scripted:still", protocol="target", layouts_of=str(building.path),
                                    episodes=2, num_envs=2, image_size=16, max_steps=40, progress=False))
    assert [e.steps for e in capped.episodes] == [40, 40]


def test_target_protocol_needs_a_recorded_building(tmp_path) -> None:
    from lspe_offline_cli.main import main

    from lspe_offline.evaluation.rollout import EvaluateConfig, rollout

    with pytest.raises(LspeError, match="protocol: target .*--layouts-of"):
        rollout(EvaluateConfig(policy="scripted:still", protocol="target", episodes=1, out=tmp_path,
                               progress=False))
    assert main(["evaluate", "--policy", "scripted:still", "--protocol", "target", "--out",
                 str(tmp_path)]) == 2
