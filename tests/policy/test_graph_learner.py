"""The learners of ``train-policy``: the graph learner's map and planner, GCBC, the privileged diagnostic,
the hindsight horizon, and the goal-vs-bonus split of the return."""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest
import torch
from test_policy import _hundred_inputs, _one_by_one

from lspe_offline.data.images import fit_image
from lspe_offline.errors import LspeError
from lspe_offline.policy.camera import CameraFit
from lspe_offline.policy.export import CAMERA_TOLERANCE, export_policy
from lspe_offline.policy.hindsight import HindsightGoals
from lspe_offline.policy.inference import Policy
from lspe_offline.policy.iql import advantage_weights
from lspe_offline.policy.planner import (
    BACKOFF_COMMAND,
    INF,
    MEMORY_DIM,
    TRACK_DIM,
    WaypointPlanner,
    build_place_graph,
    thumbnail_descriptor,
    to_world,
    unit_rows,
    window_memory_dim,
)
from lspe_offline.policy.train import (
    PolicyTrainConfig,
    build_transitions,
    iql_config,
    return_decomposition,
)


def _hindsight(lengths: list[int], horizon: int, bonus: float = 0.0, seed: int = 0):
    """Episodes driving along +x at 0.1 m a frame, rows shuffled; their hindsight goals."""
    pose = np.concatenate([np.stack([np.arange(n) * 0.1, np.full(n, 3.0 * e), np.zeros(n)], 1)
                           for e, n in enumerate(lengths)])
    episode = np.concatenate([np.full(n, e) for e, n in enumerate(lengths)])
    frame = np.concatenate([np.arange(n) for n in lengths])
    shuffle = np.random.default_rng(seed).permutation(len(pose))
    pose, episode, frame = pose[shuffle], episode[shuffle], frame[shuffle]
    n = len(pose)
    task = np.zeros(n, np.float32)
    reward = task + bonus
    data, _, (keep, next_rows) = build_transitions(np.zeros((n, 5), np.float32), np.zeros((n, 2), np.float32),
                                                    reward, task, episode, frame, "cpu")
    hs = HindsightGoals.build(pose, episode, frame, keep, next_rows, (reward - task)[keep], 1,
                              np.zeros(5, np.float32), np.ones(5, np.float32), share=1.0, radius=0.05,
                              device="cpu", horizon=horizon)
    return hs, data, pose, episode, frame, keep


@pytest.mark.parametrize("horizon", [0, 7])
def test_hindsight_goals_stay_in_the_episode_and_within_the_horizon(horizon):
    hs, data, _pose, episode, frame, keep = _hindsight([40, 25, 12], horizon)
    idx = torch.arange(len(data)).repeat(20)
    future = hs.future_positions(idx, torch.rand(len(idx), generator=torch.Generator().manual_seed(1)))
    order = np.lexsort((frame, episode))
    target_rows = order[future.numpy()]
    rows = keep[idx.numpy()]
    ahead = frame[target_rows] - frame[rows]
    assert (episode[target_rows] == episode[rows]).all()  # never another episode's frame
    last = np.array([frame[episode == e].max() for e in episode[rows]])
    assert ((ahead >= 1) | (frame[rows] == last)).all() and (frame[target_rows] <= last).all()
    if horizon:
        assert ahead.max() == horizon and set(range(1, horizon + 1)) <= set(ahead.tolist())
    else:
        assert ahead.max() > 30  # up to the end of the 40-frame episode


def test_return_decomposition_splits_goal_and_bonus():
    gamma, b, horizon = 0.9, 0.05, 4
    hs, *_ = _hindsight([60, 60], horizon, bonus=b)
    d = return_decomposition(hs, gamma, seed=0, samples=20000)
    # k uniform on {1, ..., 4} away from episode ends: E[γ^(k−1)] and E[b·Σ_{i<k} γ^i].
    ks = np.arange(1, horizon + 1)
    assert d["goal"] == pytest.approx(np.mean(gamma ** (ks - 1)), rel=0.03)
    assert d["bonus"] == pytest.approx(np.mean([b * sum(gamma ** i for i in range(k)) for k in ks]), rel=0.03)
    assert d["goal_share"] == pytest.approx(d["goal"] / (d["goal"] + d["bonus"]), rel=1e-6)
    assert d["start_goal"] == pytest.approx(d["goal"], rel=0.05)
    none = return_decomposition(_hindsight([60, 60], horizon, bonus=0.0)[0], gamma, seed=0)
    assert none["bonus"] == 0.0 and none["goal_share"] == 1.0


def test_gcbc_is_awr_with_every_weight_one():
    cfg = iql_config(PolicyTrainConfig(learner="gcbc"), obs_dim=4)
    assert cfg.temperature == 0.0
    weights = advantage_weights(torch.tensor([-3.0, 0.0, 5.0]), cfg.temperature, cfg.max_weight)
    assert torch.equal(weights, torch.ones(3))
    assert iql_config(PolicyTrainConfig(learner="iql"), obs_dim=4).temperature == 10.0


# --- the map ---------------------------------------------------------------------------------


def _two_rooms():
    """Room A (x < 2.2) and room B (x > 2.4) with a wall between, a door at y = 5: one run walks each
    room's near-wall line, one crosses through the door."""
    ys = np.arange(0, 5.01, 0.1)
    a = np.stack([np.full_like(ys, 1.9), ys, np.full_like(ys, math.pi / 2)], 1)
    b = np.stack([np.full_like(ys, 2.7), ys, np.full_like(ys, math.pi / 2)], 1)
    xs = np.arange(1.9, 2.71, 0.1)
    door = np.stack([xs, np.full_like(xs, 5.0), np.zeros_like(xs)], 1)
    pose = np.concatenate([a, b, door])
    episode = np.r_[np.zeros(len(a)), np.ones(len(b)), np.full(len(door), 2)].astype(int)
    frame = np.r_[np.arange(len(a)), np.arange(len(b)), np.arange(len(door))]
    return pose, episode, frame


