"""The bonus a driver scores each transition it makes with, online, one frame at a time.

Every bonus has ``start_run(seed)`` (a new run: no previous frame) and
``score(frame, action) -> float``: the bonus of the transition from the last
frame scored to ``frame``, ``action`` the command given in between (0 for the
first frame of a run, which has no transition behind it).

- :class:`ERFBonus`: LSPE's ERF from a frozen pretrained checkpoint, F = ⟨Δ_t, z⟩² · zᵀΣ_t z
  (Eq. 8–10; ``direction="expected"``, Eq. 11) with u and Σ from
  :meth:`~lspe_offline.model.lspe.LSPEModel.future_aware` under the fixed D-SPN noise the policy's
  features use, as :func:`lspe_offline.rewards.relabel.erf_bonus` scores a dataset.
- :class:`RNDBonus`: Burda et al.'s prediction error of a random target on the new frame, the
  predictor trained online on the frames seen so far (its paper's setting).
- :class:`ICMBonus`: Pathak et al.'s forward-model error, trained online on the transitions seen.
- :class:`ZeroBonus`: no bonus (the ablation that shows what the bonus does to a driver).

RND and ICM keep learning across the runs of one session (their novelty is relative to what this
robot has seen); the ERF is relative to what the checkpoint was pretrained on.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch

from lspe_offline.model.dspn import fixed_start_noise
from lspe_offline.rewards.erf import (
    directional_variance_reward,
    expected_directional_variance_reward,
    latent_displacement,
    predictive_covariance,
    sample_unit_directions,
)
from lspe_offline.rewards.icm import ICMConfig, ICMNetworks, scale_actions
from lspe_offline.rewards.rnd import RNDConfig, RNDNetworks


def channels_first(frame: np.ndarray, size: int | None) -> torch.Tensor:
    """uint8 (H, W, 3) → uint8 [1, 3, size, size] (resized by area when the camera's size differs)."""
    if size is not None and frame.shape[:2] != (size, size):
        import cv2

        frame = cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA)
    return torch.from_numpy(np.ascontiguousarray(frame)).permute(2, 0, 1)[None]


class ZeroBonus:
    """Every transition scores 0."""

    name = "none"

    def start_run(self, seed: int) -> None:
        pass

    def score(self, frame: np.ndarray, action: np.ndarray) -> float:
        return 0.0


class ERFBonus:
    """Eq. 10 (or 11) on consecutive control-step frames: F(s_{t−1}, s_t) with Σ at s_{t−1}.

    ``direction="random"`` draws one unit z per run from ``start_run``'s seed (Algorithm 1, line 3);
    ``"expected"`` (the default for driving) scores E_z[F], which ranks transitions by the ERF without
    the single direction's ⟨Δ, z⟩² noise a per-step decision would otherwise follow.
    """

    name = "erf"

    def __init__(self, model, direction: str = "expected", num_samples: int = 8, ddim_steps: int = 10,
                 feature_seed: int = 0, device: str = "cpu"):
        self.model = model
        self.direction = direction
        self.num_samples = num_samples
        self.ddim_steps = ddim_steps
        self.device = device
        self.noise = fixed_start_noise(model.trunk_dim, num_samples, feature_seed).to(device)
        self.size = model.config.image_size
        self._z: torch.Tensor | None = None
        self._previous: tuple[torch.Tensor, torch.Tensor] | None = None

    def start_run(self, seed: int) -> None:
        self._previous = None
        self._z = sample_unit_directions(1, self.model.latent_dim, torch.Generator().manual_seed(seed))[0]

    @torch.inference_mode()
    def score(self, frame: np.ndarray, action: np.ndarray) -> float:
        out = self.model.future_aware(channels_first(frame, self.size).to(self.device),
                                      num_samples=self.num_samples, ddim_steps=self.ddim_steps,
                                      noise=self.noise)
        u, sigma = out["u"].float(), predictive_covariance(out["u_samples"].float())
        previous, self._previous = self._previous, (u, sigma)
        if previous is None:
            return 0.0
        delta = latent_displacement(previous[0], u)
        if self.direction == "expected":
            return float(expected_directional_variance_reward(delta, previous[1])[0])
        return float(directional_variance_reward(delta, previous[1], self._z.to(delta))[0])


