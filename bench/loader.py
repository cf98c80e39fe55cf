"""Bench of the training loader: ``WindowSampler`` on the decoded cache vs ``LeRobotDataset`` + DataLoader.

Both read the same converted dataset (64x64 video) and deliver the same
content per item: frames t, t+1, t+k, t+k+1 plus action and reward (for
LeRobot through ``delta_timestamps``). Also printed: the cache's one-time
build rate (PyAV front-to-back decode) against LeRobot's per-item decode rate,
which is why the cache decodes with PyAV directly.

Usage: ``python bench/loader.py [--frames 1200] [--batches 200]``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def make_dataset(root: Path, frames: int, episode_len: int = 200, seed: int = 0) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lspe_offline.data import features as F
    from lspe_offline.data.lerobot_writer import dataset_features

    rng = np.random.default_rng(seed)
    ds = LeRobotDataset.create("bench/loader", fps=10, features=dataset_features(64), root=root,
                               robot_type="unitree_go2", use_videos=True, streaming_encoding=True)
    base = rng.integers(0, 255, (64, 256, 3), dtype=np.uint8)
    for start in range(0, frames, episode_len):
        n = min(episode_len, frames - start)
        for i in range(n):
            z2 = np.zeros(2, np.float32)
            ds.add_frame({F.IMAGE: np.ascontiguousarray(base[:, i % 192: i % 192 + 64]),
                          F.STATE: z2, F.GOAL: z2, F.POSE: np.zeros(3, np.float32),
                          F.ACTION: rng.standard_normal(2).astype(np.float32),
                          F.REWARD: np.array([float(i == n - 1)], np.float32),
                          F.DONE: np.array([i == n - 1]), F.SUCCESS: np.array([False]),
                          "task": "bench"})
        ds.save_episode()
    ds.finalize()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1200)
    parser.add_argument("--batches", type=int, default=200, help="sampler batches to time")
    parser.add_argument("--baseline-batches", type=int, default=3)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--horizon", type=int, default=5)
    args = parser.parse_args()
    os.environ.setdefault("SVT_LOG", "1")
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lspe_offline.data.cache import DecodedDataset
    from lspe_offline.data.windows import WindowSampler

    with tempfile.TemporaryDirectory(prefix="bench_loader_") as tmp:
        root = Path(tmp) / "ds"
        make_dataset(root, args.frames)

        t = time.perf_counter()
        dec = DecodedDataset.open(root, cache_dir=Path(tmp) / "cache", progress=False)
        build_s = time.perf_counter() - t
        sampler = WindowSampler(dec, horizon=args.horizon, batch_size=args.batch_size, seed=0)
        next(sampler)
        t = time.perf_counter()
        for _ in range(args.batches):
            batch = next(sampler)
        ours = args.batches / (time.perf_counter() - t)
        assert batch["obs_tk1"].shape == (args.batch_size, 3, 64, 64)

        k = args.horizon / 10.0
        lr = LeRobotDataset("bench/loader", root=root, video_backend="pyav",
                            delta_timestamps={"observation.image": [0.0, 0.1, k, k + 0.1]})
        # Items near an episode end clamp (LeRobot pads), as the sampler does.
        loader = torch.utils.data.DataLoader(lr, batch_size=args.batch_size, shuffle=True,
                                             num_workers=0, generator=torch.Generator().manual_seed(0))
        it = iter(loader)
        t = time.perf_counter()
        for _ in range(args.baseline_batches):
            item = next(it)
        base = args.baseline_batches / (time.perf_counter() - t)
        assert item["observation.image"].shape[1] == 4
        single = LeRobotDataset("bench/loader", root=root, video_backend="pyav")
        t = time.perf_counter()
        for i in range(0, 200):
            single[(i * 37) % len(single)]
        lerobot_decode_fps = 200 / (time.perf_counter() - t)

    ratio = ours / base
    cache_fps = args.frames / build_s
    print(f"dataset: {args.frames} frames 64x64; batch {args.batch_size}, horizon {args.horizon}")
    print(f"RESULT sampler_batches_per_s value={ours:.4g} target=- ok")
    print(f"RESULT lerobot_dataloader_batches_per_s value={base:.4g} target=- ok")
    print(f"RESULT loader_speedup value={ratio:.4g} target=>=50 {'ok' if ratio >= 50 else 'short'}")
    print(f"RESULT cache_build_frames_per_s value={cache_fps:.4g} target=- ok")
    print(f"RESULT lerobot_item_decode_frames_per_s value={lerobot_decode_fps:.4g} target=- "
          f"{'ok' if cache_fps > lerobot_decode_fps else 'short'}")


if __name__ == "__main__":
    main()
