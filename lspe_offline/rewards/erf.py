"""The exploration reward function (ERF) of LSPE, section 4.3 of the paper.

Each equation is one function over batches of torch tensors:

- :func:`latent_displacement` — Δ_t = u_t − u_{t+1} (Eq. 8), where each u is the
  future-aware latent g([z ; ẑ_{+k}]) with *its own* D-SPN prediction.
- :func:`predictive_covariance` — Σ_t = Cov over the M D-SPN samples of
  g([z_t ; ẑ^{(m)}_{t+k}]) (Eq. 9), the predictive uncertainty seen in u-space.
- :func:`directional_variance_reward` — F = ⟨Δ_t, z⟩² · zᵀΣ_t z (Eq. 10) for a
  unit direction z.
- :func:`expected_directional_variance_reward` — E_z[F] in closed form (Eq. 11).
- :func:`sample_unit_directions` — z ~ Unif(S^{d−1}), one per episode
  (Algorithm 1, line 3), from a seeded generator.
- :func:`normalise_bonus` and :func:`shaped_reward` — F̃ = F / std(F) over the
  dataset and r' = r + β·F̃ (Eq. 1).

Episode ends: the last frame of an episode has no s_{t+1}, so it has no Δ_t;
its bonus is defined as F = 0 (the task reward there is untouched).
"""

from __future__ import annotations

import torch


def latent_displacement(u_t: torch.Tensor, u_next: torch.Tensor) -> torch.Tensor:
    """Eq. 8: Δ_t = φ(s_t, ψ(s_{t+k})) − φ(s_{t+1}, ψ(s_{t+k+1})), both [B, d]."""
    return u_t - u_next


def predictive_covariance(u_samples: torch.Tensor) -> torch.Tensor:
    """Eq. 9: Σ_t = Cov[φ(ŝ^{(1:M)}_{t+k})] from u_samples [B, M, d] → [B, d, d].

    The unbiased sample covariance over the M D-SPN samples (divides by M − 1).
    """
    m = u_samples.shape[1]
    if m < 2:
        raise ValueError("Eq. 9 needs at least 2 D-SPN samples for a covariance")
    centred = u_samples - u_samples.mean(dim=1, keepdim=True)
    return centred.transpose(1, 2) @ centred / (m - 1)


def directional_variance_reward(delta: torch.Tensor, sigma: torch.Tensor,
                                direction: torch.Tensor) -> torch.Tensor:
    """Eq. 10: F(s_t, s_{t+1}, z) = ⟨Δ_t, z⟩² · ⟨Σ_t z, z⟩.

    ``delta`` [B, d], ``sigma`` [B, d, d], ``direction`` [B, d] or [d] (unit
    vectors). Returns F [B], non-negative when Σ is positive semi-definite.
    """
    direction = direction.expand_as(delta)
    progress = (delta * direction).sum(-1).square()
    uncertainty = torch.einsum("bi,bij,bj->b", direction, sigma, direction)
    return progress * uncertainty


def expected_directional_variance_reward(delta: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """Eq. 11: E_{z~Unif(S^{d−1})}[F] = (‖Δ‖²·tr Σ + 2·ΔᵀΣΔ) / (d(d+2)), shape [B]."""
    d = delta.shape[-1]
    trace = torch.diagonal(sigma, dim1=-2, dim2=-1).sum(-1)
    quad = torch.einsum("bi,bij,bj->b", delta, sigma, delta)
    return (delta.square().sum(-1) * trace + 2.0 * quad) / (d * (d + 2))


def sample_unit_directions(num: int, dim: int, generator: torch.Generator) -> torch.Tensor:
    """Algorithm 1, line 3: ``num`` directions z ~ Unif(S^{dim−1}) → [num, dim].

    A normalised standard Gaussian is uniform on the sphere.
    """
    z = torch.randn(num, dim, generator=generator, dtype=torch.float64)
    return (z / z.norm(dim=-1, keepdim=True)).float()


def normalise_bonus(bonus: torch.Tensor, valid: torch.Tensor | None = None) -> tuple[torch.Tensor, float]:
    """F̃ = F / std(F): returns (F̃, the normaliser std).

    The std is taken over the transitions that have a bonus (``valid``; episode
    ends are excluded so their zeros do not shrink it). A constant bonus
    (std 0, e.g. Σ = 0 everywhere) keeps normaliser 1 so F̃ = F.
    """
    values = bonus if valid is None else bonus[valid]
    std = float(values.double().std()) if values.numel() > 1 else 0.0
    if not std > 1e-12:
        std = 1.0
    return bonus / std, std


def shaped_reward(task_reward: torch.Tensor, bonus_normalised: torch.Tensor, beta: float) -> torch.Tensor:
    """Eq. 1 with the ERF scaled: r' = r + β·F̃."""
    return task_reward + beta * bonus_normalised
