"""Batches of windows within episodes, gathered from the decoded cache: the trainer's loader.

One batch holds what LSPE's objectives need for a transition t (DESIGN.md):
s_t, s_{t+1} (bisimulation's next state), s_{t+k} (the D-SPN target) and
s_{t+k+1} (the next state's future), plus a_t, r_t, done, goal, state, pose.

Contract (``WindowSampler`` and ``iter_sequential`` yield the same keys):

- ``obs_t, obs_t1, obs_tk, obs_tk1``: uint8 [B, 3, H, W], frames t, t+1, t+k,
  t+k+1 of t's episode; an offset past the episode's last frame clamps to it
  (so a window never shows another episode's frame, but a clamped frame is not
  the frame the offset names);
- ``mask_t1, mask_tk, mask_tk1``: float32 [B], 1.0 where that offset stays in the
  episode. A consumer must honour them where a clamped frame would be wrong:
  pretraining's Eq. 5 keeps only ``mask_tk`` items and the inverse-dynamics head
  only ``mask_t1`` items, while Eq. 7 takes the clamped s_{t+1} of a last frame
  as an absorbing state (:mod:`lspe_offline.model.pretrain` says why);
- ``action`` [B, A], ``reward`` [B], ``done`` [B] (float32, of transition t),
  ``goal`` [B, 2], ``state`` [B, S], ``pose`` [B, 3] (at t), float32;
- ``index`` int64 [B] (global frame index of t), ``episode`` int64 [B].

Images are gathered with one fancy index over the memory map for all four
offsets at once, which is what makes this loader fast (``bench/loader.py``).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import torch

from lspe_offline.data.cache import DecodedDataset


def gather(dataset: DecodedDataset, t: np.ndarray, horizon: int, device: str | torch.device = "cpu",
           pin_memory: bool = False) -> dict[str, torch.Tensor]:
    """The batch for transition indices ``t`` (global frame indices)."""
    t = np.asarray(t, dtype=np.int64)
    last = dataset.episode_last[t]
    offsets = {"t1": 1, "tk": horizon, "tk1": horizon + 1}
    idx = {name: np.minimum(t + off, last) for name, off in offsets.items()}
    b = len(t)
    frames = dataset.images[np.concatenate([t, idx["t1"], idx["tk"], idx["tk1"]])]
    obs = torch.from_numpy(np.ascontiguousarray(frames.transpose(0, 3, 1, 2)))
    batch: dict[str, torch.Tensor] = {
        "obs_t": obs[:b], "obs_t1": obs[b:2 * b], "obs_tk": obs[2 * b:3 * b], "obs_tk1": obs[3 * b:],
    }
    for name, off in offsets.items():
        batch[f"mask_{name}"] = torch.from_numpy((t + off <= last).astype(np.float32))
    batch["action"] = torch.from_numpy(dataset.action[t])
    batch["reward"] = torch.from_numpy(dataset.reward[t].astype(np.float32, copy=False))
    batch["done"] = torch.from_numpy(dataset.done[t].astype(np.float32, copy=False))
    batch["goal"] = torch.from_numpy(dataset.goal[t])
    batch["state"] = torch.from_numpy(dataset.state[t])
    batch["pose"] = torch.from_numpy(dataset.pose[t])
    batch["index"] = torch.from_numpy(t)
    batch["episode"] = torch.from_numpy(dataset.episode_index[t])
    if pin_memory and torch.cuda.is_available():
        batch = {k: v.pin_memory() for k, v in batch.items()}
    if str(device) != "cpu":
        batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
    return batch


class WindowSampler:
    """An endless iterator of batches of windows, transitions drawn uniformly over frames.

    Draws come from a numpy ``Generator`` seeded with ``seed``; ``state_dict()``
    / ``load_state_dict()`` save and restore it so a resumed run draws the same
    batches it would have drawn.

    Sharded (``world_size`` > 1, one sampler per data-parallel process): every
    process draws the same global batch of ``batch_size`` transitions and
    gathers only the ``rank``-th of ``world_size`` equal parts, so the processes
    together see what one process sees, and the saved state is the same on all.
    """

    def __init__(self, dataset: DecodedDataset, horizon: int = 5, batch_size: int = 64,
                 seed: int = 0, device: str | torch.device = "cpu", pin_memory: bool = False,
                 rank: int = 0, world_size: int = 1):
        if len(dataset) == 0:
            raise ValueError("WindowSampler needs a non-empty dataset")
        if horizon < 1 or batch_size < 1:
            raise ValueError(f"horizon and batch_size must be >= 1 (got {horizon}, {batch_size})")
        if batch_size % world_size or not 0 <= rank < world_size:
            raise ValueError(f"a global batch of {batch_size} does not split into {world_size} equal "
                             f"shards (or rank {rank} is not one of them)")
        self.dataset = dataset
        self.horizon = horizon
        self.batch_size = batch_size
        self.seed = seed
        self.device = device
        self.pin_memory = pin_memory
        per_rank = batch_size // world_size
        self.shard = slice(rank * per_rank, (rank + 1) * per_rank)
        self.rng = np.random.default_rng(seed)
        self.batches_drawn = 0

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        return self

    def __next__(self) -> dict[str, torch.Tensor]:
        return self.sample()

    def sample(self) -> dict[str, torch.Tensor]:
        t = self.rng.integers(0, len(self.dataset), size=self.batch_size)[self.shard]
        self.batches_drawn += 1
        return gather(self.dataset, t, self.horizon, self.device, self.pin_memory)

    def state_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "rng": self.rng.bit_generator.state,
                "batches_drawn": self.batches_drawn, "horizon": self.horizon,
                "batch_size": self.batch_size}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rng = np.random.default_rng(state["seed"])
        self.rng.bit_generator.state = state["rng"]
        self.seed = state["seed"]
        self.batches_drawn = int(state["batches_drawn"])


def iter_sequential(dataset: DecodedDataset, batch_size: int = 256, horizon: int = 5,
                    device: str | torch.device = "cpu") -> Iterator[dict[str, torch.Tensor]]:
    """Every frame once, in order, in batches of consecutive frames (the last one may be short)."""
    for start in range(0, len(dataset), batch_size):
        t = np.arange(start, min(start + batch_size, len(dataset)), dtype=np.int64)
        yield gather(dataset, t, horizon, device)
