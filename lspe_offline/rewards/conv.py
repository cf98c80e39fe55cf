"""The small convolutional net that the RND and ICM baselines see images through.

Nature-DQN sized (as in Burda et al. 2019 and Pathak et al. 2017), sized for
the dataset's images at construction, so the baselines look at exactly the
frames the LSPE encoder sees.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass
class BaselineConfig:
    """What the RND and ICM baselines share: how long and on what batches their networks train, and the
    width of what they see (each has its paper's learning rate)."""

    steps: int = 500
    """Training steps of the baseline's networks."""
    batch_size: int = 128
    """Images (RND) or transitions (ICM) per step."""
    feature_dim: int = 128
    """Width of the features the conv net sees images as (RND's target and predictor, ICM's φ)."""


def image_batch(images: torch.Tensor) -> torch.Tensor:
    """uint8 [B, H, W, 3] → float [B, 3, H, W] in [0, 1]."""
    return images.permute(0, 3, 1, 2).float().div_(255.0)


class ConvFeatures(nn.Module):
    """conv 8/4 → conv 4/2 → conv 3/1 → linear: image [B, 3, H, W] → features [B, out_dim].

    Frames under 36 pixels use conv 4/2 → conv 3/2 → conv 3/1 instead.
    """

    def __init__(self, image_hw: tuple[int, int], out_dim: int = 128, channels: int = 3,
                 activation: type[nn.Module] = nn.LeakyReLU):
        super().__init__()
        # Nature-DQN kernels need at least 36 pixels; smaller frames get a gentler first layer.
        (k1, s1), (k2, s2) = ((8, 4), (4, 2)) if min(image_hw) >= 36 else ((4, 2), (3, 2))
        self.conv = nn.Sequential(
            nn.Conv2d(channels, 32, k1, stride=s1), activation(),
            nn.Conv2d(32, 64, k2, stride=s2), activation(),
            nn.Conv2d(64, 64, 3, stride=1), activation(),
            nn.Flatten(),
        )
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, channels, *image_hw)).shape[-1]
        self.head = nn.Linear(flat, out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv(x))
