"""The ``cnn`` place descriptor: a small network over the frame, trained on the map's poses with frames
made to look like other days (issue #22)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lspe_offline.policy.inference import Policy
from lspe_offline.policy.place_head import PlaceCNN, day_augment, standardise_frames, train_place_cnn
from lspe_offline.policy.planner import MEMORY_DIM


def _corridor(runs: int = 4, places: int = 16, side: int = 32, seed: int = 0):
    """Frames (uint8 [N, side, side, 3]) of runs along one corridor of ``places`` places 0.3 m apart, each
    place a fine texture of its own, each frame seen on a day of its own: a light gain per channel, the
    camera up to 3 px elsewhere and a block of one colour in front, drawn anew for every frame."""
    rng = np.random.default_rng(seed)
    texture = rng.uniform(40, 215, size=(places, side // 2, side // 2, 3)).repeat(2, 1).repeat(2, 2)
    frames, pose, episode, frame = [], [], [], []
    for r in range(runs):
        x = texture * rng.uniform(0.6, 1.3, size=(places, 1, 1, 3))
        for i in range(places):
            x[i] = np.roll(x[i], tuple(rng.integers(-3, 4, size=2)), axis=(0, 1))
            y, c = rng.integers(0, side // 2, size=2)
            x[i, y:y + side // 2, c:c + side // 3] = rng.uniform(0, 255, size=3)
        frames.append(x)
        pose.append(np.stack([np.arange(places) * 0.3, np.zeros(places), np.zeros(places)], 1))
        episode.append(np.full(places, r))
        frame.append(np.arange(places))
    return (np.concatenate(frames).clip(0, 255).astype(np.uint8), np.concatenate(pose),
            np.concatenate(episode), np.concatenate(frame))


def test_a_gain_on_each_channel_leaves_the_descriptor_unchanged():
    torch.manual_seed(0)
    net = PlaceCNN(width=8, out=16).eval()
    obs = torch.randint(20, 120, (3, 3, 32, 32)).float()
    gained = obs * torch.tensor([1.5, 0.7, 2.0])[None, :, None, None]
    with torch.no_grad():
        torch.testing.assert_close(net(gained), net(obs), atol=2e-3, rtol=0)
        assert not torch.allclose(net(obs.flip(-1)), net(obs), atol=1e-3)  # the view itself still counts
    assert torch.allclose(standardise_frames(obs).mean(dim=(2, 3)), torch.zeros(3, 3), atol=1e-5)


def test_day_augment_is_seeded_and_changes_each_frame_within_range():
    obs = torch.randint(0, 256, (8, 3, 64, 64), dtype=torch.uint8)
    a = day_augment(obs, torch.Generator().manual_seed(1))
    b = day_augment(obs, torch.Generator().manual_seed(1))
    c = day_augment(obs, torch.Generator().manual_seed(2))
    assert a.shape == obs.shape and torch.equal(a, b) and not torch.equal(a, c)
    assert float(a.min()) >= 0.0 and float(a.max()) <= 255.0
    assert ((a - obs.float()).abs().mean(dim=(1, 2, 3)) > 1.0).all()


def test_the_cnn_finds_a_place_across_days_where_raw_pixels_do_not():
    images, pose, episode, frame = _corridor()
    net = train_place_cnn(images, pose, episode, frame, steps=150, batch_size=32, seed=0, width=8, out=32)
    query = episode == 0

    def hits(desc: np.ndarray) -> float:
        desc = desc / np.linalg.norm(desc, axis=1, keepdims=True)
        found = pose[~query][(desc[query] @ desc[~query].T).argmax(1), 0]
        return float(np.mean(np.abs(found - pose[query, 0]) < 0.31))

    raw = standardise_frames(torch.from_numpy(images).permute(0, 3, 1, 2)).flatten(1).numpy()
    learned = net.embed(images)
    assert np.allclose(np.linalg.norm(learned, axis=1), 1.0, atol=1e-5)
    assert hits(learned) > hits(raw) + 0.2
    assert hits(learned) > 0.8


def test_the_cnn_is_seeded_and_round_trips_through_its_tensors():
    images, pose, episode, frame = _corridor(runs=3, places=8)
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    a = train_place_cnn(images, pose, episode, frame, steps=3, batch_size=8, seed=4, width=4, out=8)
    assert torch.equal(torch.rand(1), before)
    b = train_place_cnn(images, pose, episode, frame, steps=3, batch_size=8, seed=4, width=4, out=8)
    c = train_place_cnn(images, pose, episode, frame, steps=3, batch_size=8, seed=5, width=4, out=8)
    assert np.array_equal(a.embed(images), b.embed(images))
    assert not np.allclose(a.embed(images), c.embed(images))
    np.testing.assert_array_equal(PlaceCNN.from_tensors(a.tensors()).embed(images), a.embed(images))


@pytest.fixture(scope="module")
def cnn_policy(tmp_path_factory, tiny_model, tiny_dataset):
    """A graph policy with the cnn descriptor, on a tiny dataset whose runs drive one corridor."""
    from lspe_offline.policy.train import PolicyTrainConfig, train_policy

    root = tmp_path_factory.mktemp("cnn")
    model, data = tiny_model(), tiny_dataset(episodes=4, length=30)
    n = len(data.pose)
    data.pose[:] = np.stack([np.asarray(data.frame_index) * 0.1, np.zeros(n), np.zeros(n)], 1).astype(np.float32)
    model.save(root / "lspe")
    cfg = PolicyTrainConfig(out=root / "run", checkpoint=root / "lspe", steps=20, batch_size=16, hidden_dim=32,
                            num_samples=4, ddim_steps=3, log_every=10, save_every=20,
                            feature_cache_dir=root / "cache", progress=False, device="cpu", learner="graph",
                            place_descriptor="cnn", place_cnn_steps=4, place_poses="odometry")
    train_policy(cfg, dataset=data, model=model)
    return cfg, data


def test_a_cnn_policy_banks_the_networks_descriptors_and_runs_it_deployed(cnn_policy):
    cfg, data = cnn_policy
    policy = Policy.load(cfg.out / "policy")
    planner = policy.module.planner
    assert policy.config["planner"]["descriptor"] == planner.descriptor == "cnn"
    assert isinstance(planner.head, PlaceCNN)
    obs = torch.from_numpy(data.images).permute(0, 3, 1, 2)
    with torch.inference_mode():
        deployed = planner.place_descriptor(obs, policy.module.model.encode(obs))
        assert torch.allclose(deployed, planner.bank, atol=1e-5)
        torch.testing.assert_close(deployed, planner.head(obs))
    actions, memory = policy.step_batch(data.images[:3], data.goal[:3], data.state[:3], data.action[:3],
                                        np.zeros((3, MEMORY_DIM), np.float32))
    assert np.isfinite(actions).all() and memory.shape == (3, MEMORY_DIM)


@pytest.mark.parametrize("name", ["policy.pt", "policy.onnx"])
def test_a_cnn_policy_exports_with_its_network(cnn_policy, tmp_path, name):
    from lspe_offline.policy.export import TOLERANCE, export_policy

    cfg, _ = cnn_policy
    info = export_policy(cfg.out / "policy", tmp_path / name)
    assert (tmp_path / name).is_file() and info["max_abs_diff"] <= TOLERANCE
