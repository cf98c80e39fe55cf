"""The ``cnn`` place descriptor: a small network over the frame, trained on the map's poses with frames
made to look like other days (issue #22). A policy with it is tested beside the learned head's, in
test_place_head.py."""

from __future__ import annotations

import numpy as np
import torch

from lspe_offline.policy.place_head import PlaceCNN, day_augment, standardise_frames, train_place_cnn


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
