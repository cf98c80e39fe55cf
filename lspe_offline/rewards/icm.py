"""Intrinsic Curiosity Module bonus (Pathak et al. 2017), trained on the recorded data.

An encoder φ, an inverse model g(φ(s_t), φ(s_{t+1})) → a_t and a forward model
f(φ(s_t), a_t) → φ(s_{t+1}), trained with ``(1 − β)·L_I + β·L_F`` (β = 0.2).
The bonus is the forward model's error in φ's own feature space,
``η/2 · ‖f(φ(s_t), a_t) − φ(s_{t+1})‖²``. Actions are continuous here
(forward speed, yaw rate), so L_I is the mean squared error of the action
scaled to [−1, 1]. The forward loss does not move φ's target (stop-gradient),
so φ is shaped by the inverse model and cannot collapse to make L_F trivially
zero. η is not a free constant: like F, the bonus is divided by its dataset
std and scaled by the relabel's β.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from lspe_offline.progress import ProgressBar
from lspe_offline.rewards.conv import BaselineConfig, ConvFeatures, image_batch
from lspe_offline.robot import VX_LIMITS, WZ_LIMITS


@dataclass
class ICMConfig(BaselineConfig):
    """Knobs of the ICM baseline."""

    lr: float = 1e-3
    """Adam learning rate of encoder, inverse and forward models (Pathak et al. use 1e-3)."""
    forward_weight: float = 0.2
    """β between the losses: (1 − β)·L_I + β·L_F."""


def scale_actions(action: np.ndarray) -> np.ndarray:
    """(vx, wz) in the robot's limits → [−1, 1]^2."""
    low = np.array([VX_LIMITS[0], WZ_LIMITS[0]], dtype=np.float32)
    high = np.array([VX_LIMITS[1], WZ_LIMITS[1]], dtype=np.float32)
    return np.clip(2.0 * (action - low) / (high - low) - 1.0, -1.0, 1.0).astype(np.float32)


class ICMNetworks(nn.Module):
    """φ, the inverse model and the forward model."""

    def __init__(self, image_hw: tuple[int, int], feature_dim: int, action_dim: int = 2):
        super().__init__()
        self.encoder = ConvFeatures(image_hw, feature_dim, activation=nn.ELU)
        self.inverse = nn.Sequential(nn.Linear(2 * feature_dim, 256), nn.ReLU(),
                                     nn.Linear(256, action_dim), nn.Tanh())
        self.forward_model = nn.Sequential(nn.Linear(feature_dim + action_dim, 256), nn.ReLU(),
                                           nn.Linear(256, feature_dim))

    def losses(self, obs: torch.Tensor, next_obs: torch.Tensor, action: torch.Tensor):
        """(inverse loss [B], forward error [B]) for uint8 image batches and scaled actions."""
        phi = self.encoder(image_batch(obs))
        phi_next = self.encoder(image_batch(next_obs))
        inverse = (self.inverse(torch.cat([phi, phi_next], -1)) - action).square().mean(-1)
        predicted = self.forward_model(torch.cat([phi, action], -1))
        forward = 0.5 * (predicted - phi_next.detach()).square().sum(-1)
        return inverse, forward


def icm_bonus(images: np.ndarray, action: np.ndarray, successor: np.ndarray, cfg: ICMConfig,
              seed: int, device: str = "cpu", batch_size: int = 256,
              progress: bool = True) -> tuple[np.ndarray, dict]:
    """Train ICM on the dataset's transitions and score each one.

    Returns (raw bonus [N] with 0 at episode ends, training stats). The caller
    normalises it like F.
    """
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    nets = ICMNetworks(images.shape[1:3], cfg.feature_dim, action.shape[1]).to(device)
    scaled = torch.from_numpy(scale_actions(action))
    rows_all = np.flatnonzero(successor >= 0)
    optimiser = torch.optim.Adam(nets.parameters(), lr=cfg.lr)
    history = []
    for _ in ProgressBar(range(cfg.steps), desc="icm train", disable=not progress, leave=False):
        rows = rows_all[torch.randint(len(rows_all), (cfg.batch_size,), generator=generator).numpy()]
        inverse, forward = nets.losses(torch.from_numpy(images[rows]).to(device),
                                       torch.from_numpy(images[successor[rows]]).to(device),
                                       scaled[rows].to(device))
        loss = (1 - cfg.forward_weight) * inverse.mean() + cfg.forward_weight * forward.mean()
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        # detach: a float of a tensor that needs grad makes torch warn on every step.
        history.append((float(inverse.detach().mean()), float(forward.detach().mean())))

    bonus = np.zeros(len(images), dtype=np.float32)
    nets.eval()
    with torch.inference_mode():
        for start in ProgressBar(range(0, len(rows_all), batch_size), desc="icm score",
                          disable=not progress, leave=False):
            rows = rows_all[start:start + batch_size]
            _, forward = nets.losses(torch.from_numpy(images[rows]).to(device),
                                     torch.from_numpy(images[successor[rows]]).to(device),
                                     scaled[rows].to(device))
            bonus[rows] = forward.cpu().numpy()
    stats = {}
    if history:
        stats = {"inverse_loss_first": history[0][0], "inverse_loss_last": history[-1][0],
                 "forward_loss_first": history[0][1], "forward_loss_last": history[-1][1]}
    return bonus, stats
