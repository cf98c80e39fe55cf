"""Benchmark: relabel throughput, ERF (M = 8, 10 DDIM steps) and RND, in one run.

What is timed is :func:`lspe_offline.rewards.relabel.relabel` on an in-memory
dataset of random 64x64 frames (data loading is the data stage's cost and is
not timed), with an LSPE model of the default architecture (untrained weights
cost the same as trained ones):

- ERF: ``--bonus lspe --direction random``: every frame encoded once, M = 8
  D-SPN samples of 10 DDIM steps, Eqs. 8–10, normalisation.
- RND: ``--bonus rnd``: scoring every transition (target and predictor
  forward passes) is the transitions/s figure; predictor training is a fixed
  cost independent of the dataset's size and is printed separately (seconds
  per step), both as timed inside :func:`lspe_offline.rewards.rnd.rnd_bonus`.

One torch thread by default: on a shared 2-core machine, two threads contend
with other processes and run several times slower.

    python bench/relabel.py [--frames 2048] [--batch-size 256] [--threads 1]

Prints ``RESULT erf_transitions_per_s value=<x> target=2000 ok|short`` and
``RESULT rnd_transitions_per_s value=<x> target=2000 ok|short``.
"""

from __future__ import annotations

import argparse
import time
from types import SimpleNamespace

import numpy as np

TARGET = 2000.0


def synthetic_dataset(frames: int, episode_length: int, size: int, seed: int) -> SimpleNamespace:
    rng = np.random.default_rng(seed)
    frame = np.arange(frames) % episode_length
    return SimpleNamespace(
        images=rng.integers(0, 256, (frames, size, size, 3), dtype=np.uint8),
        action=rng.uniform(-0.5, 1.0, (frames, 2)).astype(np.float32),
        reward=(frame == episode_length - 1).astype(np.float32),
        done=frame == episode_length - 1,
        goal=rng.normal(size=(frames, 2)).astype(np.float32),
        state=rng.normal(size=(frames, 2)).astype(np.float32),
        pose=rng.normal(size=(frames, 3)).astype(np.float32),
        episode_index=np.arange(frames) // episode_length, frame_index=frame, fps=10.0,
        fingerprint=f"bench-{frames}-{seed}", root=None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2048)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--rnd-steps", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2, help="torch threads (both cores)")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    import torch

    from lspe_offline.model.lspe import LSPEModel, ModelConfig
    from lspe_offline.rewards.relabel import RelabelConfig, relabel

    torch.set_num_threads(args.threads)
    data = synthetic_dataset(args.frames, 200, 64, 0)
    model = LSPEModel(ModelConfig(), seed=0).to(args.device).eval()
    base = dict(device=args.device, batch_size=args.batch_size, progress=False, num_samples=8,
                ddim_steps=10, seed=0)
    relabel(RelabelConfig(bonus="lspe", **base), dataset=synthetic_dataset(args.batch_size, 200, 64, 1),
            model=model, write=False)

    t = time.perf_counter()
    erf = relabel(RelabelConfig(bonus="lspe", **base), dataset=data, model=model, write=False)
    erf_s = time.perf_counter() - t
    transitions = int(erf.meta["transitions_with_bonus"])
    erf_rate = transitions / erf_s
    print(f"erf: {transitions} transitions in {erf_s:.2f} s (M=8, 10 DDIM steps, batch "
          f"{args.batch_size}, {args.threads} threads)")

    rnd = relabel(RelabelConfig(bonus="rnd", steps=args.rnd_steps, **base), dataset=data, write=False)
    timing = rnd.meta["training"]
    rnd_rate = transitions / timing["score_seconds"]
    print(f"rnd: {transitions} transitions scored in {timing['score_seconds']:.2f} s; predictor "
          f"training {timing['train_seconds'] / max(1, args.rnd_steps):.3f} s/step "
          f"(batch {args.batch_size // 2}); normaliser {rnd.meta['normaliser']:.3g}")

    verdict = lambda x: "ok" if x >= TARGET else "short"  # noqa: E731
    print(f"RESULT erf_transitions_per_s value={erf_rate:.0f} target={TARGET:.0f} {verdict(erf_rate)}")
    print(f"RESULT rnd_transitions_per_s value={rnd_rate:.0f} target={TARGET:.0f} {verdict(rnd_rate)}")


if __name__ == "__main__":
    main()
