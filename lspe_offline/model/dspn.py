"""D-SPN ψ: a conditional DDPM over trunk latents, modelling p(z_{t+k} | z_t) (Sec. 4.2).

The network is a small MLP ε_ψ(x_n, z_t, n) with a sinusoidal embedding of the
noise level. It is trained with Eq. 5 and sampled with DDIM, M samples per
condition in one batched call, so that the exploration reward (Eq. 9) sees a
whole predictive distribution rather than one regression target.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from lspe_offline.model.diffusion import (
    cosine_alpha_bar,
    ddim_sample,
    forward_diffuse,
    predict_x0,
)


def timestep_embedding(n: torch.Tensor, dim: int, max_period: float = 10_000.0) -> torch.Tensor:
    """Sinusoidal embedding of integer noise levels (Vaswani et al. 2017; Ho et al. 2020), [R, dim]."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=n.device) / half)
    angles = n.float()[:, None] * freqs[None]
    emb = torch.cat([angles.sin(), angles.cos()], dim=-1)
    return emb if dim % 2 == 0 else torch.cat([emb, torch.zeros_like(emb[:, :1])], dim=-1)


class DSPN(nn.Module):
    """ε-network plus its noise schedule; trained by :func:`objectives.dspn_loss` (Eq. 5), sampled by DDIM."""

    def __init__(self, dim: int, hidden: int = 256, layers: int = 3, time_dim: int = 64,
                 num_steps: int = 100):
        super().__init__()
        self.dim = dim
        self.time_dim = time_dim
        self.num_steps = num_steps
        self.register_buffer("alpha_bar", cosine_alpha_bar(num_steps), persistent=False)
        self.time_mlp = nn.Sequential(nn.Linear(time_dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden))
        self.cond_proj = nn.Linear(dim, hidden)
        self.in_proj = nn.Linear(dim, hidden)
        blocks: list[nn.Module] = []
        for _ in range(layers):
            blocks += [nn.SiLU(), nn.Linear(hidden, hidden)]
        self.body = nn.Sequential(*blocks)
        self.out = nn.Sequential(nn.SiLU(), nn.Linear(hidden, dim))

    def epsilon(self, x_n: torch.Tensor, cond: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        """ε_ψ(x_n, z_t, n): the noise the network believes was added to the future latent."""
        h = self.in_proj(x_n) + self.cond_proj(cond) + self.time_mlp(timestep_embedding(n, self.time_dim))
        return self.out(self.body(h))

    def denoiser(self, cond: torch.Tensor):
        """ε_ψ for a sampling loop over fixed ``cond`` rows: the same function as :meth:`epsilon`.

        The condition's projection is computed once per call, not once per DDIM
        step, and the noise level's embedding once per step for all rows (every
        row shares it while sampling); this cuts the sampler's cost by a third.
        """
        cond_h = self.cond_proj(cond)

        def eps(x_n: torch.Tensor, _cond: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
            time_h = self.time_mlp(timestep_embedding(n[:1], self.time_dim))
            return self.out(self.body(self.in_proj(x_n) + cond_h + time_h))

        return eps

    def draw_noise(self, rows: int, generator: torch.Generator | None, device: torch.device | str,
                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """Noise levels and noise for ``rows`` items, drawn on the CPU so any device sees one stream."""
        n = torch.randint(1, self.num_steps + 1, (rows,), generator=generator)
        noise = torch.randn(rows, self.dim, generator=generator)
        return n.to(device), noise.to(device)

    def onestep_estimate(self, target: torch.Tensor, cond: torch.Tensor, level: int,
                         generator: torch.Generator | None = None) -> torch.Tensor:
        """Training stand-in for the M-sample mean: the x_0 estimate at one fixed, high noise level.

        At level n the network's estimate approximates E[z_{t+k} | x_n, z_t]; for a
        high level (ᾱ_90 ≈ 0.02) x_n carries only a √ᾱ ≈ 0.15 share of the true
        future, so the estimate is mostly the conditional mean the sampler would
        give, at the cost of one ε-network call instead of M × steps.
        """
        n = torch.full((target.shape[0],), level, dtype=torch.long, device=target.device)
        noise = torch.randn(target.shape, generator=generator).to(target.device)
        x_n = forward_diffuse(self.alpha_bar, target, n, noise)
        return predict_x0(self.alpha_bar, x_n, n, self.epsilon(x_n, cond, n))

    def sample(self, cond: torch.Tensor, num_samples: int = 8, ddim_steps: int = 10,
               generator: torch.Generator | None = None, noise: torch.Tensor | None = None,
               ) -> torch.Tensor:
        """M DDIM samples of z_{t+k} per condition row, in one batched call: [B, M, dim].

        ``noise`` [M, dim], when given, is the starting draw of the M chains for
        *every* row (common random numbers, :func:`fixed_start_noise`); M is then
        its first dimension and ``generator`` is not used.
        """
        if noise is not None:
            num_samples = noise.shape[0]
            noise = noise.to(cond.device).unsqueeze(0).expand(cond.shape[0], num_samples, self.dim)
            noise = noise.reshape(-1, self.dim)
        rows = cond.repeat_interleave(num_samples, dim=0)
        x = ddim_sample(self.denoiser(rows), self.alpha_bar, rows, self.dim, ddim_steps,
                        generator=generator, noise=noise)
        return x.view(cond.shape[0], num_samples, self.dim)


def fixed_start_noise(dim: int, num_samples: int, seed: int) -> torch.Tensor:
    """The M DDIM starting noises [M, dim] that every frame shares, drawn from ``seed`` alone.

    Common random numbers: with one fixed start per chain, u = g([z; mean ẑ]) is a
    deterministic function of the frame, so differences between frames (Δ_t of
    Eq. 8) carry no sampling noise. This is the very draw of the policy's
    features (``lspe_offline.policy.features.fixed_noise``; a test holds the two
    equal), so relabel's ERF sees the u the policy is trained on.
    """
    return torch.randn(num_samples, dim, generator=torch.Generator().manual_seed(seed))
