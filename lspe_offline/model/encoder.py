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


def standardise_image(x: torch.Tensor, eps: float = 0.03) -> torch.Tensor:
    """Each image's channels to zero mean and a standard deviation of about 0.25 (the spread of the
    plain [−0.5, 0.5] scaling), over its own pixels: a building under a dimmer, brighter or warmer light
    gives about the same input, since such a change scales each channel of the frame (``eps`` keeps a
    blank wall's noise from being blown up)."""
    mean = x.mean(dim=(-2, -1), keepdim=True)
    std = x.std(dim=(-2, -1), keepdim=True)
    return 0.25 * (x - mean) / (std + eps)


class ConvTrunk(nn.Module):
    """e(s): conv stack → linear → LayerNorm, giving the trunk latent z in R^dz.

    The LayerNorm has no learned gain: it pins every z to zero mean and unit
    variance across its coordinates, which is the scale the D-SPN's N(0, I)
    prior assumes, and it closes the cheapest collapse route (shrinking z) that
    Eq. 5 and Eq. 7 would otherwise both reward.
    """

    def __init__(self, image_size: int = 64, channels: int = 32, layers: int = 4, dim: int = 50,
                 stride2_layers: int = 2, image_norm: str = "none"):
        super().__init__()
        if image_norm not in ("none", "per_image"):
            raise LspeError(f"model config: image_norm must be none or per_image, got {image_norm!r}")
        self.per_image = image_norm == "per_image"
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
        x = to_float_image(obs)
        h = self.convs(standardise_image(x) if self.per_image else x).flatten(1)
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


def color_jitter(obs: torch.Tensor, strength: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """Another light for each image: uint8 (or scaled float) [B, 3, H, W] times a brightness factor
    exp(U(−s, s)) and a per-channel gain exp(U(−s/3, s/3)), clipped, as the float the trunk takes
    (:func:`to_float_image`'s scale). ``strength`` 0 returns ``obs`` as it came."""
    if strength <= 0:
        return obs
    b = obs.shape[0]
    x = obs.float() / 255.0 if obs.dtype == torch.uint8 else obs.float() + 0.5
    bright = torch.empty(b, 1, 1, 1).uniform_(-strength, strength, generator=generator).exp()
    gain = torch.empty(b, 3, 1, 1).uniform_(-strength / 3, strength / 3, generator=generator).exp()
    return (x * (bright * gain).to(x.device)).clamp(0.0, 1.0) - 0.5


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
