"""Relabel a dataset's rewards with an exploration bonus: r' = r + β·F̃ (Eq. 1).

``relabel(cfg)`` scores every transition t → t+1 of a training dataset with one
bonus kind and writes the result as a folder:

``rewards.parquet``
    One row per frame, keyed by LeRobot's global ``index`` (so a LeRobot user
    can join it onto the dataset's own ``data/*.parquet`` by ``index``) with
    columns ``index`` (int64), ``episode_index`` (int64), ``frame_index``
    (int64), ``task_reward`` (float32, the dataset's sparse reward),
    ``bonus`` (float32, the raw bonus: F of Eq. 10/11, the RND or the ICM
    error), ``bonus_normalised`` (float32, bonus / normaliser) and ``reward``
    (float32, r' = task_reward + β·bonus_normalised). This parquet is the
    LeRobot-side artifact: the videos are not copied, the join is by ``index``.
``rewards.npz``
    The same columns as numpy arrays, for this tool's own fast loading.
``relabel.json``
    ``bonus`` kind, ``beta``, ``normaliser``, ``checkpoint`` path and
    ``checkpoint_weights`` (the sha256 of its weights, which train-policy
    compares with its own checkpoint's),
    ``dataset`` path and ``dataset_fingerprint``, ``direction`` mode,
    ``seed``, ``feature_seed`` (lspe only), ``num_samples`` (M),
    ``ddim_steps``, the row count and bonus statistics, the baselines'
    training losses, and ``diagnostics``: what the bonus tracks when the
    dataset has poses (visit rarity of the cell each transition leads into,
    correlation with the commanded motion;
    :mod:`lspe_offline.rewards.diagnostics`).
``config.yaml``
    The resolved :class:`RelabelConfig`.

Bonus kinds: ``lspe`` (the ERF, Eqs. 8–11, needs an LSPE checkpoint; on a
``--encoder mico`` checkpoint this is the "LSPE w MSD" ablation), ``rnd``
(Burda et al. 2019), ``icm`` (Pathak et al. 2017), ``none`` (r' = r; on an LSPE
encoder this is "LSPE w/o ERF"). The last frame of each episode has no
successor and gets bonus 0 for every kind.

Reproducibility: the same seed, feature seed, data, checkpoint and batch size
give identical rewards (another batch size: the same up to float rounding).
The ERF draws its per-episode directions from ``seed``; its D-SPN samples
start from M noises drawn once from ``feature_seed`` and shared by every
frame, the policy features' own (train-policy's ``feature_seed``): the u_t in
Δ_t = u_t − u_{t+1} is then the u the policy sees, and Δ_t holds no sampling
noise. Σ_t is the covariance over those same M samples, fused.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from lspe_offline import checkpoint as ckpt
from lspe_offline.config import RunConfig, apply_threads, resolve_device, save_config, to_dict
from lspe_offline.data.cache import CacheConfig, measured_pose
from lspe_offline.data.episodes import successor_rows
from lspe_offline.errors import LspeError
from lspe_offline.model.dspn import fixed_start_noise
from lspe_offline.model.lspe import FeatureConfig, checkpoint_image_size, load_lspe_model, resolve_checkpoint
from lspe_offline.progress import ProgressBar
from lspe_offline.rewards.conv import BaselineConfig
from lspe_offline.rewards.diagnostics import bonus_diagnostics
from lspe_offline.rewards.erf import (
    directional_variance_reward,
    expected_directional_variance_reward,
    latent_displacement,
    normalise_bonus,
    predictive_covariance,
    sample_unit_directions,
    shaped_reward,
)
from lspe_offline.rewards.icm import ICMConfig, icm_bonus
from lspe_offline.rewards.rnd import RNDConfig, rnd_bonus

log = logging.getLogger(__name__)

REWARDS_PARQUET = "rewards.parquet"
REWARDS_NPZ = "rewards.npz"
RELABEL_JSON = "relabel.json"
COLUMNS = ("index", "episode_index", "frame_index", "task_reward", "bonus", "bonus_normalised",
           "reward")


@dataclass
class RelabelConfig(RunConfig, CacheConfig, FeatureConfig):
    """Which bonus to add to the dataset's rewards, and how."""

    data: Path = Path("datasets/sim")
    """Training data: an MCAP bag, a bag directory or a LeRobot dataset root."""
    checkpoint: Path | None = None
    """LSPE checkpoint folder (``<pretrain out>`` or ``<pretrain out>/checkpoint``); needed for
    --bonus lspe."""
    bonus: Literal["lspe", "rnd", "icm", "none"] = "lspe"
    """Exploration bonus: the ERF (lspe), RND, ICM, or none."""
    direction: Literal["random", "expected"] = "random"
    """ERF direction: one random unit z per episode (Eq. 10) or the closed-form expectation (Eq. 11)."""
    beta: float = 0.01
    """β in r' = r + β·F̃: weight of the normalised bonus. 0.01 keeps the goal what the return is about
    (the bonus 4–5 % of the return from an episode's start on the target-domain benchmark; 0.1 made it
    29–32 %, README "Results")."""
    steps: int = BaselineConfig.steps
    """Training steps of the RND / ICM baseline networks."""
    rnd_lr: float = RNDConfig.lr
    """Adam learning rate of the RND predictor."""
    icm_lr: float = ICMConfig.lr
    """Adam learning rate of the ICM networks."""
    icm_forward_weight: float = ICMConfig.forward_weight
    """ICM's β between inverse and forward losses: (1 − β)·L_I + β·L_F."""
    out: Path = Path("runs/relabel")
    """Output folder (rewards.parquet, rewards.npz, relabel.json, config.yaml)."""
    seed: int = 0
    """Seed of the ERF directions and the baselines' training."""
    batch_size: int = 256
    """Frames per batched forward pass (and per baseline training step, halved)."""


