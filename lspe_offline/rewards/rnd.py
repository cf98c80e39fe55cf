"""Random Network Distillation bonus (Burda et al. 2019), trained on the recorded data.

A fixed, randomly initialised target network f and a predictor f̂ trained to
match it on the dataset's observations. The bonus of the transition t → t+1
is the predictor's error on the *next* observation,
``‖f̂(s_{t+1}) − f(s_{t+1})‖²``: small where the data is dense, large where the
robot rarely went. As in the paper, observations are whitened per pixel and
clipped to [−5, 5], and the intrinsic reward is divided by the standard
deviation of the intrinsic *return* (a per-episode discounted forward sum with
γ_int = 0.99). Offline, "running" std means the std over the whole dataset,
which is what the running estimate converges to after one pass.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from lspe_offline.progress import ProgressBar
from lspe_offline.rewards.conv import BaselineConfig, ConvFeatures, image_batch


@dataclass
class RNDConfig(BaselineConfig):
    """Knobs of the RND baseline."""

    lr: float = 1e-4
    """Adam learning rate of the predictor (Burda et al. use 1e-4)."""
    gamma_int: float = 0.99
    """Discount of the intrinsic return whose std normalises the bonus."""
    stats_frames: int = 4096
    """Frames used to estimate the per-pixel observation mean/std."""


class RNDNetworks(nn.Module):
    """The frozen target f and the trained predictor f̂ (deeper head, as in the paper)."""

    def __init__(self, image_hw: tuple[int, int], feature_dim: int):
        super().__init__()
        self.target = ConvFeatures(image_hw, feature_dim)
        self.predictor = nn.Sequential(
            ConvFeatures(image_hw, 512), nn.ReLU(),
            nn.Linear(512, 512), nn.ReLU(), nn.Linear(512, feature_dim),
        )
        self.target.requires_grad_(False)
        self.register_buffer("obs_mean", torch.zeros(3, *image_hw))
        self.register_buffer("obs_std", torch.ones(3, *image_hw))

    def whiten(self, images_uint8: torch.Tensor) -> torch.Tensor:
        x = image_batch(images_uint8)
        return ((x - self.obs_mean) / self.obs_std).clamp_(-5.0, 5.0)

    def error(self, images_uint8: torch.Tensor) -> torch.Tensor:
        """Per-image prediction error ‖f̂(s) − f(s)‖² (mean over features), [B]."""
        x = self.whiten(images_uint8)
        return (self.predictor(x) - self.target(x)).square().mean(-1)


def intrinsic_return_std(bonus: np.ndarray, episode_index: np.ndarray, gamma: float) -> float:
    """Std of the per-episode discounted forward sum R_t = γ·R_{t−1} + r_t (Burda et al.'s filter)."""
    returns = np.empty_like(bonus, dtype=np.float64)
    running = 0.0
    for i, r in enumerate(bonus):
        if i == 0 or episode_index[i] != episode_index[i - 1]:
            running = 0.0
        running = gamma * running + float(r)
        returns[i] = running
    std = float(returns.std())
    return std if std > 1e-12 else 1.0


def rnd_bonus(images: np.ndarray, successor: np.ndarray, episode_index: np.ndarray,
              cfg: RNDConfig, seed: int, device: str = "cpu", batch_size: int = 256,
              progress: bool = True) -> tuple[np.ndarray, float, dict]:
    """Train RND on ``images`` and score every transition.

    ``successor[t]`` is the row of s_{t+1} or −1 at an episode end (bonus 0).
    Returns (raw bonus [N], normaliser, training stats).
    """
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    hw = images.shape[1:3]
    nets = RNDNetworks(hw, cfg.feature_dim).to(device)
    has_next = np.flatnonzero(successor >= 0)
    next_rows = successor[has_next]

    pick = torch.randperm(len(next_rows), generator=generator)[: cfg.stats_frames].numpy()
    sample = image_batch(torch.from_numpy(images[np.sort(next_rows[pick])]))
    nets.obs_mean.copy_(sample.mean(0).to(device))
    nets.obs_std.copy_(sample.std(0).clamp_min(1e-3).to(device))

    optimiser = torch.optim.Adam(nets.predictor.parameters(), lr=cfg.lr)
    losses = []
    started = time.perf_counter()
    for _ in ProgressBar(range(cfg.steps), desc="rnd train", disable=not progress, leave=False):
        rows = next_rows[torch.randint(len(next_rows), (cfg.batch_size,), generator=generator).numpy()]
        loss = nets.error(torch.from_numpy(images[rows]).to(device)).mean()
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        losses.append(float(loss.detach()))

    train_seconds = time.perf_counter() - started
    started = time.perf_counter()
    bonus = np.zeros(len(images), dtype=np.float32)
    nets.eval()
    with torch.inference_mode():
        for start in ProgressBar(range(0, len(has_next), batch_size), desc="rnd score",
                          disable=not progress, leave=False):
            rows = has_next[start:start + batch_size]
            err = nets.error(torch.from_numpy(images[successor[rows]]).to(device))
            bonus[rows] = err.cpu().numpy()
    normaliser = intrinsic_return_std(bonus, episode_index, cfg.gamma_int)
    stats = {"loss_first": losses[0] if losses else None, "loss_last": losses[-1] if losses else None,
             "train_seconds": train_seconds, "score_seconds": time.perf_counter() - started}
    return bonus, normaliser, stats
