"""The diffusion maths of D-SPN: cosine noise schedule, forward process (Eq. 4), DDIM sampling.

Written here rather than taken from ``diffusers``: what D-SPN needs is about
sixty lines of tensor algebra over a 1-D schedule, and the project runs on a
CPU-only robot laptop where a heavy dependency buys nothing. The conventions
follow diffusers' ``DDPMScheduler(beta_schedule="squaredcos_cap_v2")`` and
``DDIMScheduler(timestep_spacing="leading", set_alpha_to_one=True)`` so that a
reader who knows those recognises every number.

Indexing: ``alpha_bar`` has ``N + 1`` entries; ``alpha_bar[0] = 1`` is clean
data and ``alpha_bar[n]`` for ``n = 1..N`` is the noise level of training step
``n``. The paper writes this cumulative product as ``alpha_n`` in Eq. 4.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

EpsilonFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
"""``eps(x_n, cond, n) -> predicted noise``, the D-SPN network's signature."""


def cosine_alpha_bar(num_steps: int = 100, s: float = 0.008, max_beta: float = 0.999) -> torch.Tensor:
    """Cumulative signal level of the cosine schedule (Nichol & Dhariwal 2021), shape [N + 1].

    ``alpha_bar(t) = cos²((t/N + s) / (1 + s) · π/2)``, turned into per-step betas
    clipped at ``max_beta`` (so the last step is not a division by zero) and
    multiplied back up, exactly as diffusers' ``squaredcos_cap_v2``.
    """
    if num_steps < 1:
        raise ValueError(f"num_steps must be at least 1, got {num_steps}")

    def f(t: float) -> float:
        return math.cos((t / num_steps + s) / (1 + s) * math.pi / 2) ** 2

    betas = torch.tensor(
        [min(1 - f(i + 1) / f(i), max_beta) for i in range(num_steps)], dtype=torch.float64
    )
    alpha_bar = torch.cumprod(1 - betas, dim=0)
    return torch.cat([torch.ones(1, dtype=torch.float64), alpha_bar]).float()


def forward_diffuse(alpha_bar: torch.Tensor, x0: torch.Tensor, n: torch.Tensor,
                    noise: torch.Tensor) -> torch.Tensor:
    """Eq. 4: a draw of ``q(x_n | x_0) = N(√ᾱ_n x_0, (1 − ᾱ_n) I)`` given the noise ε.

    ``n`` is an integer tensor with one level per row of ``x0`` (values 0..N).
    """
    a = alpha_bar.to(x0.device)[n].view(-1, *([1] * (x0.dim() - 1)))
    return a.sqrt() * x0 + (1 - a).sqrt() * noise


def predict_x0(alpha_bar: torch.Tensor, x_n: torch.Tensor, n: torch.Tensor,
               eps: torch.Tensor) -> torch.Tensor:
    """Invert Eq. 4 for ``x_0`` given the (predicted) noise: the one-step estimate of the data."""
    a = alpha_bar.to(x_n.device)[n].view(-1, *([1] * (x_n.dim() - 1)))
    return (x_n - (1 - a).sqrt() * eps) / a.sqrt()


def ddim_timesteps(num_train_steps: int, num_sample_steps: int) -> list[int]:
    """The levels DDIM visits, high to low, in diffusers' "leading" spacing (1-indexed here).

    For N = 100 and 10 steps: 91, 81, ..., 1, each followed by the next and
    finally by level 0 (clean). Starting at 91 rather than 100 keeps the first
    ``x_0`` estimate away from ``√ᾱ_N ≈ 5e-4``, where ε-prediction errors would
    be amplified two-thousand-fold.
    """
    if not 1 <= num_sample_steps <= num_train_steps:
        raise ValueError(f"ddim steps must be in 1..{num_train_steps}, got {num_sample_steps}")
    stride = num_train_steps // num_sample_steps
    return [1 + i * stride for i in reversed(range(num_sample_steps))]


def ddim_sample(eps_fn: EpsilonFn, alpha_bar: torch.Tensor, cond: torch.Tensor, dim: int,
                num_steps: int, generator: torch.Generator | None = None,
                noise: torch.Tensor | None = None) -> torch.Tensor:
    """Deterministic DDIM (η = 0) from ``x ~ N(0, I)`` to a sample of ``p(x_0 | cond)``.

    ``cond`` is [R, ·]; the result is [R, dim]. Draw several samples per
    condition by repeating the rows of ``cond`` (one batched call). ``noise``
    replaces the starting draw when given (tests, common random numbers).
    """
    num_train = alpha_bar.numel() - 1
    if noise is None:
        noise = torch.randn(cond.shape[0], dim, generator=generator, device="cpu").to(cond.device)
    x = noise
    levels = ddim_timesteps(num_train, num_steps)
    ab = alpha_bar.to(cond.device)
    for i, level in enumerate(levels):
        prev = levels[i + 1] if i + 1 < len(levels) else 0
        n = torch.full((cond.shape[0],), level, dtype=torch.long, device=cond.device)
        eps = eps_fn(x, cond, n)
        x0 = predict_x0(ab, x, n, eps)
        x = ab[prev].sqrt() * x0 + (1 - ab[prev]).sqrt() * eps
    return x