@dataclass
class RelabelResult:
    """The relabelled rewards of one dataset, one entry per frame, plus what made them."""

    columns: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def reward(self) -> np.ndarray:
        return self.columns["reward"]


# --- helpers ------------------------------------------------------------------------


def dataset_rows(dataset) -> np.ndarray:
    """LeRobot's global ``index`` of every row (0..N−1 when the source has none)."""
    index = getattr(dataset, "index", None)
    if index is None or not isinstance(index, np.ndarray):
        return np.arange(len(dataset.episode_index), dtype=np.int64)
    return index.astype(np.int64)


def channels_first(images: np.ndarray, rows: np.ndarray, device: str) -> torch.Tensor:
    """uint8 (B, H, W, 3) rows of the dataset → uint8 tensor [B, 3, H, W] on ``device``."""
    return torch.from_numpy(np.array(images[rows])).permute(0, 3, 1, 2).contiguous().to(device)


# --- the ERF over a dataset -----------------------------------------------------------


def erf_bonus(model, images: np.ndarray, episode_index: np.ndarray, frame_index: np.ndarray,
              successor: np.ndarray,
              direction: str, seed: int, num_samples: int, ddim_steps: int, batch_size: int,
              device: str, progress: bool = True, feature_seed: int = 0,
              return_latents: bool = False) -> np.ndarray | tuple[np.ndarray, dict[str, np.ndarray]]:
    """F for every transition of a dataset (Eqs. 8–11), 0 on episode ends.

    Every frame is encoded once: ``future_aware`` gives its u (fused with the
    mean of its own M D-SPN samples) and its M fused samples, so u_{t+1} in
    Δ_t uses samples drawn from z_{t+1} (Eq. 8). The M chains of every frame
    start from the same fixed noise, drawn from ``feature_seed``
    (:func:`~lspe_offline.model.dspn.fixed_start_noise`): u_t is then exactly the
    policy's feature of the frame (train-policy's ``feature_seed`` must match),
    Δ_t = u_t − u_{t+1} carries no sampling noise (common random numbers), and
    Σ_t (Eq. 9) is the covariance over those same M samples, fused. Directions
    (Eq. 10) come from ``seed``. Frames are visited in episode/frame order and a
    frame whose successor is in the next batch waits for it with its Σ.

    ``return_latents`` also returns, per row, every latent the bonus was computed
    from (float32, the keys of ``LSPEModel.future_aware``): ``z`` [N, dz],
    ``samples`` [N, M, dz], ``u`` [N, d] and ``u_samples`` [N, M, d].
    """
    n = len(images)
    order = np.lexsort((frame_index, episode_index))
    episodes, episode_slot = np.unique(episode_index, return_inverse=True)
    noise = fixed_start_noise(model.trunk_dim, num_samples, feature_seed).to(device)
    directions = None
    u_all: torch.Tensor | None = None
    have_u = np.zeros(n, dtype=bool)
    bonus = np.zeros(n, dtype=np.float32)
    pending: dict[int, torch.Tensor] = {}
    latents: dict[str, np.ndarray] = {}

    def score(rows: np.ndarray, sigma: torch.Tensor) -> None:
        delta = latent_displacement(u_all[rows], u_all[successor[rows]])
        if direction == "expected":
            f = expected_directional_variance_reward(delta, sigma)
        else:
            f = directional_variance_reward(delta, sigma, directions[episode_slot[rows]])
        bonus[rows] = f.cpu().numpy()

    with torch.inference_mode():
        for start in ProgressBar(range(0, n, batch_size), desc="erf", disable=not progress, leave=False):
            rows = order[start:start + batch_size]
            out = model.future_aware(channels_first(images, rows, device), num_samples=num_samples,
                                     ddim_steps=ddim_steps, noise=noise)
            u, u_samples = out["u"].float(), out["u_samples"].float()
            if u_all is None:
                u_all = torch.zeros(n, u.shape[-1], device=u.device)
                directions = sample_unit_directions(len(episodes), u.shape[-1],
                                                    torch.Generator().manual_seed(seed)).to(u.device)
            u_all[rows] = u
            have_u[rows] = True
            if return_latents:
                for key, value in out.items():
                    if key not in latents:
                        latents[key] = np.zeros((n, *value.shape[1:]), np.float32)
                    latents[key][rows] = value.float().cpu().numpy()
            sigma = predictive_covariance(u_samples)
            has_next = successor[rows] >= 0
            ready = has_next & have_u[np.maximum(successor[rows], 0)]
            if ready.any():
                score(rows[ready], sigma[torch.from_numpy(ready).to(sigma.device)])
            for i in np.flatnonzero(has_next & ~ready):
                pending[int(rows[i])] = sigma[i]
            done = [r for r in pending if have_u[successor[r]]]
            if done:
                score(np.array(done), torch.stack([pending.pop(r) for r in done]))
    if pending:
        raise LspeError("internal: ERF frames left without a successor latent")
    if return_latents:
        return bonus, latents
    return bonus


