"""The LSPE representation as one module: encoder φ (trunk e + fusion g), EMA targets, D-SPN ψ.

This is what every later stage loads. ``future_aware`` gives the quantities
the exploration reward needs (Eq. 8–9): the trunk latent z_t, M D-SPN samples
of z_{t+k} (from a generator, or from M fixed starting noises shared by every
frame), the future-aware latent u_t = g([z_t; mean ẑ]) and the latent of
each sample. A checkpoint is a folder in the Hugging Face habit
(``config.json`` + ``model.safetensors``), see :meth:`LSPEModel.save`.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import torch
from torch import nn

from lspe_offline.checkpoint import CONFIG_JSON, load_pretrained, read_json, save_pretrained
from lspe_offline.config import from_dict
from lspe_offline.errors import LspeError
from lspe_offline.model.dspn import DSPN
from lspe_offline.model.encoder import ConvTrunk, FusionHead

MODEL_TYPE = "lspe"


@dataclass
class SamplingConfig:
    """How the D-SPN is sampled: M samples per frame, each a short DDIM chain (Eq. 9)."""

    num_samples: int = 8
    """M: D-SPN samples per frame; their mean is ẑ (and so u's input), their spread Σ (Eq. 9)."""
    ddim_steps: int = 10
    """DDIM steps per D-SPN sample."""


@dataclass
class FeatureConfig(SamplingConfig):
    """The sampling that makes a frame's u: relabel's ERF and train-policy's features share it."""

    feature_seed: int = 0
    """Seed of the M fixed D-SPN starting noises every frame shares (common random numbers; the deployed
    policy keeps them); relabel's must equal train-policy's, so the ERF's u_t is the policy's feature."""


@dataclass
class ModelConfig(SamplingConfig):
    """Architecture of the LSPE encoder and D-SPN (everything needed to rebuild the weights), and the
    D-SPN's default sampling."""

    encoder: Literal["lspe", "mico"] = "lspe"
    """lspe: u = g([z; ẑ_{t+k}]) with the D-SPN in the loop; mico: the "LSPE w MSD" ablation,
    u = g([z; 0])."""
    image_size: int = 64
    """Side of the square RGB input in pixels (pretrain converts a bag at this size; a dataset's own
    size wins)."""
    action_dim: int = 2
    """Size of the recorded action the inverse-dynamics head predicts (vx, wz)."""
    conv_channels: int = 32
    """Channels of every conv layer of the trunk."""
    conv_layers: int = 4
    """Number of 3x3 conv layers of the trunk."""
    conv_stride2_layers: int = 2
    """How many leading conv layers have stride 2 (DrQ's 84x84 trunk: 1; see encoder.py)."""
    image_norm: Literal["none", "per_image"] = "none"
    """per_image: each frame's channels standardised over its own pixels before the trunk
    (:func:`~lspe_offline.model.encoder.standardise_image`), so a change of light changes little of
    what the encoder sees; none: the plain [−0.5, 0.5] scaling."""
    trunk_dim: int = 50
    """dz: size of the trunk latent z = e(s), the space the D-SPN models."""
    latent_dim: int = 32
    """d: size of the future-aware latent u = g([z; ẑ]) that rewards and policy use."""
    fusion_hidden: int = 128
    """Hidden width of the fusion head g."""
    horizon: int = 5
    """k: how many frames ahead the D-SPN predicts."""
    dspn_hidden: int = 128
    """Hidden width of the D-SPN ε-network."""
    dspn_layers: int = 3
    """Hidden layers of the D-SPN ε-network."""
    time_embed_dim: int = 64
    """Size of the sinusoidal noise-level embedding."""
    diffusion_steps: int = 100
    """N: noise levels of the DDPM (Eq. 4-5), cosine schedule."""
    inverse_hidden: int = 128
    """Hidden width of the inverse-dynamics head (the collapse guard)."""
    distance_beta: float = 0.1
    """β of MICo's reduced distance d(x, y) = (|x|² + |y|²)/2 + β·angle(x, y)."""


def _mlp(inp: int, hidden: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, out))


