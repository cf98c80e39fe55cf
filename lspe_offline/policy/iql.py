"""Implicit Q-Learning (Kostrikov et al. 2022) on frozen feature vectors, CORL-style.

Reading order: :class:`IQLConfig` (the maths in its docstring) → the loss
helpers → networks (:class:`TwinQ`, :class:`ValueFunction`; the actor,
:class:`~lspe_offline.policy.inference.GaussianActor`, lives beside the
deployable policy so that deploying needs no training code) → :class:`IQL`,
whose :meth:`IQL.update` is a function of one batch that returns what it
measured.

Per batch (s, a, r, s', done), with actions in [−1, 1]:

- V: expectile regression of min(Q̄₁, Q̄₂)(s, a) − V(s) with expectile τ.
- Q: MSE of both heads to r + γ·(1 − done)·V(s').
- π: advantage-weighted regression, −E[min(exp(β·A), w_max)·log π(a|s)] with
  A = min(Q̄₁, Q̄₂)(s, a) − V(s) (β is the inverse temperature).
- Q̄ ← (1 − ϱ)·Q̄ + ϱ·Q (Polyak).

All three losses depend on disjoint parameters once the cross terms are
detached, so one backward pass and one fused Adam step serve them (d3rlpy
also updates Q and V together); the twin Q is one batched network. That
keeps an update to a handful of kernels, which is what makes a CPU fast here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from lspe_offline.policy.inference import GaussianActor, mlp

#: Reference hyper-parameters (CORL / d3rlpy): "locomotion" (dense rewards) and AntMaze's for sparse goals.
IQL_PRESETS = {
    "dense": {"expectile": 0.7, "temperature": 3.0},
    "sparse": {"expectile": 0.9, "temperature": 10.0},
}


_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


@dataclass
class IQLKnobs:
    """The IQL knobs a trainer passes on as they are: the networks' size, the clip, γ, ϱ, the precision."""

    hidden_dim: int = 256
    """Width of every hidden layer (Q, V and π)."""
    num_layers: int = 2
    """Hidden layers of every network (Q, V and π)."""
    max_weight: float = 100.0
    """w_max, clip of the advantage weights exp(β·A)."""
    discount: float = 0.99
    """γ."""
    tau: float = 0.005
    """ϱ, Polyak rate of the target Q."""
    precision: Literal["fp32", "bf16"] = "fp32"
    """fp32, or bf16: the forward and backward matmuls under CPU/CUDA bfloat16 autocast, with fp32
    weights, optimiser state and losses (1.45x the updates/s on an AVX-512-bf16 CPU; see bench/policy.py)."""


@dataclass
class IQLConfig(IQLKnobs):
    """IQL's knobs. V ← expectile_τ(Q̄ − V); Q ← r + γ(1−d)V(s'); π ← AWR with exp(β·A) ≤ w_max."""

    obs_dim: int = 36
    """Size of the (normalised) feature vector [u ; goal ; state]."""
    action_dim: int = 2
    """Action size: (forward speed, yaw rate)."""
    expectile: float = 0.9
    """τ of V's expectile regression (0.7 dense, 0.9 sparse goals)."""
    temperature: float = 10.0
    """β, inverse temperature of the advantage weights (3.0 dense, 10.0 sparse goals)."""
    q_lr: float = 3e-4
    """Adam learning rate of the twin Q."""
    v_lr: float = 3e-4
    """Adam learning rate of V."""
    actor_lr: float = 3e-4
    """Adam learning rate of π."""


# --- helpers ---------------------------------------------------------------------------


def expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """IQL's asymmetric L2 (Kostrikov et al. 2022, Eq. 5): E[|τ − 1(u < 0)|·u²], u = Q − V."""
    weight = torch.where(diff > 0, expectile, 1.0 - expectile)
    return (weight * diff.square()).mean()


def advantage_weights(advantage: torch.Tensor, temperature: float, max_weight: float) -> torch.Tensor:
    """exp(β·A) clipped at w_max: the AWR weights of IQL's policy extraction (Eq. 7)."""
    return torch.exp(temperature * advantage).clamp(max=max_weight)


def actor_log_prob(actor: GaussianActor, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """``actor.log_prob(obs, actions)`` written out: log N(a; tanh μ(s), σ²) summed over actions.

    The same density as ``torch.distributions.Normal(...).log_prob``, without the distribution
    object, whose argument validation costs more than the maths at these sizes.
    """
    log_std = actor.log_std.clamp(actor.log_std_min, actor.log_std_max)
    z = (actions - actor(obs)) * torch.exp(-log_std)
    return (-0.5 * z.square() - log_std).sum(-1) - actor.log_std.numel() * _HALF_LOG_2PI


# --- networks --------------------------------------------------------------------------


class EnsembleLinear(nn.Module):
    """``n`` independent linear layers applied as one batched matmul: [n, B, in] → [n, B, out]."""

    def __init__(self, n: int, inp: int, out: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n, inp, out))
        self.bias = nn.Parameter(torch.empty(n, 1, out))
        bound = 1.0 / math.sqrt(inp)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class TwinQ(nn.Module):
    """Two Q(s, a) heads in one batched MLP; ``forward`` returns [2, B]."""

    def __init__(self, obs_dim: int, action_dim: int, hidden_dim: int = 256, num_layers: int = 2):
        super().__init__()
        layers: list[nn.Module] = []
        width = obs_dim + action_dim
        for _ in range(num_layers):
            layers += [EnsembleLinear(2, width, hidden_dim), nn.ReLU()]
            width = hidden_dim
        layers.append(EnsembleLinear(2, width, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, action], dim=-1)
        return self.net(x.unsqueeze(0).expand(2, *x.shape)).squeeze(-1)


