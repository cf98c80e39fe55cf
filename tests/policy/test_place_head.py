"""The ``learned`` place descriptor: a head trained on the map's cross-run matches (issue #22); policies
with it and with the ``cnn`` descriptor (test_place_cnn.py) bank, deploy and export their module."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lspe_offline.errors import LspeError
from lspe_offline.policy.inference import Policy
from lspe_offline.policy.place_head import SAME_RUN_GAP, PlaceCNN, PlaceHead, positives, train_place_head
from lspe_offline.policy.planner import MEMORY_DIM, thumbnail_descriptor


def _days(runs: int = 6, places: int = 40, seed: int = 0):
    """Runs along one corridor of ``places`` places (0.3 m apart, facing along it), each frame seen on a
    day of its own: its descriptors mix its place's code with a nuisance drawn anew for every frame and
    larger than the codes (what light, moved boxes and people do to raw similarity), through a fixed
    rotation, so no single dimension is the nuisance."""
    rng = np.random.default_rng(seed)
    code_z, code_p = rng.normal(size=(places, 6)), rng.normal(size=(places, 24))
    mix_z = np.linalg.qr(rng.normal(size=(12, 12)))[0]
    mix_p = np.linalg.qr(rng.normal(size=(48, 48)))[0]
    z, p, pose, episode, frame = [], [], [], [], []
    for r in range(runs):
        z.append(np.concatenate([code_z, rng.normal(scale=3.0, size=(places, 6))], 1) @ mix_z)
        p.append(np.concatenate([code_p, rng.normal(scale=3.0, size=(places, 24))], 1) @ mix_p)
        pose.append(np.stack([np.arange(places) * 0.3, np.zeros(places), np.zeros(places)], 1))
        episode.append(np.full(places, r))
        frame.append(np.arange(places))
    cat = lambda xs: np.concatenate(xs).astype(np.float32)
    return cat(z), cat(p), cat(pose).astype(np.float64), np.concatenate(episode), np.concatenate(frame)


def test_positives_are_the_same_place_on_another_run_or_much_later():
    pose = np.array([[0, 0, 0], [0.2, 0, 0.1], [0.2, 0, 1.0], [3, 0, 0], [0.1, 0, 0]], np.float64)
    episode = np.array([0, 1, 1, 1, 0])
    frame = np.array([0, 0, 1, 2, SAME_RUN_GAP])
    pos = positives(pose, episode, frame)
    assert sorted(pos[0].tolist()) == [1, 4]  # another run's, and its own run's much later
    assert 2 not in pos[0]  # near, but facing another way
    assert len(pos[3]) == 0  # nothing else stood there
    # Frames of one run close in time never are: the head must learn across days.
    assert sorted(positives(pose, episode, np.array([0, 0, 1, 2, 3]))[0].tolist()) == [1]


def test_the_head_finds_a_place_across_days_where_raw_similarity_does_not():
    z, p, pose, episode, frame = _days()
    head = train_place_head(z, p, pose, episode, frame, steps=300, batch_size=64, seed=0)
    query = episode == 0
    raw = np.concatenate([(z - z.mean(0)) / z.std(0), (p - p.mean(0)) / p.std(0)], 1)

    def hits(desc: np.ndarray) -> float:
        desc = desc / np.linalg.norm(desc, axis=1, keepdims=True)
        sim = desc[query] @ desc[~query].T
        found = pose[~query][sim.argmax(1), 0]
        return float(np.mean(np.abs(found - pose[query, 0]) < 0.31))

    learned = head.embed(z, p)
    assert np.allclose(np.linalg.norm(learned, axis=1), 1.0, atol=1e-5)
    assert hits(raw) < 0.3  # the day's nuisance dominates raw similarity
    assert hits(learned) > 0.9


def test_the_head_is_seeded_and_leaves_the_callers_random_state_alone():
    z, p, pose, episode, frame = _days(runs=3, places=20)
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    a = train_place_head(z, p, pose, episode, frame, steps=5, batch_size=16, seed=4)
    assert torch.equal(torch.rand(1), before)
    b = train_place_head(z, p, pose, episode, frame, steps=5, batch_size=16, seed=4)
    c = train_place_head(z, p, pose, episode, frame, steps=5, batch_size=16, seed=5)
    assert np.array_equal(a.embed(z, p), b.embed(z, p))
    assert not np.allclose(a.embed(z, p), c.embed(z, p))


def test_a_recording_whose_runs_never_meet_is_refused_by_name():
    z, p, pose, episode, frame = _days(runs=2, places=10)
    pose[episode == 1, 1] += 5.0  # the second run drove elsewhere
    with pytest.raises(LspeError, match="place_descriptor learned: only 0 recorded frames"):
        train_place_head(z, p, pose, episode, frame, steps=2)


def test_a_head_round_trips_through_its_tensors():
    z, p, pose, episode, frame = _days(runs=3, places=20)
    head = train_place_head(z, p, pose, episode, frame, steps=5, batch_size=16)
    again = PlaceHead.from_tensors(head.tensors())
    np.testing.assert_array_equal(again.embed(z, p), head.embed(z, p))


@pytest.fixture(scope="module", params=["learned", "cnn"])
def learned_policy(request, tmp_path_factory, tiny_model, tiny_dataset):
    """A graph policy with a trained place descriptor (the head, or the cnn), on a tiny dataset whose runs
    drive one corridor."""
    from lspe_offline.policy.train import PolicyTrainConfig, train_policy

    root = tmp_path_factory.mktemp(request.param)
    model, data = tiny_model(), tiny_dataset(episodes=4, length=30)
    n = len(data.pose)
    frame = np.asarray(data.frame_index)
    data.pose[:] = np.stack([frame * 0.1, np.zeros(n), np.zeros(n)], 1).astype(np.float32)
    model.save(root / "lspe")
    cfg = PolicyTrainConfig(out=root / "run", checkpoint=root / "lspe", steps=20, batch_size=16, hidden_dim=32,
                            num_samples=4, ddim_steps=3, log_every=10, save_every=20,
                            feature_cache_dir=root / "cache", progress=False, device="cpu", learner="graph",
                            place_descriptor=request.param, place_cnn_steps=4, place_poses="odometry")
    train_policy(cfg, dataset=data, model=model)
    return cfg, data


def test_a_learned_policy_banks_the_heads_descriptors_and_runs_the_head_deployed(learned_policy):
    cfg, data = learned_policy
    policy = Policy.load(cfg.out / "policy")
    planner = policy.module.planner
    assert policy.config["planner"]["descriptor"] == planner.descriptor == cfg.place_descriptor
    assert isinstance(planner.head, PlaceCNN if cfg.place_descriptor == "cnn" else PlaceHead)
    obs = torch.from_numpy(data.images).permute(0, 3, 1, 2)
    with torch.inference_mode():
        z = policy.module.model.encode(obs)
        deployed = planner.place_descriptor(obs, z)
        # The bank holds the head's own descriptors of the recorded frames, so each finds itself.
        assert torch.allclose(deployed, planner.bank, atol=1e-5)
        assert torch.equal(planner.similarity(deployed).argmax(1), torch.arange(len(data.images)))
        direct = planner.head(obs) if cfg.place_descriptor == "cnn" else planner.head(z, thumbnail_descriptor(obs))
    torch.testing.assert_close(deployed, direct)
    actions, memory = policy.step_batch(data.images[:3], data.goal[:3], data.state[:3], data.action[:3],
                                        np.zeros((3, MEMORY_DIM), np.float32))
    assert np.isfinite(actions).all() and memory.shape == (3, MEMORY_DIM)


# ONNX once, for the network: the head's MLP goes through the same planner and exporter (suite time).
@pytest.mark.parametrize(("learned_policy", "name"),
                         [("learned", "policy.pt"), ("cnn", "policy.pt"), ("cnn", "policy.onnx")],
                         indirect=["learned_policy"])
def test_a_learned_policy_exports_with_its_head(learned_policy, tmp_path, name):
    from lspe_offline.policy.export import TOLERANCE, export_policy

    cfg, _ = learned_policy
    info = export_policy(cfg.out / "policy", tmp_path / name)
    assert (tmp_path / name).is_file() and info["max_abs_diff"] <= TOLERANCE