class LSPEModel(nn.Module):
    """φ = (trunk e, fusion g) with EMA copies, ψ = D-SPN, and the inverse-dynamics head.

    ``seed`` makes the initial weights a function of the seed alone (the
    global RNG is left as it was).
    """

    def __init__(self, config: ModelConfig | None = None, seed: int | None = None):
        super().__init__()
        self.config = config or ModelConfig()
        c = self.config
        if c.encoder not in ("lspe", "mico"):
            raise LspeError(f"encoder must be 'lspe' or 'mico', got {c.encoder!r}")
        with torch.random.fork_rng(devices=[]) if seed is not None else contextlib.nullcontext():
            if seed is not None:
                torch.manual_seed(seed)
            self.trunk = ConvTrunk(c.image_size, c.conv_channels, c.conv_layers, c.trunk_dim,
                                   c.conv_stride2_layers, c.image_norm)
            self.fusion = FusionHead(c.trunk_dim, c.latent_dim, c.fusion_hidden)
            self.dspn = DSPN(c.trunk_dim, c.dspn_hidden, c.dspn_layers, c.time_embed_dim,
                             c.diffusion_steps)
            self.inverse = _mlp(2 * c.latent_dim, c.inverse_hidden, c.action_dim)
        self.trunk_target = copy.deepcopy(self.trunk).requires_grad_(False)
        self.fusion_target = copy.deepcopy(self.fusion).requires_grad_(False)
        self.register_buffer("action_mean", torch.zeros(c.action_dim))
        self.register_buffer("action_std", torch.ones(c.action_dim))

    # --- the contract other stages code against ------------------------------------

    @property
    def latent_dim(self) -> int:
        """d, the size of u."""
        return self.config.latent_dim

    @property
    def trunk_dim(self) -> int:
        """dz, the size of z."""
        return self.config.trunk_dim

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """Online trunk latent z = e(s), [B, dz]; ``obs`` uint8 [B, 3, H, W]."""
        return self.trunk(obs)

    def encode_target(self, obs: torch.Tensor) -> torch.Tensor:
        """EMA target trunk latent z̄ = e_target(s), [B, dz]."""
        return self.trunk_target(obs)

    def sample_future(self, z: torch.Tensor, num_samples: int | None = None,
                      ddim_steps: int | None = None, generator: torch.Generator | None = None,
                      noise: torch.Tensor | None = None) -> torch.Tensor:
        """M D-SPN samples of z_{t+k} given z_t, one batched DDIM call: [B, M, dz].

        ``noise`` [M, dz] fixes the M chains' starting draws for every row (common
        random numbers; then M = ``noise.shape[0]``); else they come from ``generator``.
        """
        if noise is not None and num_samples is not None and num_samples != noise.shape[0]:
            raise LspeError(f"num_samples {num_samples} != the fixed noise's M {noise.shape[0]}")
        return self.dspn.sample(z, num_samples or self.config.num_samples,
                                ddim_steps or self.config.ddim_steps, generator, noise)

    def fuse(self, z: torch.Tensor, z_future: torch.Tensor) -> torch.Tensor:
        """u = g([z; ẑ]); ``z_future`` [B, dz] → [B, d] or [B, M, dz] → [B, M, d].

        For ``encoder == "mico"`` the future is ignored: u = g([z; 0]).
        """
        if z_future.dim() == z.dim() + 1:
            z = z.unsqueeze(-2).expand(*z_future.shape[:-1], z.shape[-1])
        if self.config.encoder == "mico":
            z_future = torch.zeros_like(z)
        return self.fusion(z, z_future)

    def fuse_target(self, z: torch.Tensor, z_future: torch.Tensor) -> torch.Tensor:
        """ū = g_target([z; ẑ]) with the EMA fusion head (Eq. 7's target side); no gradient."""
        with torch.no_grad():
            if self.config.encoder == "mico":
                z_future = torch.zeros_like(z)
            return self.fusion_target(z, z_future.detach())

    def future_latents(self, z: torch.Tensor, samples: torch.Tensor) -> torch.Tensor:
        """The latent of each predicted future, [B, M, d]: what Σ_t of Eq. 9 is the covariance of.

        lspe: g([z_t; ẑ^{(m)}]) (DESIGN.md). mico has no future input, so Eq. 9's
        literal φ(ŝ^{(m)}_{t+k}) = g([ẑ^{(m)}; 0]) is used: the encoding of each
        predicted future state; without it Σ would be zero in the ablation.
        """
        if self.config.encoder == "mico":
            return self.fusion(samples, torch.zeros_like(samples))
        return self.fuse(z, samples)

    @torch.no_grad()
    def future_aware(self, obs: torch.Tensor, num_samples: int | None = None,
                     ddim_steps: int | None = None, generator: torch.Generator | None = None,
                     noise: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Everything Eq. 8–9 need for a batch of frames (no gradients).

        Returns z [B, dz], samples [B, M, dz], u [B, d] (fused with the mean of
        the samples) and u_samples [B, M, d] (see :meth:`future_latents`).
        With ``noise`` [M, dz] (:func:`~lspe_offline.model.dspn.fixed_start_noise`)
        every frame starts its M chains there: u is then the policy's feature
        (``policy.inference.fixed_noise_latent``), a deterministic function of the frame.
        """
        z = self.encode(obs)
        samples = self.sample_future(z, num_samples, ddim_steps, generator, noise)
        return {
            "z": z,
            "samples": samples,
            "u": self.fuse(z, samples.mean(dim=1)),
            "u_samples": self.future_latents(z, samples),
        }

    def online_parameters(self) -> list[nn.Parameter]:
        """What the optimizer updates (everything but the EMA targets)."""
        return [p for p in self.parameters() if p.requires_grad]

    def set_action_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Normalisation of the recorded actions the inverse-dynamics head predicts."""
        self.action_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.action_std.copy_(torch.as_tensor(std, dtype=torch.float32).clamp_min(1e-6))

    # --- checkpoints ----------------------------------------------------------------

    def save(self, folder: str | Path, extra_json: dict[str, Any] | None = None,
             extra_config: dict[str, Any] | None = None,
             training_state: dict[str, Any] | None = None) -> Path:
        """Write ``config.json`` (model config + ``extra_config``) and ``model.safetensors`` atomically."""
        config = {"model_type": MODEL_TYPE, "model": dataclasses.asdict(self.config)}
        config.update(extra_config or {})
        return save_pretrained(folder, config, self.state_dict(), extra_json=extra_json,
                               training_state=training_state)

    @classmethod
    def load(cls, folder: str | Path, device: str = "cpu") -> LSPEModel:
        """Rebuild a model from a folder written by :meth:`save`, in eval mode on ``device``."""
        config, tensors = load_pretrained(folder)
        if config.get("model_type") != MODEL_TYPE or "model" not in config:
            raise LspeError(f"{folder}: not an LSPE model checkpoint (config.json has no LSPE model)")
        model = cls(from_dict(ModelConfig, config["model"], source=f"{folder}/config.json"))
        own = model.state_dict()
        wrong = [k for k, v in tensors.items() if k in own and tuple(v.shape) != tuple(own[k].shape)]
        if wrong:
            k = wrong[0]
            raise LspeError(f"{folder}: weights do not match the config ({len(wrong)} tensors of another "
                            f"shape, {k} is {list(tensors[k].shape)} in model.safetensors and "
                            f"{list(own[k].shape)} by config.json): another encoder's weights?")
        missing, unexpected = model.load_state_dict(tensors, strict=False)
        if missing or unexpected:
            raise LspeError(f"{folder}: weights do not match the config "
                            f"(missing {sorted(missing)[:3]}, unexpected {sorted(unexpected)[:3]})")
        return model.to(device).eval()


def resolve_checkpoint(path: Path | None) -> Path:
    """Accept a pretrain output folder or its ``checkpoint`` subfolder."""
    if path is None:
        raise LspeError("--checkpoint is needed for this step (an LSPE pretrain output)")
    path = Path(path)
    if (path / "checkpoint" / CONFIG_JSON).is_file():
        return path / "checkpoint"
    if not (path / CONFIG_JSON).is_file():
        raise LspeError(f"{path}: not an LSPE checkpoint (no {CONFIG_JSON})")
    return path


def load_lspe_model(path: Path | None, device: str):
    """The pretrained LSPE model (encoder, D-SPN, g) in eval mode."""
    model = LSPEModel.load(resolve_checkpoint(path), device)
    if hasattr(model, "eval"):
        model.eval()
    return model


def checkpoint_image_size(path: Path | None) -> int | None:
    """The image size an LSPE checkpoint was trained at (None without a checkpoint)."""
    if path is None:
        return None
    config = read_json(resolve_checkpoint(path) / CONFIG_JSON)
    return int(config.get("model", {}).get("image_size", 0)) or None
