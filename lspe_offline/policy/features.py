"""Frozen policy features, computed once per (checkpoint, dataset) and cached as ``.npy``.

The policy sees [u_t ; goal_t ; state_t], where u_t is the LSPE future-aware
latent g([z_t ; mean of M D-SPN samples]). u comes from
:func:`~lspe_offline.policy.inference.fixed_noise_latent`, the same function
the deployed :class:`~lspe_offline.policy.inference.Policy` runs, with the
M starting noises drawn once from ``seed``: training features and on-robot
features are then the same function of the image (this is
``future_aware(...)['u']`` with the D-SPN noise fixed rather than drawn anew
per frame).

Cache key: sha256 of the checkpoint's weights file, the dataset fingerprint,
M, DDIM steps, the noise seed and :data:`FEATURE_VERSION`. The cache lives in
``features/`` under the one cache root (:func:`~lspe_offline.data.cache.default_cache_dir`:
``$LSPE_CACHE_DIR``, default ``~/.cache/lspe_offline``) unless a folder is given.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
import torch

from lspe_offline.checkpoint import atomic_path, weights_digest
from lspe_offline.data.cache import default_cache_dir
from lspe_offline.model.dspn import fixed_start_noise
from lspe_offline.policy.inference import fixed_noise_latent
from lspe_offline.policy.planner import thumbnail_descriptor
from lspe_offline.progress import ProgressBar

log = logging.getLogger(__name__)

FEATURE_VERSION = 1
"""Bump when the feature computation changes, so old caches are not reused."""


def feature_cache_key(checkpoint_dir: Path | None, dataset_fingerprint: str | None,
                      num_samples: int, ddim_steps: int, seed: int, model=None) -> str:
    """A name for the cached u array that changes whenever anything it depends on changes."""
    model_id = weights_digest(checkpoint_dir)
    if model_id is None:
        # An in-memory model (tests): hash its weights directly.
        h = hashlib.sha256()
        for name, t in sorted(model.state_dict().items()):
            h.update(name.encode())
            h.update(t.detach().cpu().contiguous().numpy().tobytes())
        model_id = h.hexdigest()
    text = f"v{FEATURE_VERSION}|{model_id}|{dataset_fingerprint}|M{num_samples}|S{ddim_steps}|seed{seed}"
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def fixed_noise(trunk_dim: int, num_samples: int, seed: int) -> torch.Tensor:
    """The M D-SPN starting noises [M, dz] that every frame shares (training and deployment):
    :func:`lspe_offline.model.dspn.fixed_start_noise`, the draw relabel's ERF uses too."""
    return fixed_start_noise(trunk_dim, num_samples, seed)


def _per_batch(fn, images: np.ndarray, batch_size: int, device: str, desc: str, progress: bool) -> np.ndarray:
    """``fn(uint8 [B, 3, H, W] on device)`` over ``images`` (uint8 [N, H, W, 3]) in batches → float32 [N, ...]."""
    out = []
    with torch.inference_mode():
        for start in ProgressBar(range(0, len(images), batch_size), desc=desc, disable=not progress,
                                 leave=False):
            obs = torch.from_numpy(np.array(images[start:start + batch_size])).to(device).permute(0, 3, 1, 2)
            out.append(fn(obs).float().cpu().numpy())
    return np.concatenate(out, axis=0)


def compute_latents(model, images: np.ndarray, noise: torch.Tensor, ddim_steps: int,
                    batch_size: int = 256, device: str = "cpu", progress: bool = True) -> np.ndarray:
    """u for every frame of ``images`` (uint8 [N, H, W, 3]) → float32 [N, d]."""
    noise = noise.to(device)
    return _per_batch(lambda obs: fixed_noise_latent(model, obs, noise, ddim_steps), images, batch_size,
                      device, "features", progress)


def compute_trunk(model, images: np.ndarray, batch_size: int = 512, device: str = "cpu",
                  progress: bool = True) -> np.ndarray:
    """The trunk latent z = e(s) of every frame (uint8 [N, H, W, 3]) → float32 [N, dz]: what the graph
    learner localises with (cheap next to u, which runs the D-SPN)."""
    return _per_batch(model.encode, images, batch_size, device, "places", progress)


def compute_place_descriptors(model, images: np.ndarray, descriptor: str = "latent", batch_size: int = 512,
                              device: str = "cpu", progress: bool = True) -> np.ndarray:
    """What the graph learner recognises every frame (uint8 [N, H, W, 3]) by → float32 [N, D]: the trunk
    latent z (``latent``, :func:`compute_trunk`) or the pixel thumbnail (``pixels``, [N, 768],
    :func:`~lspe_offline.policy.planner.thumbnail_descriptor`, the deployed module's own function)."""
    if descriptor == "pixels":
        return _per_batch(thumbnail_descriptor, images, batch_size, device, "places", progress)
    return compute_trunk(model, images, batch_size, device, progress)


def cached_latents(model, images: np.ndarray, checkpoint_dir: Path | None,
                   dataset_fingerprint: str | None, num_samples: int, ddim_steps: int, seed: int,
                   cache_dir: Path | None = None, batch_size: int = 256, device: str = "cpu",
                   progress: bool = True) -> tuple[np.ndarray, torch.Tensor, Path]:
    """(u [N, d], the fixed noise, the cache file): read from the cache or computed and stored."""
    noise = fixed_noise(model.trunk_dim, num_samples, seed)
    key = feature_cache_key(checkpoint_dir, dataset_fingerprint, num_samples, ddim_steps, seed, model)
    path = Path(cache_dir or default_cache_dir() / "features") / f"u-{key}.npy"
    if path.is_file():
        u = np.load(path)
        if len(u) == len(images):
            log.info("features from cache %s", path)
            return u, noise, path
    u = compute_latents(model, images, noise, ddim_steps, batch_size, device, progress)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.save(f, u)
    return u, noise, path