class ValueFunction(nn.Module):
    """V(s), [B]."""

    def __init__(self, obs_dim: int, hidden_dim: int = 256, num_layers: int = 2):
        super().__init__()
        self.net = mlp(obs_dim, hidden_dim, num_layers, 1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs).squeeze(-1)


# --- the algorithm ---------------------------------------------------------------------


class IQL(nn.Module):
    """Twin Q, its Polyak target, V and the actor, with one optimiser over all three."""

    def __init__(self, cfg: IQLConfig):
        super().__init__()
        if cfg.precision not in ("fp32", "bf16"):
            raise ValueError(f"IQL precision must be fp32 or bf16, got {cfg.precision!r}")
        self.cfg = cfg
        self.q = TwinQ(cfg.obs_dim, cfg.action_dim, cfg.hidden_dim, cfg.num_layers)
        self.q_target = TwinQ(cfg.obs_dim, cfg.action_dim, cfg.hidden_dim, cfg.num_layers)
        self.q_target.load_state_dict(self.q.state_dict())
        self.q_target.requires_grad_(False)
        self.v = ValueFunction(cfg.obs_dim, cfg.hidden_dim, cfg.num_layers)
        self.actor = GaussianActor(cfg.obs_dim, cfg.action_dim, cfg.hidden_dim, cfg.num_layers)
        self.optimizer = torch.optim.Adam(
            [{"params": self.q.parameters(), "lr": cfg.q_lr},
             {"params": self.v.parameters(), "lr": cfg.v_lr},
             {"params": self.actor.parameters(), "lr": cfg.actor_lr}],
            fused=True,
        )
        self._online = list(self.q.parameters())
        self._target = list(self.q_target.parameters())

    def losses(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """IQL's three losses on one batch (keys: observations, actions, rewards, next_observations,
        dones)."""
        obs, actions = batch["observations"], batch["actions"]
        with torch.no_grad():
            target_q = self.q_target(obs, actions).min(dim=0).values
            next_v = self.v(batch["next_observations"])
            q_target = batch["rewards"] + self.cfg.discount * (1.0 - batch["dones"]) * next_v
        v = self.v(obs)
        advantage = target_q - v
        value_loss = expectile_loss(advantage, self.cfg.expectile)
        qs = self.q(obs, actions)
        q_loss = (qs - q_target.unsqueeze(0)).square().mean(dim=1).sum() / 2
        weights = advantage_weights(advantage.detach(), self.cfg.temperature, self.cfg.max_weight)
        actor_loss = -(weights * actor_log_prob(self.actor, obs, actions)).mean()
        return {"value_loss": value_loss, "q_loss": q_loss, "actor_loss": actor_loss,
                "v_mean": v.detach().mean(), "q_mean": qs.detach().mean(),
                "weight_mean": weights.mean()}

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """:meth:`losses` as the module's call, which DistributedDataParallel wraps."""
        return self.losses(batch)

    def step(self, batch: dict[str, torch.Tensor], parallel: nn.Module | None = None,
             ) -> dict[str, torch.Tensor]:
        """One gradient step on all three losses and a Polyak step of Q̄; returns the scalars as
        detached 0-d tensors (no host sync: ``train-policy`` converts them on logging steps only).

        ``parallel``: the module whose call computes the losses, this IQL or (torchrun; ``batch`` is
        then this process's shard) it under DistributedDataParallel, which averages the gradients
        over the processes: with equal shards, the mean over the global batch. The target Q̄ moves
        from weights that stay the same everywhere, so it does too."""
        losses = self.losses if parallel is None else parallel
        if self.cfg.precision == "bf16":
            device = batch["observations"].device.type
            with torch.autocast(device, dtype=torch.bfloat16):
                out = losses(batch)
            out = {k: v.float() for k, v in out.items()}
        else:
            out = losses(batch)
        self.optimizer.zero_grad(set_to_none=True)
        (out["value_loss"] + out["q_loss"] + out["actor_loss"]).backward()
        self.optimizer.step()
        with torch.no_grad():
            torch._foreach_lerp_(self._target, self._online, self.cfg.tau)
        return {k: v.detach() for k, v in out.items()}

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """:meth:`step`, with the scalars as floats."""
        return {k: float(v) for k, v in self.step(batch).items()}

    @torch.no_grad()
    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.v(obs)