class _OnlineTrainer:
    """What RND and ICM share online: a replay of recent items, one Adam step per scored frame."""

    def __init__(self, params, lr: float, seed: int, batch_size: int, memory: int):
        self.optimiser = torch.optim.Adam(params, lr=lr)
        self.generator = torch.Generator().manual_seed(seed)
        self.batch_size = batch_size
        self.memory: deque = deque(maxlen=memory)

    def batch(self) -> list:
        picks = torch.randint(len(self.memory), (min(self.batch_size, len(self.memory)),),
                              generator=self.generator).tolist()
        return [self.memory[i] for i in picks]

    def step(self, loss: torch.Tensor) -> None:
        self.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        self.optimiser.step()


class RNDBonus:
    """RND online: the bonus of t−1 → t is ‖f̂(s_t) − f(s_t)‖² before the predictor learns s_t.

    Frames are whitened with running per-pixel statistics of the frames seen (Burda et al. whiten
    with a running estimate too) and clipped to [−5, 5].
    """

    name = "rnd"

    def __init__(self, image_size: int, seed: int = 0, feature_dim: int = 64, lr: float = RNDConfig.lr,
                 batch_size: int = 16, memory: int = 2048, device: str = "cpu"):
        torch.manual_seed(seed)
        self.size = image_size
        self.device = device
        self.nets = RNDNetworks((image_size, image_size), feature_dim).to(device)
        self.trainer = _OnlineTrainer(self.nets.predictor.parameters(), lr, seed, batch_size, memory)
        self._count = 0
        self._sum = torch.zeros(3, image_size, image_size, dtype=torch.float64)
        self._square = torch.zeros_like(self._sum)
        self._first = True

    def start_run(self, seed: int) -> None:
        self._first = True

    def _whitening(self, image: torch.Tensor) -> None:
        x = image[0].permute(2, 0, 1).double() / 255.0
        self._count += 1
        self._sum += x
        self._square += x * x
        mean = self._sum / self._count
        std = (self._square / self._count - mean * mean).clamp_min(0).sqrt().clamp_min(1e-2)
        self.nets.obs_mean.copy_(mean.float().to(self.device))
        self.nets.obs_std.copy_(std.float().to(self.device))

    def score(self, frame: np.ndarray, action: np.ndarray) -> float:
        image = channels_first(frame, self.size).permute(0, 2, 3, 1).contiguous().to(self.device)
        self._whitening(image.cpu())
        with torch.no_grad():
            bonus = float(self.nets.error(image)[0])
        self.trainer.memory.append(image[0])
        self.trainer.step(self.nets.error(torch.stack(self.trainer.batch())).mean())
        first, self._first = self._first, False
        return 0.0 if first else bonus


class ICMBonus:
    """ICM online: the bonus of t−1 → t is the forward model's error ½‖f(φ(s_{t−1}), a) − φ(s_t)‖²,
    scored before the transition is learnt; training as :func:`lspe_offline.rewards.icm.icm_bonus`."""

    name = "icm"

    def __init__(self, image_size: int, seed: int = 0, feature_dim: int = 64, lr: float = ICMConfig.lr,
                 forward_weight: float = ICMConfig.forward_weight, batch_size: int = 16,
                 memory: int = 2048, device: str = "cpu"):
        torch.manual_seed(seed)
        self.size = image_size
        self.device = device
        self.forward_weight = forward_weight
        self.nets = ICMNetworks((image_size, image_size), feature_dim).to(device)
        self.trainer = _OnlineTrainer(self.nets.parameters(), lr, seed, batch_size, memory)
        self._last: torch.Tensor | None = None

    def start_run(self, seed: int) -> None:
        self._last = None

    def score(self, frame: np.ndarray, action: np.ndarray) -> float:
        image = channels_first(frame, self.size).permute(0, 2, 3, 1).contiguous().to(self.device)
        last, self._last = self._last, image[0]
        if last is None:
            return 0.0
        scaled = torch.from_numpy(scale_actions(np.asarray(action, np.float32)[None])).to(self.device)
        with torch.no_grad():
            _, forward = self.nets.losses(last[None], image, scaled)
        self.trainer.memory.append((last, image[0], scaled[0]))
        obs, nxt, act = (torch.stack(items) for items in zip(*self.trainer.batch()))
        inverse, fwd = self.nets.losses(obs, nxt, act)
        self.trainer.step((1 - self.forward_weight) * inverse.mean() + self.forward_weight * fwd.mean())
        return float(forward[0])