# --- the verb's library function ------------------------------------------------------


def relabel(cfg: RelabelConfig, dataset=None, model=None, write: bool = True) -> RelabelResult:
    """Score every transition of ``cfg.data`` with ``cfg.bonus`` and write ``cfg.out``.

    ``dataset`` / ``model`` may be passed in (already opened) to skip loading.
    """
    device = resolve_device(cfg.device)
    apply_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    if cfg.bonus == "lspe" and model is None:
        model = load_lspe_model(cfg.checkpoint, device)
    if dataset is None:
        from lspe_offline.data.sources import open_dataset  # converts a bag: LeRobot's import only then

        size = model.config.image_size if model is not None else checkpoint_image_size(cfg.checkpoint)
        dataset = open_dataset(cfg.data, size, cfg.cache_dir)
    images = np.asarray(dataset.images)
    episode_index = np.asarray(dataset.episode_index).astype(np.int64)
    frame_index = np.asarray(dataset.frame_index).astype(np.int64)
    task_reward = np.asarray(dataset.reward, dtype=np.float32).reshape(-1)
    successor = successor_rows(episode_index, frame_index)
    has_next = successor >= 0
    started = time.perf_counter()
    stats: dict[str, Any] = {}

    if cfg.bonus == "lspe":
        raw = erf_bonus(model, images, episode_index, frame_index, successor, cfg.direction, cfg.seed,
                        cfg.num_samples, cfg.ddim_steps, cfg.batch_size, device, cfg.progress,
                        feature_seed=cfg.feature_seed)
        normalised, normaliser = normalise_bonus(torch.from_numpy(raw), torch.from_numpy(has_next))
        normalised = normalised.numpy()
    elif cfg.bonus == "rnd":
        rnd_cfg = RNDConfig(steps=cfg.steps, batch_size=max(1, cfg.batch_size // 2), lr=cfg.rnd_lr)
        raw, normaliser, stats = rnd_bonus(images, successor, episode_index, rnd_cfg, cfg.seed,
                                           device, cfg.batch_size, cfg.progress)
        normalised = raw / normaliser
    elif cfg.bonus == "icm":
        icm_cfg = ICMConfig(steps=cfg.steps, batch_size=max(1, cfg.batch_size // 2), lr=cfg.icm_lr,
                            forward_weight=cfg.icm_forward_weight)
        raw, stats = icm_bonus(images, np.asarray(dataset.action, dtype=np.float32), successor,
                               icm_cfg, cfg.seed, device, cfg.batch_size, cfg.progress)
        normalised, normaliser = normalise_bonus(torch.from_numpy(raw), torch.from_numpy(has_next))
        normalised = normalised.numpy()
    else:
        raw = np.zeros_like(task_reward)
        normalised, normaliser = raw.copy(), 1.0
    seconds = time.perf_counter() - started

    if not np.isfinite(normalised).all():
        raise LspeError(f"{cfg.bonus} bonus is not finite on some frames (checkpoint {cfg.checkpoint})")
    reward = shaped_reward(torch.from_numpy(task_reward),
                           torch.from_numpy(normalised.astype(np.float32)), cfg.beta).numpy()
    columns = {
        "index": dataset_rows(dataset),
        "episode_index": episode_index,
        "frame_index": frame_index,
        "task_reward": task_reward,
        "bonus": raw.astype(np.float32),
        "bonus_normalised": normalised.astype(np.float32),
        "reward": reward.astype(np.float32),
    }
    valid = normalised[has_next]
    diagnostics = None
    if cfg.bonus != "none":
        where = measured_pose(dataset) if hasattr(dataset, "pose") else None  # visits: where it truly was
        diagnostics = bonus_diagnostics(raw, successor, where, getattr(dataset, "action", None))
        if diagnostics is not None:
            shown = [f"{v:.2f}" if isinstance(v, float) else "n/a" for v in (
                diagnostics.get(k) for k in ("rare_common_ratio", "spearman_visits", "spearman_turn"))]
            log.info("%s bonus: rare/common %s, spearman with visits %s, with |yaw rate| %s",
                     cfg.bonus, *shown)
    meta = {
        "bonus": cfg.bonus,
        "beta": cfg.beta,
        "normaliser": float(normaliser),
        "normaliser_kind": {"lspe": "std of F over transitions", "icm": "std of the forward error",
                            "rnd": "std of the discounted intrinsic return (gamma 0.99)",
                            "none": "none"}[cfg.bonus],
        "checkpoint": str(cfg.checkpoint) if cfg.checkpoint is not None else None,
        # What the checkpoint is, wherever it lies: train-policy compares it with its own.
        "checkpoint_weights": (ckpt.weights_digest(resolve_checkpoint(cfg.checkpoint))
                               if cfg.bonus == "lspe" and cfg.checkpoint is not None else None),
        "dataset": str(cfg.data),
        "dataset_fingerprint": getattr(dataset, "fingerprint", None),
        "direction": cfg.direction if cfg.bonus == "lspe" else None,
        "seed": cfg.seed,
        "feature_seed": cfg.feature_seed if cfg.bonus == "lspe" else None,
        "num_samples": cfg.num_samples,
        "ddim_steps": cfg.ddim_steps,
        "rows": int(len(reward)),
        "transitions_with_bonus": int(has_next.sum()),
        "bonus_normalised_mean": float(valid.mean()) if len(valid) else 0.0,
        "bonus_normalised_max": float(valid.max()) if len(valid) else 0.0,
        "seconds": seconds,
        "diagnostics": diagnostics,
        "training": stats,
    }
    result = RelabelResult(columns, meta)
    if write:
        write_rewards(result, cfg)
    return result


def write_rewards(result: RelabelResult, cfg: RelabelConfig) -> Path:
    """Write the output folder described in the module docstring, atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    with ckpt.atomic_path(cfg.out) as tmp:
        tmp.mkdir(parents=True)
        pq.write_table(pa.table({k: result.columns[k] for k in COLUMNS}), tmp / REWARDS_PARQUET)
        np.savez(tmp / REWARDS_NPZ, **result.columns)
        ckpt.write_json(tmp / RELABEL_JSON, {**result.meta, "config": to_dict(cfg)})
        save_config(cfg, tmp)
    return Path(cfg.out)


def load_rewards(path: str | Path) -> RelabelResult:
    """Read back a relabel output folder (the npz, or the parquet when the npz is missing)."""
    path = Path(path)
    meta = ckpt.read_json(path / RELABEL_JSON)
    if (path / REWARDS_NPZ).is_file():
        with np.load(path / REWARDS_NPZ) as data:
            columns = {k: data[k] for k in data.files}
    elif (path / REWARDS_PARQUET).is_file():
        import pyarrow.parquet as pq

        table = pq.read_table(path / REWARDS_PARQUET)
        columns = {k: table.column(k).to_numpy() for k in table.column_names}
    else:
        raise LspeError(f"{path}: no {REWARDS_NPZ} or {REWARDS_PARQUET} (not a relabel output)")
    return RelabelResult(columns, meta)
