"""The training objectives of the representation: MICo distance, Eq. 5, Eq. 7, the collapse guard, EMA.

Each function is one equation and is a pure function of tensors, so a test can
check its maths on hand-built inputs. Episode ends enter as masks (the window
sampler's ``mask_*``): Eq. 5 can skip items whose t+k is past the end, Eq. 7
can drop its bootstrap term where a next state is missing (terminal pairs),
and the inverse-dynamics head skips items without a t+1.
"""

from __future__ import annotations

import torch
from torch import nn

from lspe_offline.model.diffusion import forward_diffuse
from lspe_offline.model.dspn import DSPN


def angle(x: torch.Tensor, y: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Angle between rows of ``x`` and ``y`` in [0, π], via atan2 so the gradient stays finite at 0."""
    cos = (x * y).sum(-1) / (x.norm(dim=-1) * y.norm(dim=-1) + 1e-9)
    sin = (1 - cos.pow(2)).clamp_min(eps).sqrt()
    return torch.atan2(sin, cos)


def mico_distance(x: torch.Tensor, y: torch.Tensor, beta: float = 0.1) -> torch.Tensor:
    """MICo's reduced distance (Castro et al. 2021): U(x, y) = (‖x‖² + ‖y‖²)/2 + β·angle(x, y).

    A diffuse metric: symmetric and non-negative, but U(x, x) = ‖x‖² rather
    than 0, which is what lets it be learned from samples without a coupling.
    This is the ``d`` of Eq. 6–7.
    """
    return 0.5 * (x.pow(2).sum(-1) + y.pow(2).sum(-1)) + beta * angle(x, y)


def temporal_bisimulation_loss(u: torch.Tensor, u_next_target: torch.Tensor, reward: torch.Tensor,
                               partner: torch.Tensor, gamma: float = 0.99, beta: float = 0.1,
                               next_valid: torch.Tensor | None = None) -> torch.Tensor:
    """Eq. 7: E[(d(u_i, u_j) − |r_i − r_j| − γ·d(ū_{i+1}, ū_{j+1}))²] over pairs (i, partner[i]).

    ``u`` are the online future-aware latents φ(s_i, ψ(s_{i+k})); ``u_next_target``
    are ū_{i+1} = g_target([e_target(s_{i+1}); ẑ_{i+k}]) — the next state with the
    *same* future prediction — and carry no gradient (the EMA target of Eq. 7).

    ``next_valid`` [B] is 1.0 where s_{i+1} is inside i's episode (the window
    sampler's ``mask_t1``). A pair where s_{i+1} or s_{j+1} is past an episode's
    end is then terminal, like a done flag in TD: its target is |r_i − r_j|
    alone, without the bootstrap term. The default, None, bootstraps every
    pair; pretraining keeps that and lets an episode's clamped last frame be its
    own successor (an absorbing state): with d(x, x) = ‖x‖² a terminal target
    near 0 pulls every latent's norm down (measured in
    :mod:`lspe_offline.model.pretrain`).
    """
    online = mico_distance(u, u[partner], beta)
    with torch.no_grad():
        bootstrap = mico_distance(u_next_target, u_next_target[partner], beta)
        if next_valid is not None:
            next_valid = next_valid.to(bootstrap.dtype)
            bootstrap = bootstrap * (next_valid * next_valid[partner])
        target = (reward - reward[partner]).abs() + gamma * bootstrap
    return (online - target).pow(2).mean()


def dspn_loss(dspn: DSPN, target: torch.Tensor, cond: torch.Tensor,
              generator: torch.Generator | None = None,
              valid: torch.Tensor | None = None) -> torch.Tensor:
    """Eq. 5: E_{n, ε} ‖ε_ψ(x_n, z_t, n) − ε‖², with x_n from Eq. 4 and n uniform on 1..N.

    ``target`` is z̄_{t+k} = e_target(s_{t+k}) (stop-gradient); ``cond`` is z_t.
    Squared error is averaged over latent dimensions so the weight does not
    depend on dz.

    ``valid`` [B] is 1.0 where t+k is inside t's episode (the window sampler's
    ``mask_tk``): only those items enter the expectation, since elsewhere the
    target is the episode's clamped last frame, not z_{t+k}. The noise is drawn
    for the kept items only, so the loss equals the plain loss on them (with
    the same generator). None keeps every item; with no valid item the loss is
    0 (still a function of ψ's parameters).
    """
    if valid is not None:
        keep = valid > 0.5
        target, cond = target[keep], cond[keep]
    n, noise = dspn.draw_noise(target.shape[0], generator, target.device)
    x_n = forward_diffuse(dspn.alpha_bar, target.detach(), n, noise)
    err = (dspn.epsilon(x_n, cond, n) - noise).pow(2)
    return err.mean() if err.numel() else err.sum()


def inverse_dynamics_loss(head: nn.Module, u_t: torch.Tensor, u_t1: torch.Tensor,
                          action: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Collapse guard (DESIGN.md): predict the recorded (normalised) action from (u_t, u_{t+1}).

    A constant encoder cannot solve this, so it keeps the latent informative
    where sparse rewards leave Eq. 7 without a signal. ``mask`` drops items
    whose t+1 fell outside the episode.
    """
    err = (head(torch.cat([u_t, u_t1], dim=-1)) - action).pow(2).mean(-1)
    return (err * mask).sum() / mask.sum().clamp_min(1.0)


@torch.no_grad()
def ema_update(target: nn.Module, online: nn.Module, tau: float = 0.99) -> None:
    """Eq. 7's target update: φ_target ← τ·φ_target + (1 − τ)·φ, parameter by parameter."""
    for p_target, p in zip(target.parameters(), online.parameters(), strict=True):
        p_target.mul_(tau).add_(p, alpha=1 - tau)