def test_place_graph_goes_through_the_door_not_the_wall():
    pose, episode, frame = _two_rooms()
    graph = build_place_graph(pose, episode, frame, cell=0.5, link=0.75)
    here = graph.frame_cell[0]  # (1.9, 0) in room A
    there = graph.frame_cell[np.flatnonzero(episode == 1)[0]]  # (2.7, 0) in room B, 0.8 m away
    assert graph.dist[here, there] > 9.0  # up to the door at y = 5 and back down
    assert graph.dist[here, there] < INF
    assert np.allclose(graph.dist, graph.dist.T) and (np.diag(graph.dist) == 0).all()


def test_planner_localises_by_the_latent_and_heads_for_the_door():
    pose, episode, frame = _two_rooms()
    graph = build_place_graph(pose, episode, frame)
    rng = np.random.default_rng(0)
    bank = torch.from_numpy(rng.normal(size=(len(pose), 16)).astype(np.float32))
    planner = WaypointPlanner(bank / bank.norm(dim=1, keepdim=True), torch.from_numpy(pose).float(),
                              torch.zeros(16), torch.ones(16), torch.from_numpy(graph.cell_xy),
                              torch.from_numpy(graph.dist), k=1, lookahead=1.5)
    # A frame's own latent (scaled: cosine similarity) finds its own recorded pose.
    est = planner.localise(3.0 * bank[[0, 60, 100]])
    np.testing.assert_allclose(est.numpy(), pose[[0, 60, 100]], atol=1e-6)
    # From (1.9, 0.5) facing +y, a goal in room B just across the wall: the waypoint lies ahead, towards
    # the door, about the lookahead away, not through the wall to the right.
    start = torch.tensor([[1.9, 0.5, math.pi / 2]])
    goal_world = np.array([2.7, 0.5])
    goal = torch.tensor([[0.0, -(goal_world[0] - 1.9)]])  # 0.8 m to the robot's right
    waypoint, cell = planner.plan(start, goal)
    assert cell.item() >= 0
    assert waypoint[0, 0] > 1.0 and abs(waypoint[0, 1]) < 0.3
    # A goal within the lookahead along the graph is driven to directly, exactly as given.
    near = torch.tensor([[1.0, 0.0]])
    waypoint, cell = planner.plan(start, near)
    assert cell.item() == -1 and torch.equal(waypoint, near)


