"""Is the representation alive, and does it know where the robot is?

Three numbers per latent (trunk z and future-aware u): the effective rank
(a collapsed encoder has rank ≈ 1), the per-dimension standard deviation (a
constant encoder has 0), and the R² of a ridge probe from the latent to the
robot's (x, y) odometry position on held-out episodes. The same numbers for
the same architecture at its random initialisation say what training added.

The probe's R² is reported only where it can mean something: its test set's
variance is what R² divides by, and one episode's poses vary little (a single
held-out episode gave −3.78 trained against −1.32 untrained), so at least
:data:`MIN_PROBE_EPISODES` episodes are held out and as many are fitted, with
:data:`MIN_PROBE_FRAMES` test frames. A smaller dataset, or one without
odometry, gets ``None`` and a ``probe_note`` saying why (``n/a`` in the table).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lspe_offline.config import DeviceConfig
from lspe_offline.data.cache import CacheConfig, measured_pose
from lspe_offline.errors import LspeError
from lspe_offline.model.lspe import LSPEModel

MIN_PROBE_EPISODES = 2
"""Held-out episodes the pose probe needs, and fitted episodes besides them."""
MIN_PROBE_FRAMES = 50
"""Held-out frames the pose probe needs."""
POSE_PROBE_KEYS = ("pose_r2_{}", "pose_r2_{}_x", "pose_r2_{}_y")


def effective_rank(x: torch.Tensor) -> float:
    """exp(entropy of the normalised singular values) of the centred rows (Roy & Vetterli 2007)."""
    x = x.detach().double()
    s = torch.linalg.svdvals(x - x.mean(dim=0, keepdim=True))
    if float(s.sum()) <= 0:
        return 0.0
    p = s / s.sum()
    p = p[p > 0]
    return float(torch.exp(-(p * p.log()).sum()))


def latent_std(x: torch.Tensor) -> float:
    """Mean over dimensions of the standard deviation across rows (0 for a constant encoder)."""
    return float(x.detach().float().std(dim=0).mean()) if x.shape[0] > 1 else 0.0


def ridge_r2(x_train: np.ndarray, y_train: np.ndarray, x_test: np.ndarray, y_test: np.ndarray,
             ridge: float = 1.0) -> np.ndarray:
    """Fit y ≈ W·x + b on standardised features with an L2 penalty; R² per output on the test rows."""
    mu, sd = x_train.mean(0), x_train.std(0) + 1e-8
    a, b = (x_train - mu) / sd, (x_test - mu) / sd
    y_mu = y_train.mean(0)
    w = np.linalg.solve(a.T @ a + ridge * np.eye(a.shape[1]), a.T @ (y_train - y_mu))
    pred = b @ w + y_mu
    sse = ((y_test - pred) ** 2).sum(0)
    sst = ((y_test - y_test.mean(0)) ** 2).sum(0) + 1e-12
    return 1.0 - sse / sst


@dataclass
class EncodedFrames:
    """Latents of a subset of a dataset's frames, with their pose and episode."""

    z: torch.Tensor
    u: torch.Tensor
    pose: np.ndarray
    episode: np.ndarray


@torch.no_grad()
def encode_frames(model: LSPEModel, dataset: Any, max_frames: int = 4000, batch_size: int = 256,
                  num_samples: int | None = None, ddim_steps: int | None = None,
                  seed: int = 0) -> EncodedFrames:
    """Future-aware latents of up to ``max_frames`` evenly spaced frames (full M-sample D-SPN mean)."""
    total = len(dataset.images)
    idx = np.unique(np.linspace(0, total - 1, min(total, max_frames)).round().astype(np.int64))
    device = next(model.parameters()).device
    generator = torch.Generator().manual_seed(seed)
    zs, us = [], []
    for start in range(0, len(idx), batch_size):
        rows = idx[start:start + batch_size]
        obs = torch.from_numpy(np.ascontiguousarray(dataset.images[rows])).permute(0, 3, 1, 2)
        out = model.future_aware(obs.to(device), num_samples, ddim_steps, generator=generator)
        zs.append(out["z"].cpu())
        us.append(out["u"].cpu())
    return EncodedFrames(torch.cat(zs), torch.cat(us), measured_pose(dataset)[idx, :2],
                         np.asarray(dataset.episode_index)[idx])



