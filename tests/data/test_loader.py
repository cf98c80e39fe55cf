"""The decoded cache and the window sampler: fingerprints, shapes, masks, episodes, determinism."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from lspe_offline.data.cache import DecodedDataset, dataset_fingerprint
from lspe_offline.data.convert import ConvertConfig, convert
from lspe_offline.data.sources import converted_path, open_training_data
from lspe_offline.data.windows import WindowSampler, iter_sequential
from test_convert import IMG, camera_green, write_bag

KEYS = {"obs_t", "obs_t1", "obs_tk", "obs_tk1", "mask_t1", "mask_tk", "mask_tk1", "action", "reward",
        "done", "goal", "state", "pose", "index", "episode"}


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("loader")
    bag = tmp / "runs.mcap"
    write_bag(bag, runs=3, steps=12, goal_topic=False)
    out = tmp / "ds"
    convert(bag, out, ConvertConfig(image_size=IMG, progress=False, goal=(50.0, 50.0)))
    return out


@pytest.fixture(scope="module")
def decoded(dataset_root: Path, tmp_path_factory: pytest.TempPathFactory) -> DecodedDataset:
    return DecodedDataset.open(dataset_root, cache_dir=tmp_path_factory.mktemp("cache"), progress=False)


def test_cache_matches_lerobot(decoded: DecodedDataset, dataset_root: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/test", root=dataset_root, video_backend="pyav")
    assert len(decoded) == ds.num_frames == 36 and decoded.num_episodes == 3
    assert decoded.images.dtype == np.uint8 and decoded.images.shape == (36, IMG, IMG, 3)
    assert isinstance(decoded.images, np.memmap)
    for i in (0, 13, 35):
        item = ds[i]
        ref = (item["observation.image"].numpy().transpose(1, 2, 0) * 255).round()
        assert np.abs(decoded.images[i].astype(float) - ref).mean() < 2.0
        np.testing.assert_allclose(decoded.action[i], item["action"].numpy())
        np.testing.assert_allclose(decoded.pose[i], item["observation.pose"].numpy())
    assert decoded.episode_from.tolist() == [0, 12, 24] and decoded.fps == 10
    assert decoded.done[[11, 23, 35]].tolist() == [1.0, 1.0, 1.0] and decoded.done.sum() == 3


def test_cache_reused_and_rebuilt_when_data_changes(dataset_root: Path, tmp_path: Path) -> None:
    first = DecodedDataset.open(dataset_root, cache_dir=tmp_path, progress=False)
    marker = first.root / "meta.json"
    mtime = marker.stat().st_mtime_ns
    again = DecodedDataset.open(dataset_root, cache_dir=tmp_path, progress=False)
    assert again.root == first.root and marker.stat().st_mtime_ns == mtime
    # Touching a data file changes the fingerprint: a new cache is built.
    data_file = next((dataset_root / "data").rglob("*.parquet"))
    before = dataset_fingerprint(dataset_root)
    st = data_file.stat()
    os.utime(data_file, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    try:
        assert dataset_fingerprint(dataset_root) != before
        rebuilt = DecodedDataset.open(dataset_root, cache_dir=tmp_path, progress=False)
        assert rebuilt.root != first.root and len(rebuilt) == len(first)
        # The decoded copy's fingerprint (the policy's feature-cache key, relabel's dataset check)
        # follows the data, and the image size it was decoded at.
        assert again.fingerprint == first.fingerprint and rebuilt.fingerprint != first.fingerprint
        small = DecodedDataset.open(dataset_root, cache_dir=tmp_path, image_size=16, progress=False)
        assert small.fingerprint not in (first.fingerprint, rebuilt.fingerprint)
    finally:
        os.utime(data_file, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_sampler_contract_and_masks(decoded: DecodedDataset) -> None:
    k = 5
    sampler = WindowSampler(decoded, horizon=k, batch_size=256, seed=0)
    batch = next(sampler)
    assert set(batch) == KEYS
    b = 256
    for name in ("obs_t", "obs_t1", "obs_tk", "obs_tk1"):
        assert batch[name].shape == (b, 3, IMG, IMG) and batch[name].dtype == torch.uint8
    for name in ("mask_t1", "mask_tk", "mask_tk1", "reward", "done"):
        assert batch[name].shape == (b,) and batch[name].dtype == torch.float32
    assert batch["action"].shape == (b, 2) and batch["pose"].shape == (b, 3)
    assert batch["goal"].shape == (b, 2) and batch["state"].shape == (b, 2)
    assert batch["index"].dtype == torch.int64 and batch["episode"].dtype == torch.int64
    t = batch["index"].numpy()
    ep = batch["episode"].numpy()
    last = decoded.episode_to[ep] - 1
    for name, off in (("mask_t1", 1), ("mask_tk", k), ("mask_tk1", k + 1)):
        np.testing.assert_array_equal(batch[name].numpy(), (t + off <= last).astype(np.float32))
    # Frames never cross episodes: the clamped frame is the episode's own (t+off or its last).
    for name, off in (("obs_tk", k), ("obs_tk1", k + 1)):
        want = np.minimum(t + off, last)
        np.testing.assert_array_equal(batch[name].numpy(),
                                      decoded.images[want].transpose(0, 3, 1, 2))
    assert (decoded.episode_index[np.minimum(t + k + 1, last)] == ep).all()
    np.testing.assert_array_equal(batch["action"].numpy(), decoded.action[t])
    assert batch["done"].numpy()[t == last].min() == 1.0


def test_sampler_deterministic_and_resumable(decoded: DecodedDataset) -> None:
    a = WindowSampler(decoded, batch_size=16, seed=7)
    b = WindowSampler(decoded, batch_size=16, seed=7)
    c = WindowSampler(decoded, batch_size=16, seed=8)
    ia, ib, ic = next(a)["index"], next(b)["index"], next(c)["index"]
    assert torch.equal(ia, ib) and not torch.equal(ia, ic)
    state = json.loads(json.dumps(a.state_dict()))
    expected = [next(a)["index"] for _ in range(3)]
    resumed = WindowSampler(decoded, batch_size=16, seed=0)
    resumed.load_state_dict(state)
    assert all(torch.equal(x, next(resumed)["index"]) for x in expected)


def test_iter_sequential_covers_every_frame_in_order(decoded: DecodedDataset) -> None:
    batches = list(iter_sequential(decoded, batch_size=10))
    assert [len(x["index"]) for x in batches] == [10, 10, 10, 6]
    assert torch.cat([x["index"] for x in batches]).tolist() == list(range(len(decoded)))
    assert set(batches[0]) == KEYS


def test_cache_image_is_nearest_camera_frame(decoded: DecodedDataset) -> None:
    # Frame 0 of episode 0 is at 5 ms after the first camera frame (index 0).
    assert abs(decoded.images[0, ..., 1].mean() - camera_green(0)) < 8
    assert abs(decoded.images[0, ..., 0].mean() - 200) < 8


def test_open_training_data_converts_a_bag_once(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    import logging

    bag = tmp_path / "runs.mcap"
    write_bag(bag, runs=1, steps=10)
    cfg = ConvertConfig(image_size=IMG, progress=False)
    with caplog.at_level(logging.INFO, logger="lspe_offline.data.sources"):
        first = open_training_data(bag, cache_dir=tmp_path / "cache", convert_cfg=cfg)
        assert "converting" in caplog.text
        caplog.clear()
        second = open_training_data(bag, cache_dir=tmp_path / "cache", convert_cfg=cfg)
        assert "reusing" in caplog.text
    assert len(first) == len(second) == 10 and first.root == second.root
    assert converted_path(bag, tmp_path / "cache", cfg).is_dir()
    # A LeRobot root passes straight to the cache.
    root = converted_path(bag, tmp_path / "cache", cfg)
    assert len(open_training_data(root, cache_dir=tmp_path / "cache")) == 10


def test_foreign_dataset_without_our_keys(tmp_path: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = {"observation.images.top": {"dtype": "video", "shape": (32, 32, 3),
                                        "names": ["height", "width", "channel"]},
             "action": {"dtype": "float32", "shape": (3,), "names": None},
             "reward": {"dtype": "float32", "shape": (1,), "names": None}}
    root = tmp_path / "foreign"
    ds = LeRobotDataset.create("x/foreign", fps=10, features=feats, root=root, use_videos=True,
                               streaming_encoding=True)
    rng = np.random.default_rng(0)
    for _ in range(2):
        for i in range(8):
            ds.add_frame({"observation.images.top": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
                          "action": np.full(3, i, np.float32),
                          "reward": np.array([float(i == 7)], np.float32), "task": "t"})
        ds.save_episode()
    ds.finalize()
    from lspe_offline.data.dataset_info import dataset_info

    info = dataset_info(root)
    assert info.camera["key"] == "observation.images.top" and info.reward_key == "reward"
    assert info.episodes == 2 and info.frames == 16 and info.reward_total == pytest.approx(2.0)
    assert info.usable["pretrain"] == "yes" and info.conversion is None
    assert "without hindsight goals" in info.usable["train-policy"]
    assert "previous frame's state" in info.usable["train-policy"]
    dec = DecodedDataset.open(root, cache_dir=tmp_path / "cache", progress=False)
    assert dec.images.shape == (16, 32, 32, 3) and dec.action.shape == (16, 3)
    assert np.isnan(dec.pose).all() and (dec.goal == 0).all()
    assert dec.done.tolist() == [0.0] * 7 + [1.0] + [0.0] * 7 + [1.0]
    assert dec.success.sum() == 2 and dec.meta["present"]["observation.pose"] is False
    batch = next(WindowSampler(dec, horizon=3, batch_size=4))
    assert batch["obs_t"].shape == (4, 3, 32, 32)


def test_info_says_what_a_dataset_lacks(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lspe_offline_cli.main import main

    feats = {"observation.state": {"dtype": "float32", "shape": (4,), "names": None}}
    root = tmp_path / "states_only"
    ds = LeRobotDataset.create("x/states", fps=5, features=feats, root=root, use_videos=False)
    for i in range(3):
        ds.add_frame({"observation.state": np.full(4, i, np.float32), "task": "t"})
    ds.save_episode()
    ds.finalize()
    assert main(["info", str(root)]) == 0
    out = capsys.readouterr().out
    needs = "no: needs an image or video feature, 'action', a reward ('next.reward' or 'reward')"
    assert f"pretrain:      {needs}" in out and f"train-policy:  {needs}" in out


def test_one_cache_root_for_decoded_data_bags_and_features(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                                           caplog: pytest.LogCaptureFixture) -> None:
    from lspe_offline.data import cache
    from lspe_offline.policy import features

    monkeypatch.delenv("LSPE_CACHE", raising=False)
    monkeypatch.setenv("LSPE_CACHE_DIR", str(tmp_path / "root"))
    assert cache.default_cache_dir() == tmp_path / "root"
    assert features.default_cache_dir is cache.default_cache_dir  # features/ under the same root
    # The features' old variable still works, once warned, when the new one is unset.
    monkeypatch.delenv("LSPE_CACHE_DIR")
    monkeypatch.setenv("LSPE_CACHE", str(tmp_path / "old"))
    monkeypatch.setattr(cache, "_deprecation_said", False)
    with caplog.at_level("WARNING", logger="lspe_offline.data.cache"):
        assert cache.default_cache_dir() == cache.default_cache_dir() == tmp_path / "old"
    assert caplog.text.count("$LSPE_CACHE is deprecated") == 1