@pytest.mark.parametrize("size", [32, 40])  # an average pool of 2x2; the adaptive pool of 40 / 16
def test_thumbnail_descriptor_ignores_a_gain_per_channel_and_tells_images_apart(size):
    rng = np.random.default_rng(3)
    image = torch.from_numpy(rng.uniform(0, 150, (2, 3, size, size)).astype(np.float32))
    gain = torch.tensor([0.6, 1.0, 1.5])[None, :, None, None]  # darker red, brighter blue, none clipped
    d = thumbnail_descriptor(image)
    assert d.shape == (2, 768)
    np.testing.assert_allclose(thumbnail_descriptor(image * gain).numpy(), d.numpy(), atol=1e-5, rtol=0)
    np.testing.assert_allclose(thumbnail_descriptor(image.round().to(torch.uint8)).numpy(),
                               thumbnail_descriptor(image.round()).numpy(), atol=1e-6, rtol=0)
    channels = d.reshape(2, 3, 256)  # each channel of each image: mean 0, std 1
    np.testing.assert_allclose(channels.mean(-1).numpy(), 0.0, atol=1e-5)
    np.testing.assert_allclose(channels.std(-1, unbiased=False).numpy(), 1.0, atol=1e-4)
    assert (d[0] - d[1]).abs().max() > 0.5  # another image is another place
    # A change that is not a gain (one quarter of the frame brighter) moves it.
    lit = image.clone()
    lit[..., : size // 2, : size // 2] *= 1.5
    assert (thumbnail_descriptor(lit) - d).abs().max() > 0.1


def _tracking_planner(**kw):
    pose, episode, frame = _two_rooms()
    graph = build_place_graph(pose, episode, frame)
    rng = np.random.default_rng(1)
    bank = torch.from_numpy(rng.normal(size=(len(pose), 16)).astype(np.float32))
    bank = bank / bank.norm(dim=1, keepdim=True)
    planner = WaypointPlanner(bank, torch.from_numpy(pose).float(), torch.zeros(16), torch.ones(16),
                              torch.from_numpy(graph.cell_xy), torch.from_numpy(graph.dist),
                              **{"track": True, "dt": 0.1, "gain": 0.2, "gate": 1.0, "patience": 3,
                                 "candidates": 1, **kw})
    return planner, bank, torch.from_numpy(pose).float()


def test_tracking_starts_from_the_frame_then_dead_reckons_and_ignores_look_alikes():
    planner, bank, pose = _tracking_planner()
    memory = torch.zeros(1, MEMORY_DIM)
    # The first step (a memory of zeros) is the frame's own best match.
    est, memory = planner.track(3 * bank[[10]], torch.zeros(1, 2), memory)
    torch.testing.assert_close(est, pose[[10]])
    assert memory[0, 3] == 1 and memory[0, 4] == 0
    # A look-alike across the building (room B's place 100, metres away) does not move the estimate:
    # it is dead-reckoned instead, 1 m/s forward for 0.1 s, and the miss is counted.
    start = est.clone()
    est, memory = planner.track(3 * bank[[100]], torch.tensor([[1.0, 0.0]]), memory)
    heading = start[0, 2]
    expected = start[0, :2] + 0.1 * torch.stack([torch.cos(heading), torch.sin(heading)])
    torch.testing.assert_close(est[0, :2], expected)
    assert memory[0, 4] == 1
    # A place that agrees with the prediction (within the gate) pulls the estimate a gain's share of the
    # way toward it, and clears the misses.
    near = int(torch.linalg.vector_norm(pose[:, :2] - est[:, :2], dim=1).argsort()[1])
    before = est.clone()
    est, memory = planner.track(3 * bank[[near]], torch.zeros(1, 2), memory)
    torch.testing.assert_close(est[0, :2], before[0, :2] + 0.2 * (pose[near, :2] - before[0, :2]))
    assert memory[0, 4] == 0
    # `patience` steps of a place that never agrees: the estimate restarts from the frame.
    for _ in range(3):
        est, memory = planner.track(3 * bank[[100]], torch.zeros(1, 2), memory)
    torch.testing.assert_close(est, pose[[100]])
    assert memory[0, 4] == 0


def test_a_window_restarts_to_what_the_recent_frames_agree_on_not_to_the_last_frame():
    planner, bank, pose = _tracking_planner(window=8, votes=1)
    assert planner.memory_dim == window_memory_dim(8, 1) == MEMORY_DIM + 32
    memory = torch.zeros(1, planner.memory_dim)
    standing = torch.zeros(1, 2)
    for _ in range(5):  # five frames of place 10
        est, memory = planner.track(3 * bank[[10]], standing, memory)
    torch.testing.assert_close(est, pose[[10]])
    # Three frames of a look-alike across the building: `patience` misses. The plain tracker restarts
    # on the last frame's match (place 100); the window still holds five votes for place 10 to three.
    plain, _, _ = _tracking_planner()
    plain_memory = torch.zeros(1, MEMORY_DIM)
    for _ in range(5):
        _, plain_memory = plain.track(3 * bank[[10]], standing, plain_memory)
    for _ in range(3):
        est, memory = planner.track(3 * bank[[100]], standing, memory)
        plain_est, plain_memory = plain.track(3 * bank[[100]], standing, plain_memory)
    torch.testing.assert_close(plain_est, pose[[100]])
    torch.testing.assert_close(est, pose[[10]])
    assert memory[0, 4] == 0  # it did restart, onto the consensus
    # Once the look-alike is what the window holds most (the robot was carried there), it goes there.
    for _ in range(3):
        est, memory = planner.track(3 * bank[[100]], standing, memory)
    torch.testing.assert_close(est, pose[[100]])
    # The window's votes move with the robot: driving 1 m/s for 0.1 s moves the remembered place 10
    # as the robot, so a restart after driving lands where place 10's votes now point.
    moving, _, _ = _tracking_planner(window=8, votes=1, patience=1)
    memory = torch.zeros(1, moving.memory_dim)
    for _ in range(6):
        est, memory = moving.track(3 * bank[[10]], torch.zeros(1, 2), memory)
    est, memory = moving.track(3 * bank[[100]], torch.tensor([[1.0, 0.0]]), memory)
    heading = pose[10, 2]
    expected = pose[10, :2] + 0.1 * torch.stack([torch.cos(heading), torch.sin(heading)])
    torch.testing.assert_close(est[0, :2], expected)
    # The recovery keeps the window's memory as it is.
    _, after = moving.recover(torch.zeros(1, 2), torch.ones(1, 2), torch.zeros(1, 2), torch.zeros(1, 2), memory)
    torch.testing.assert_close(after[:, MEMORY_DIM:], memory[:, MEMORY_DIM:])


def test_with_switch_the_window_takes_over_an_estimate_it_outvotes_without_waiting_for_a_restart():
    # Patience so long that no restart comes: only the switch can move the estimate off place 10.
    runs = {}
    for switch in (0.0, 2.0):
        planner, bank, pose = _tracking_planner(window=8, votes=1, patience=1000, switch=switch)
        memory = torch.zeros(1, planner.memory_dim)
        standing = torch.zeros(1, 2)
        est, memory = planner.track(3 * bank[[10]], standing, memory)  # the first frame: place 10
        trail = []
        for _ in range(7):  # then the robot is seen at place 100, again and again
            est, memory = planner.track(3 * bank[[100]], standing, memory)
            trail.append(est.clone())
        runs[switch] = trail
    # Without a switch it dead-reckons at place 10 all along (patience not spent).
    for est in runs[0.0]:
        torch.testing.assert_close(est, pose[[10]])
    # With switch 2: place 100 takes over once its votes outweigh place 10's one vote more than twice
    # (the third frame of it), and stays.
    for est in runs[2.0][:2]:
        torch.testing.assert_close(est, pose[[10]])
    for est in runs[2.0][2:]:
        torch.testing.assert_close(est, pose[[100]])


def test_with_a_goal_margin_an_estimate_that_puts_the_goal_off_the_map_gives_way_to_one_that_does_not():
    # Patience so long that no restart comes from misses: five frames of room B's place 100, then two
    # of room A's place 10. The window holds five votes for B and two for A.
    def drive(goal, margin):
        planner, bank, pose = _tracking_planner(window=8, votes=1, patience=1000, goal_margin=margin)
        memory = torch.zeros(1, planner.memory_dim)
        standing = torch.zeros(1, 2)
        for place in [100] * 5 + [10] * 2:
            est, memory = planner.track(3 * bank[[place]], standing, memory, goal)
        return est, pose

    # 1.6 m to the right (both rooms face +y): from room B (x = 2.7) that is x = 4.3, 1.6 m past every
    # cell of the map; from room A (x = 1.9) it is x = 3.5, 0.8 m from room B's cells.
    right = torch.tensor([[0.0, -1.6]])
    est, pose = drive(right, 0.0)
    torch.testing.assert_close(est, pose[[100]])  # without the check: where the first frames put it
    est, pose = drive(right, 1.0)
    torch.testing.assert_close(est, pose[[10]])  # the only votes that put the goal on the map
    # A goal on the map from room B (0.8 m to the left: room A's line) leaves the estimate where it is.
    est, pose = drive(torch.tensor([[0.0, 0.8]]), 1.0)
    torch.testing.assert_close(est, pose[[100]])


def test_a_window_may_keep_more_votes_per_frame_than_the_tracker_has_candidates():
    # One candidate pulls; the window keeps each frame's four best matches, weighted by their own
    # similarity (the best match weight 1, the others less).
    planner, bank, _pose = _tracking_planner(window=3, votes=4, candidates=1)
    memory = torch.zeros(1, planner.memory_dim)
    for _ in range(2):
        _, memory = planner.track(3 * bank[[10]], torch.zeros(1, 2), memory)
    weights = memory[0, MEMORY_DIM:].reshape(-1, 4)[-4:, 3]
    assert weights[0] == 1 and bool((weights[1:] < 1).all() and (weights[1:] > 0).all())
    sims = unit_rows(3 * bank[[10]], planner.feature_mean, planner.feature_std) @ planner.bank.T
    top = sims.topk(4, dim=1).values[0]
    torch.testing.assert_close(weights, torch.exp((top - top[0]) / planner.vote_temperature))


def test_a_bump_backs_off_for_recover_steps_toward_the_waypoint_side_then_the_actor_drives():
    planner, _bank, _pose = _tracking_planner(recover=3)
    actor = torch.tensor([[0.8, 0.1], [0.8, 0.1]])
    waypoint = torch.tensor([[1.0, -0.5], [1.0, 0.5]])  # one to the right, one to the left
    memory = torch.zeros(2, MEMORY_DIM)
    memory[:, :TRACK_DIM] = torch.arange(TRACK_DIM, dtype=torch.float32)  # the tracking's, kept as is
    # Robot 0 commanded 0.8 m/s and made 0.1 (a bump); robot 1 made 0.7 (free driving).
    command, state = torch.tensor([[0.8, 0.0], [0.8, 0.0]]), torch.tensor([[0.1, 0.0], [0.7, 0.0]])
    out, memory = planner.recover(actor, waypoint, state, command, memory)
    torch.testing.assert_close(out[0], torch.tensor([BACKOFF_COMMAND[0], -BACKOFF_COMMAND[1]]))
    torch.testing.assert_close(out[1], actor[1])  # no bump: the actor's own command
    torch.testing.assert_close(memory[:, :TRACK_DIM], torch.arange(TRACK_DIM).float().expand(2, -1))
    # Backing off, the forward command is negative: no new bump; it lasts `recover` steps in all.
    backing = []
    for _ in range(3):
        out, memory = planner.recover(actor, waypoint, torch.zeros(2, 2), out, memory)
        backing.append(bool(out[0, 0] < 0))
    assert backing == [True, True, False] and torch.equal(out[0], actor[0])
    # recover=0 never overrides the actor.
    planner.recover_steps = 0
    out, _ = planner.recover(actor, waypoint, state, command, torch.zeros(2, MEMORY_DIM))
    torch.testing.assert_close(out, actor)


def test_an_unreachable_goal_cell_heads_for_the_reachable_cell_nearest_it():
    pose, episode, frame = _two_rooms()
    # Room B alone, cut off from room A (no door run): the graph cannot reach it.
    keep = episode != 2
    graph = build_place_graph(pose[keep], episode[keep], frame[keep])
    bank = torch.eye(int(keep.sum()), 16)
    planner = WaypointPlanner(bank, torch.from_numpy(pose[keep]).float(), torch.zeros(16), torch.ones(16),
                              torch.from_numpy(graph.cell_xy), torch.from_numpy(graph.dist), lookahead=1.5)
    start = torch.tensor([[1.0, 2.0, 0.0]])  # room A, facing +x (towards room B)
    goal = torch.tensor([[1.7, 0.0]])  # (2.7, 2.0): room B, behind the wall ahead
    waypoint, _cell = planner.plan(start, goal)
    target = to_world(waypoint, start)[0]
    assert target[0] > 1.6  # towards the wall between the rooms, not back into room A's far side
    assert abs(float(target[1]) - 2.0) < 0.6


# --- the learners end to end ------------------------------------------------------------------


@pytest.fixture(scope="module")
def graph_policy(tmp_path_factory, train_tiny):
    t = train_tiny(tmp_path_factory.mktemp("graph"), steps=30, save_every=30, learner="graph")
    return t.root, t.cfg, t.result, t.data


def test_graph_policy_acts_through_its_planner(graph_policy):
    _root, cfg, result, data = graph_policy
    policy = Policy.load(cfg.out / "policy")
    assert policy.config["learner"] == "graph" and policy.config["hindsight_horizon"] == 30
    assert policy.config["map"]["places"] == len(data.images)
    plan = policy.waypoints(data.images[:5], data.goal[:5])
    assert plan["pose"].shape == (5, 3) and plan["waypoint"].shape == (5, 2)
    # The actor's goal slot holds the planner's waypoint, not the goal.
    with torch.inference_mode():
        obs, _, _ = policy.module.features(torch.from_numpy(data.images[:5]), torch.from_numpy(data.goal[:5]),
                                        torch.from_numpy(data.state[:5]), torch.from_numpy(data.action[:5]),
                                        torch.zeros(5, MEMORY_DIM))
    d = policy.module.model.latent_dim
    slot = obs[:, d:d + 2] * policy.module.obs_std[d:d + 2] + policy.module.obs_mean[d:d + 2]
    np.testing.assert_allclose(slot.numpy(), plan["waypoint"], atol=1e-4)
    assert result["return_decomposition"]["goal_share"] > 0


@pytest.fixture(scope="module")
def pixels_policy(tmp_path_factory, train_tiny):
    t = train_tiny(tmp_path_factory.mktemp("pixels"), steps=30, save_every=30, learner="graph",
                   place_descriptor="pixels")
    return t.root, t.cfg, t.result, t.data


def test_pixels_policy_banks_thumbnails_and_localises_by_them(pixels_policy, graph_policy):
    _root, cfg, _, data = pixels_policy
    policy, latent = Policy.load(cfg.out / "policy"), Policy.load(graph_policy[1].out / "policy")
    planner, latent_planner = policy.module.planner, latent.module.planner
    assert policy.config["planner"]["descriptor"] == planner.descriptor == "pixels"
    assert latent.config["planner"]["descriptor"] == latent_planner.descriptor == "latent"
    # The bank: every frame's thumbnail (the same function as deployed), standardised, unit rows.
    assert planner.bank.shape == (len(data.images), 768)
    thumbs = thumbnail_descriptor(torch.from_numpy(data.images).permute(0, 3, 1, 2))
    np.testing.assert_allclose(unit_rows(thumbs, planner.feature_mean, planner.feature_std).numpy(),
                               planner.bank.numpy(), atol=1e-5)
    # New frames: the pixels policy finds the place whose thumbnail is nearest, the latent one the
    # place whose z is; where the two differ, so does what each drives toward.
    images = np.random.default_rng(5).integers(0, 256, (20, 32, 32, 3), dtype=np.uint8)
    obs = torch.from_numpy(images).permute(0, 3, 1, 2)
    goals = np.random.default_rng(6).normal(0, 2, (20, 2)).astype(np.float32)
    by_pixels = planner.similarity(thumbnail_descriptor(obs)).argmax(1).numpy()
    with torch.inference_mode():
        by_latent = latent_planner.similarity(latent.module.model.encode(obs)).argmax(1).numpy()
    differ = by_pixels != by_latent
    assert differ.sum() >= 5
    plan, latent_plan = policy.waypoints(images, goals), latent.waypoints(images, goals)
    np.testing.assert_allclose(plan["pose"], planner.bank_pose[by_pixels].numpy(), atol=1e-6)
    np.testing.assert_allclose(latent_plan["pose"], latent_planner.bank_pose[by_latent].numpy(), atol=1e-6)
    # The deployed step puts the thumbnail lookup's waypoint in the actor's goal slot.
    with torch.inference_mode():
        _, _, slot = policy.module.features(torch.from_numpy(images), torch.from_numpy(goals),
                                            torch.zeros(20, 2), torch.zeros(20, 2), torch.zeros(20, MEMORY_DIM))
    np.testing.assert_allclose(slot.numpy(), plan["waypoint"], atol=1e-5)
    # Same actor (same features, seed and goals), another place: other actions.
    actions = policy.act_batch(images, goals, np.zeros((20, 2), np.float32))
    latent_actions = latent.act_batch(images, goals, np.zeros((20, 2), np.float32))
    moved = ~np.isclose(plan["waypoint"], latent_plan["waypoint"]).all(1)
    assert moved.any() and not np.allclose(actions[moved], latent_actions[moved])
    np.testing.assert_allclose(actions[~differ], latent_actions[~differ], atol=1e-6)


def test_a_policy_folder_without_a_descriptor_loads_as_latent(graph_policy, tmp_path):
    import json
    import shutil

    folder = shutil.copytree(graph_policy[1].out / "policy", tmp_path / "policy")
    config = json.loads((folder / "config.json").read_text())
    del config["planner"]["descriptor"]
    (folder / "config.json").write_text(json.dumps(config))
    assert Policy.load(folder).module.planner.descriptor == "latent"


@functools.lru_cache(maxsize=4)
def _exported_runner(path: str, mtime_ns: int):
    """The loaded file of :func:`_run_exported`, kept while a test steps it (loading a .pt2 or an ONNX
    session takes longer than a step)."""
    if path.endswith(".onnx"):
        import onnxruntime as ort

        session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
        return lambda inputs: session.run(None, dict(zip(["image", "goal", "state", "command", "memory"], inputs)))
    module = torch.export.load(path).module() if path.endswith(".pt2") else torch.jit.load(path)

    def run(inputs):
        with torch.inference_mode():
            return [o.numpy() for o in module(*(torch.from_numpy(a) for a in inputs))]

    return run


def _run_exported(path, inputs) -> list[np.ndarray]:
    """(actions, next memory) of an exported file: ONNX Runtime for .onnx, torch.export for .pt2, else
    TorchScript."""
    return _exported_runner(str(path), path.stat().st_mtime_ns)(inputs)


@pytest.mark.parametrize("name", ["graph.pt", "graph.pt2", "graph.onnx"])
@pytest.mark.parametrize("trained", ["graph_policy", "pixels_policy"])
def test_graph_policy_exports_as_one_file_equal_to_policy_act(request, trained, tmp_path, name):
    _root, cfg, _, _ = request.getfixturevalue(trained)
    info = export_policy(cfg.out / "policy", tmp_path / name)
    assert info["max_abs_diff"] <= 1e-5
    inputs = _hundred_inputs()
    exported = _run_exported(tmp_path / name, inputs)
    want = _one_by_one(cfg.out / "policy", inputs)
    assert info["tracks"] and not np.array_equal(want[1], inputs[4])  # the planner's memory moved
    for got, expected in zip(exported, want, strict=True):
        np.testing.assert_allclose(got, expected, atol=1e-5, rtol=0)


@pytest.mark.parametrize("name", ["window.pt2", "window.onnx"])
def test_a_tracker_with_a_window_exports_with_its_longer_memory(graph_policy, tmp_path, name):
    import json
    import shutil

    folder = shutil.copytree(graph_policy[1].out / "policy", tmp_path / "policy")
    config = json.loads((folder / "config.json").read_text())
    config["planner"].update(window=6, votes=2)
    (folder / "config.json").write_text(json.dumps(config))
    # The votes and the goal margin are chosen at export (export --tracker), as an evaluation chooses
    # them; the margin is small enough that the tiny map's goals fall off it and the check acts.
    tracker = {"votes": 4, "goal_margin": 0.3}
    policy = Policy.load(folder, tracker=tracker)
    assert policy.memory_dim == window_memory_dim(6, 4)
    info = export_policy(folder, tmp_path / name, tracker=tracker)
    assert (info["tracker"]["window"], info["tracker"]["votes"], info["tracker"]["goal_margin"]) == (6, 4, 0.3)
    assert info["max_abs_diff"] <= 1e-5 and f"[B,{policy.memory_dim}]" in info["inputs"]
    # Ten steps of three robots, the memory carried: the file and the policy agree all along.
    data = graph_policy[3]
    frames = np.asarray(data.images[:30]).reshape(10, 3, *np.shape(data.images)[1:])
    if frames.shape[2] == 3:  # channels first in the dataset
        frames = frames.transpose(0, 1, 3, 4, 2)
    memory = np.zeros((3, policy.memory_dim), np.float32)
    unchecked = Policy.load(folder, tracker={"votes": 4})  # the same without the goal margin
    plain_memory, estimates_differ = memory.copy(), False
    for t in range(10):
        inputs = (np.ascontiguousarray(frames[t]), data.goal[:3], data.state[3 * t:3 * t + 3],
                  data.action[:3], memory)
        got = _run_exported(tmp_path / name, inputs)
        want = policy.step_batch(*inputs)
        for a, b in zip(got, want, strict=True):
            np.testing.assert_allclose(a, b, atol=1e-4, rtol=0)
        memory = want[1]
        plain_memory = unchecked.step_batch(*inputs[:4], plain_memory)[1]
        estimates_differ |= not np.allclose(memory[:, :3], plain_memory[:, :3])
    assert np.abs(memory[:, MEMORY_DIM:]).sum() > 0  # the window filled
    assert estimates_differ  # the goal margin acted, so the file carries it
    # A memory of another policy's length is refused in one line, not misread.
    with pytest.raises(LspeError, match=rf"memory must be float32 \[B, {policy.memory_dim}\]"):
        policy.step_batch(np.ascontiguousarray(frames[0]), data.goal[:3], data.state[:3], data.action[:3],
                          np.zeros((3, MEMORY_DIM), np.float32))


def test_the_tracker_is_chosen_when_the_policy_is_loaded(graph_policy):
    _root, cfg, _, data = graph_policy
    plain = Policy.load(cfg.out / "policy")
    policy = Policy.load(cfg.out / "policy", tracker={"window": 6, "votes": 2, "patience": 50, "gain": 0.0})
    planner = policy.module.planner
    assert (planner.window, planner.votes, planner.patience, planner.gain) == (6, 2, 50, 0.0)
    assert policy.config["planner"]["window"] == 6 and policy.memory_dim == window_memory_dim(6, 2)
    assert plain.module.planner.window == 0 and plain.memory_dim == MEMORY_DIM  # the folder's own
    images, goals, states = np.asarray(data.images[:2]), data.goal[:2], data.state[:2]
    if images.shape[1] == 3:  # channels first in the dataset
        images = np.ascontiguousarray(images.transpose(0, 2, 3, 1))
    _, memory = policy.step_batch(images, goals, states)
    assert memory.shape == (2, window_memory_dim(6, 2)) and np.abs(memory[:, MEMORY_DIM:]).sum() > 0
    for bad, match in (({"windw": 6}, "unknown setting 'windw'"), ({"window": -1}, "window must be"),
                       ({"gain": "high"}, "gain must be")):
        with pytest.raises(LspeError, match=match):
            Policy.load(cfg.out / "policy", tracker=bad)


def test_train_policy_writes_the_window_and_its_votes_into_the_policy(tmp_path, train_tiny):
    t = train_tiny(tmp_path, steps=10, save_every=10, learner="graph", track_window=3, track_votes=2)
    policy = Policy.load(t.cfg.out / "policy")
    planner = policy.module.planner
    assert (planner.window, planner.votes) == (3, 2) and policy.config["planner"]["votes"] == 2
    assert policy.memory_dim == window_memory_dim(3, 2) == MEMORY_DIM + 24


def test_act_carries_the_pose_estimate_until_reset(graph_policy):
    _root, cfg, _, data = graph_policy
    policy = Policy.load(cfg.out / "policy")
    assert policy.tracks and policy.memory is None
    first = policy.act(data.images[0], data.goal[0], data.state[0])
    assert policy.memory is not None and policy.memory[0, 3] == 1
    carried = policy.memory.copy()
    policy.act(data.images[5], data.goal[5], data.state[5], command=first)
    assert not np.array_equal(policy.memory, carried)
    policy.reset()
    assert policy.memory is None and policy.act(data.images[0], data.goal[0], data.state[0]) == first


def test_a_known_start_pose_starts_the_tracker_there_not_at_the_first_frames_match(graph_policy):
    _root, cfg, _, data = graph_policy
    policy = Policy.load(cfg.out / "policy")
    bank_pose = policy.module.planner.bank_pose.numpy()
    # A start far from every recorded place: no place agrees with it, so standing still keeps it.
    start = np.array([bank_pose[:, 0].max() + 50.0, bank_pose[:, 1].min(), 0.5], np.float32)
    policy.reset(start_pose=start)
    np.testing.assert_allclose(policy.memory[0, :4], [*start, 1.0])
    policy.act(data.images[0], data.goal[0], np.zeros(2, np.float32))
    np.testing.assert_allclose(policy.memory[0, :3], start, atol=1e-5)
    policy.reset()  # without it, the first step is the frame's best match, a recorded place
    policy.act(data.images[0], data.goal[0], np.zeros(2, np.float32))
    assert np.abs(bank_pose - policy.memory[0, :3]).max(axis=1).min() < 1e-5
    with pytest.raises(LspeError, match=r"poses must be \[B, 3\]"):
        policy.start_memory(np.zeros((2, 2)))


def test_privileged_policy_needs_the_pose_and_is_never_exported(tmp_path, train_tiny):
    t = train_tiny(tmp_path, steps=5, save_every=5, learner="graph", features="pose")
    cfg, data = t.cfg, t.data
    policy = Policy.load(cfg.out / "policy")
    assert policy.privileged and policy.config["obs_layout"][0].startswith("x, y")
    with pytest.raises(LspeError, match="privileged"):
        policy.act(data.images[0], data.goal[0], data.state[0])
    vx, wz = policy.act(data.images[0], data.goal[0], data.state[0], pose=data.pose[0])
    assert np.isfinite([vx, wz]).all()
    with pytest.raises(LspeError, match="privileged"):
        export_policy(cfg.out / "policy", tmp_path / "p.pt")
    assert not (tmp_path / "p.pt").exists()


# --- real camera frames, resized inside the policy ----------------------------------------------


def _camera_frame(height: int, width: int, seed: int = 0) -> np.ndarray:
    """A smooth RGB test frame (gradients and blobs, as a camera sees) with some pixel noise."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width] / max(height, width)
    base = np.stack([np.sin(6 * xx + 2 * c) * np.cos(4 * yy - c) for c in range(3)], -1)
    frame = 127.5 + 110 * base + rng.normal(0, 8, (height, width, 3))
    return np.clip(frame, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("height, width", [(480, 640), (720, 1280), (64, 48)])
@pytest.mark.parametrize("mode", ["crop", "pad", "stretch"])
def test_camera_fit_inside_the_policy_matches_the_converter(height, width, mode):
    frame = _camera_frame(height, width)
    want = fit_image(frame, 32, mode)
    got = (CameraFit(height, width, 32, mode)(torch.from_numpy(frame)[None])[0].numpy() + 0.5) * 255
    assert got.shape == want.shape == (32, 32, 3)
    assert np.abs(got - want).max() < 1.0  # OpenCV rounds to uint8, in fixed point


@pytest.mark.parametrize("height, width", [(480, 640), (720, 1280)])
def test_policy_acts_on_real_size_camera_frames(graph_policy, height, width):
    _root, cfg, _, data = graph_policy
    policy = Policy.load(cfg.out / "policy")
    frame = _camera_frame(height, width, seed=1)
    vx, wz = policy.act(frame, data.goal[0], data.state[0])
    assert np.isfinite([vx, wz]).all()
    # It is the policy on the square the converter's fit makes of that frame (the encoder's float input).
    square = CameraFit(height, width, policy.image_size, "crop")(torch.from_numpy(frame)[None])
    with torch.inference_mode():
        actions, _, _ = policy.module.features(square, torch.from_numpy(data.goal[:1]),
                                            torch.from_numpy(data.state[:1]), torch.zeros(1, 2),
                                            torch.zeros(1, MEMORY_DIM))
        unit = policy.module.actor(actions)
    expected = policy.module.action_low + (unit + 1.0) * 0.5 * (policy.module.action_high - policy.module.action_low)
    np.testing.assert_allclose([vx, wz], expected[0].numpy(), atol=1e-6)


@pytest.mark.parametrize("name", ["camera.onnx", "camera.pt", "camera.pt2"])
def test_export_for_a_camera_takes_its_frames_as_they_come(graph_policy, tmp_path, name):
    _root, cfg, _, data = graph_policy
    info = export_policy(cfg.out / "policy", tmp_path / name, camera=(480, 640))
    assert info["camera"] == {"height": 480, "width": 640, "fit": "crop"} and info["max_abs_diff"] <= 1e-4
    frames = np.stack([_camera_frame(480, 640, seed=s) for s in range(3)])
    inputs = (frames, data.goal[:3], data.state[:3], data.action[:3], np.zeros((3, MEMORY_DIM), np.float32))
    exported = _run_exported(tmp_path / name, inputs)
    want = Policy.load(cfg.out / "policy").step_batch(*inputs)
    for got, expected in zip(exported, want, strict=True):
        np.testing.assert_allclose(got, expected, atol=CAMERA_TOLERANCE, rtol=0)


def test_place_spacing_keeps_a_frame_where_the_robot_moved_or_turned_since_the_last_kept():
    from lspe_offline.policy.train import spaced_rows

    still = np.zeros((20, 3))  # standing (pushing a wall): one view 20 times
    drive = np.stack([np.arange(1, 11) * 0.05, np.zeros(10), np.zeros(10)], 1)
    turn = np.stack([np.full(6, 0.5), np.zeros(6), np.radians(np.arange(1, 7) * 6.0)], 1)
    pose = np.concatenate([still, drive, turn, still])
    episode = np.repeat([0, 1], [36, 20])
    keep = spaced_rows(pose, episode, 0.099)
    assert keep[:20].tolist() == [True] + [False] * 19
    assert keep[20:30].tolist() == [False, True] * 5  # every 0.1 m
    assert keep[30:36].tolist() == [False, True] * 3  # every 12° (≥ 10°)
    assert keep[36] and not keep[37:].any()  # a run's first frame, then nothing new
    assert spaced_rows(pose, episode, 0.0).all()


def test_a_spaced_place_bank_is_smaller_and_its_rows_are_spaced(tmp_path, train_tiny):
    t = train_tiny(tmp_path, steps=10, save_every=10, learner="graph", place_spacing=0.5)
    planner = Policy.load(t.cfg.out / "policy").module.planner
    bank_pose = planner.bank_pose.numpy()
    assert 0 < len(bank_pose) < len(t.data.images)
    step = np.hypot(*np.diff(bank_pose[:, :2], axis=0).T)
    turn = np.abs(np.angle(np.exp(1j * np.diff(bank_pose[:, 2]))))
    assert ((step >= 0.5 - 1e-4) | (turn >= math.radians(10.0) - 1e-4)).mean() > 0.9


def test_bump_rows_are_the_approach_the_contact_and_the_backing_off_within_one_run():
    """A run drives at 0.5 m/s into a wall at row 12 (the next frame achieves 0.05), is blocked one more
    step, backs off for two and drives on; the next run bumps on its second row. Rows come shuffled: the
    answer follows each row wherever it lies. It fails if the next frame's velocity is not the test,
    or if the approach reaches into the run before."""
    from lspe_offline.policy.train import bump_rows

    action = np.tile([0.5, 0.0], (40, 1))
    state = np.tile([0.5, 0.0], (40, 1))
    state[13:15, 0] = 0.05  # blocked: rows 12 and 13 achieved almost nothing
    action[14:16, 0] = -0.3  # backing off
    state[15:17, 0] = -0.3
    state[22, 0] = 0.0  # run 1 (rows 20..39): its row 21 bumps
    episode = np.repeat([0, 1], 20)
    frame = np.r_[np.arange(20), np.arange(20)]
    skip = bump_rows(state, action, episode, frame, before=3)
    assert np.flatnonzero(skip).tolist() == [*range(9, 16), 20, 21, 22, 23]
    shuffle = np.random.default_rng(0).permutation(40)
    shuffled = bump_rows(state[shuffle], action[shuffle], episode[shuffle], frame[shuffle], 3)
    np.testing.assert_array_equal(shuffled, skip[shuffle])
    assert not bump_rows(np.tile([0.5, 0.0], (40, 1)), action, episode, frame, 3)[:14].any()


def test_a_transition_set_with_rows_draws_its_batches_from_those_rows_alone():
    import torch

    from lspe_offline.policy.train import TransitionSet

    n = 50
    obs = torch.arange(n, dtype=torch.float32)[:, None]
    data = TransitionSet(obs, torch.zeros(n, 2), torch.zeros(n), obs, torch.zeros(n), obs[:1])
    g = torch.Generator().manual_seed(0)
    assert len(set(data.sample(512, g)["observations"][:, 0].tolist())) > 20
    data.rows = torch.tensor([3, 7, 11])
    drawn = set(data.sample(512, g)["observations"][:, 0].tolist())
    assert drawn == {3.0, 7.0, 11.0}, drawn


def test_train_policy_with_skip_bumps_leaves_the_bump_rows_out_and_counts_them(tmp_path, train_tiny):
    from lspe_offline.policy.train import bump_rows

    t = train_tiny(tmp_path, steps=10, save_every=10, learner="graph", skip_bumps=1.0)
    d = t.data
    state = np.asarray(d.state, np.float32).reshape(len(d.episode_index), -1)
    action = np.asarray(d.action, np.float32).reshape(len(d.episode_index), -1)
    expected = bump_rows(state, action, np.asarray(d.episode_index), np.asarray(d.frame_index), 10)
    assert expected.any()  # the tiny recording's operator bumps too
    assert 0 < t.result["skipped_bumps"] <= int(expected.sum())
    with pytest.raises(LspeError, match="skip_bumps"):
        train_tiny(tmp_path / "bad", steps=10, save_every=10, skip_bumps=-1.0)


def test_episode_drivers_reads_each_episodes_driver_from_converts_report(tmp_path):
    from types import SimpleNamespace

    from lspe_offline.policy.train import episode_drivers

    (tmp_path / "meta").mkdir()
    summaries = [{"episode_index": 0, "marker": {"event": "start", "driver": "erf-doors"}},
                 {"episode_index": 1, "marker": {"event": "start"}}, {"episode_index": 2}]
    (tmp_path / "meta" / "lspe_conversion.json").write_text(json.dumps({"episode_summaries": summaries}))
    drivers = episode_drivers(SimpleNamespace(meta={"source": str(tmp_path)}))
    assert drivers == {0: "erf-doors", 1: None, 2: None}
    assert episode_drivers(SimpleNamespace(meta={})) == {}


def test_a_transition_set_with_weights_draws_in_proportion_to_them():
    import torch

    from lspe_offline.policy.train import TransitionSet

    n = 4
    obs = torch.arange(n, dtype=torch.float32)[:, None]
    data = TransitionSet(obs, torch.zeros(n, 2), torch.zeros(n), obs, torch.zeros(n), obs[:1])
    data.weights = torch.tensor([3.0, 1.0, 0.0, 0.0], dtype=torch.float64)
    drawn = data.sample(4000, torch.Generator().manual_seed(0))["observations"][:, 0]
    share = float((drawn == 0).float().mean())
    assert set(drawn.tolist()) == {0.0, 1.0} and 0.72 < share < 0.78, share


def test_operator_weight_needs_converts_report_to_tell_the_operators_runs(tmp_path, train_tiny):
    with pytest.raises(LspeError, match="lspe_conversion.json"):
        train_tiny(tmp_path, steps=10, save_every=10, operator_weight=3.0)
    with pytest.raises(LspeError, match="operator_weight"):
        train_tiny(tmp_path / "bad", steps=10, save_every=10, operator_weight=0.0)