def holdout_split(episode: np.ndarray, holdout: float = 0.25, seed: int = 0,
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Boolean train/test masks that keep whole episodes apart (a seeded choice of test episodes):
    a ``holdout`` share of the episodes, at least :data:`MIN_PROBE_EPISODES`, leaving as many to fit."""
    episodes = np.unique(episode)
    if len(episodes) < 2 * MIN_PROBE_EPISODES:
        raise LspeError(f"only {len(episodes)} episode{'s' if len(episodes) != 1 else ''}; the pose "
                        f"probe needs {2 * MIN_PROBE_EPISODES} ({MIN_PROBE_EPISODES} held out, "
                        f"{MIN_PROBE_EPISODES} to fit)")
    rng = np.random.default_rng(seed)
    n_test = min(len(episodes) - MIN_PROBE_EPISODES,
                 max(MIN_PROBE_EPISODES, round(holdout * len(episodes))))
    test_eps = rng.permutation(episodes)[:n_test]
    test = np.isin(episode, test_eps)
    return ~test, test


def probe_split(frames: EncodedFrames, holdout: float = 0.25, seed: int = 0,
                ) -> tuple[np.ndarray, np.ndarray] | str:
    """The pose probe's (train, test) masks, or why these frames cannot give a meaningful probe."""
    if not np.isfinite(frames.pose).all():
        return "no odometry poses"
    try:
        train, test = holdout_split(frames.episode, holdout, seed)
    except LspeError as exc:
        return str(exc)
    if int(test.sum()) < MIN_PROBE_FRAMES:
        return f"only {int(test.sum())} held-out frames; the pose probe needs {MIN_PROBE_FRAMES}"
    return train, test


def latent_report(frames: EncodedFrames, train: np.ndarray | None, test: np.ndarray | None,
                  ridge: float = 1.0) -> dict[str, float | None]:
    """Effective rank, std and held-out pose R² of both latents (R² None without a split)."""
    report: dict[str, float | None] = {}
    for name in ("u", "z"):
        x = getattr(frames, name)
        report[f"effective_rank_{name}"] = effective_rank(x)
        report[f"latent_std_{name}"] = latent_std(x)
        if train is None or test is None:
            report.update({key.format(name): None for key in POSE_PROBE_KEYS})
            continue
        r2 = ridge_r2(x[train].numpy(), frames.pose[train], x[test].numpy(), frames.pose[test], ridge)
        report[f"pose_r2_{name}"] = float(r2.mean())
        report[f"pose_r2_{name}_x"] = float(r2[0])
        report[f"pose_r2_{name}_y"] = float(r2[1])
    return report


def diagnose(model: LSPEModel, dataset: Any, seed: int = 0, holdout: float = 0.25,
             ridge: float = 1.0, max_frames: int = 4000) -> dict[str, Any]:
    """The trained model's report beside the untrained one's (same architecture, init seed ``seed``).

    The untrained model gets the same action statistics; its D-SPN is random,
    so its u fuses a random future estimate, as the trained one's would at step 0.
    Without a meaningful pose probe (module docstring) its R² are None and
    ``probe_note`` says why.
    """
    device = next(model.parameters()).device
    untrained = LSPEModel(model.config, seed=seed).to(device).eval()
    untrained.set_action_stats(model.action_mean, model.action_std)
    trained_frames = encode_frames(model, dataset, max_frames, seed=seed)
    split = probe_split(trained_frames, holdout, seed)
    note = split if isinstance(split, str) else None
    train, test = (None, None) if note else split
    untrained_frames = encode_frames(untrained, dataset, max_frames, seed=seed)
    return {
        "frames": len(trained_frames.episode),
        "test_frames": 0 if test is None else int(test.sum()),
        "test_episodes": 0 if test is None else len(np.unique(trained_frames.episode[test])),
        **({"probe_note": note} if note else {}),
        "trained": latent_report(trained_frames, train, test, ridge),
        "untrained": latent_report(untrained_frames, train, test, ridge),
    }


@dataclass
class ProbeConfig(DeviceConfig, CacheConfig):
    """``lspe-offline probe``: diagnostics of a trained checkpoint on a dataset."""

    checkpoint: str = ""
    """An LSPE checkpoint folder (e.g. runs/pretrain/checkpoint)."""
    data: str = ""
    """An MCAP file, a bag folder or a LeRobot dataset to probe on."""
    out: str | None = None
    """Folder for diagnostics.json (default: beside the checkpoint folder)."""
    seed: int = 0
    """Seed of the held-out split, the D-SPN noise and the untrained model's weights."""
    holdout: float = 0.25
    """Share of episodes held out for the pose probe."""
    ridge: float = 1.0
    """L2 penalty of the ridge pose probe."""
    frames: int = 4000
    """At most this many evenly spaced frames are encoded."""


def run_probe(cfg: ProbeConfig) -> tuple[dict[str, Any], Path]:
    """Load the checkpoint, open the data (converting a bag once), diagnose; write diagnostics.json."""
    from lspe_offline.checkpoint import write_json
    from lspe_offline.config import resolve_device
    from lspe_offline.data.convert_config import ConvertConfig
    from lspe_offline.data.sources import open_training_data

    if not cfg.checkpoint or not cfg.data:
        raise LspeError("probe needs --checkpoint and --data")
    model = LSPEModel.load(cfg.checkpoint, device=resolve_device(cfg.device))
    dataset = open_training_data(cfg.data, cache_dir=cfg.cache_dir,
                                 convert_cfg=ConvertConfig(image_size=model.config.image_size))
    if dataset.images.shape[1] != model.config.image_size:
        raise LspeError(f"{cfg.data}: frames are {dataset.images.shape[1]} px, the checkpoint "
                        f"takes {model.config.image_size}")
    report = diagnose(model, dataset, seed=cfg.seed, holdout=cfg.holdout, ridge=cfg.ridge,
                      max_frames=cfg.frames)
    out = Path(cfg.out) if cfg.out else Path(cfg.checkpoint).parent
    out.mkdir(parents=True, exist_ok=True)
    path = out / "diagnostics.json"
    write_json(path, report)
    return report, path


def format_report(report: dict[str, Any]) -> str:
    """A small table: each diagnostic, trained beside untrained (``n/a`` where the probe is not
    meaningful, and why beneath)."""
    cell = lambda v, width: f"{'n/a':>{width}s}" if v is None else f"{v:{width}.3f}"
    lines = [f"{'':24s}{'trained':>10s}{'untrained':>11s}"]
    for key, value in report["trained"].items():
        lines.append(f"{key:24s}{cell(value, 10)}{cell(report['untrained'][key], 11)}")
    if report.get("probe_note"):
        lines.append(f"(pose probe n/a: {report['probe_note']}; {report['frames']} frames)")
    else:
        lines.append(f"({report['frames']} frames, {report['test_episodes']} held-out episodes "
                     f"with {report['test_frames']} frames)")
    return "\n".join(lines)
