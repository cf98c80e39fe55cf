"""The state encoder φ: a DrQ/DBC conv trunk e(s) → z, and the future-fusion head g([z; ẑ]) → u.

The trunk follows DBC (Zhang et al. 2021) and DrQ (Kostrikov et al. 2020):
four 3×3 convolutions of 32 channels, then a linear layer and a LayerNorm.
Images arrive as uint8 and are scaled inside, so every caller hands over what
the dataset holds.

One change, measured: DrQ strides only the first layer, which on 84x84 frames
leaves a 35x35 map; on our 64x64 frames the first *two* layers have stride 2
(64 → 31 → 15 → 13 → 11). That is 21 M → 5.6 M multiply-adds per frame, the
cost that bounds pretraining, relabelling, policy features and closed-loop
evaluation on a CPU, while the final map (11x11) still resolves where walls
and doors are. ``conv_stride2_layers=1`` restores DrQ's trunk.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from lspe_offline.errors import LspeError


def to_float_image(obs: torch.Tensor) -> torch.Tensor:
    """uint8 [B, 3, H, W] in 0..255 → float in [−0.5, 0.5]; float input is taken as already scaled."""
    if obs.dtype == torch.uint8:
        return obs.float() / 255.0 - 0.5
    return obs


class ConvTrunk(nn.Module):
    """e(s): conv stack → linear → LayerNorm, giving the trunk latent z in R^dz.

    The LayerNorm has no learned gain: it pins every z to zero mean and unit
    variance across its coordinates, which is the scale the D-SPN's N(0, I)
    prior assumes, and it closes the cheapest collapse route (shrinking z) that
    Eq. 5 and Eq. 7 would otherwise both reward.
    """

    def __init__(self, image_size: int = 64, channels: int = 32, layers: int = 4, dim: int = 50,
                 stride2_layers: int = 2):
        super().__init__()
        convs: list[nn.Module] = []
        for i in range(layers):
            convs += [nn.Conv2d(3 if i == 0 else channels, channels, 3,
                                stride=2 if i < stride2_layers else 1), nn.ReLU()]
        self.convs = nn.Sequential(*convs)
        side = image_size
        for i in range(layers):
            side = (side - 3) // (2 if i < stride2_layers else 1) + 1
        if side < 1:
            raise LspeError(f"model config: image_size {image_size} is too small for {layers} conv "
                            f"layers ({stride2_layers} with stride 2); use fewer conv_layers")
        with torch.no_grad():
            flat = self.convs(torch.zeros(1, 3, image_size, image_size)).numel()
        self.linear = nn.Linear(flat, dim)
        self.norm = nn.LayerNorm(dim, elementwise_affine=False)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = self.convs(to_float_image(obs)).flatten(1)
        return self.norm(self.linear(h))


class FusionHead(nn.Module):
    """g([z ; ẑ_{t+k}]) → u in R^d: a small MLP ending in a LayerNorm (with gain, so d(u, u') can scale)."""

    def __init__(self, trunk_dim: int = 50, latent_dim: int = 32, hidden: int = 128):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(2 * trunk_dim, hidden), nn.ReLU(), nn.Linear(hidden, latent_dim),
            nn.LayerNorm(latent_dim),
        )

    def forward(self, z: torch.Tensor, z_future: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([z, z_future], dim=-1))


def random_shift(obs: torch.Tensor, pad: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """DrQ augmentation: replicate-pad by ``pad`` pixels and crop back at a random integer offset.

    One offset per image, drawn from ``generator`` on the CPU; the crop is a
    gather, so uint8 stays uint8 and the result is bit-exact on any device.
    """
    if pad <= 0:
        return obs
    b, _, h, w = obs.shape
    padded = F.pad(obs.float(), (pad, pad, pad, pad), mode="replicate").to(obs.dtype)
    dx = torch.randint(0, 2 * pad + 1, (b,), generator=generator).to(obs.device)
    dy = torch.randint(0, 2 * pad + 1, (b,), generator=generator).to(obs.device)
    rows = (dy[:, None] + torch.arange(h, device=obs.device)[None])  # [B, H]
    cols = (dx[:, None] + torch.arange(w, device=obs.device)[None])  # [B, W]
    idx_b = torch.arange(b, device=obs.device)[:, None, None]
    out = padded.permute(0, 2, 3, 1)[idx_b, rows[:, :, None], cols[:, None, :]]  # [B, H, W, C]
    return out.permute(0, 3, 1, 2).contiguous()
