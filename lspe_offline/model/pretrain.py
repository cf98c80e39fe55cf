"""``pretrain``: train the LSPE encoder φ and the D-SPN ψ jointly on recorded trajectories.

Algorithm 1, lines 10–12, offline: sample a minibatch of windows
(s_t, s_{t+1}, s_{t+k}) from the dataset, and take one Adam step on

    L = w_bisim · L_Eq.7 + w_dspn · L_Eq.5 + w_inverse · L_inverse

(lines 11 and 12 share one step: the D-SPN gets Eq. 5 and, through ẑ, Eq. 7).
Then the EMA targets move (τ, Eq. 7).

Episode ends. Episodes never mix: the sampler clamps an offset past an
episode's last frame to it and marks it (``mask_t1``, ``mask_tk``). Eq. 5
trains only on windows whose t+k is in the episode (elsewhere its target would
be the clamped last frame, not z_{t+k}); the inverse-dynamics head skips
windows without a t+1. Eq. 7 keeps the clamp on purpose: an episode's last
frame is its own successor, an absorbing state, so γ·d(ū_{i+1}, ū_{j+1}) there
bootstraps from the same frame, never from another episode. A done-flag cut
(target |r_i − r_j| alone, ``temporal_bisimulation_loss(next_valid=...)``) was
measured and rejected: MICo's reduced distance has d(x, x) = ‖x‖², not 0, so
a terminal target near 0 can only be met by shrinking every latent's norm
(the partner j is any frame). On 10 simulated runs (600 steps, 3 seeds, the
Eq. 5 mask on in both) it raised L_bisim from ~0.003 to 3–5, nearly halved the
std of u (0.59 → 0.33) and took u's held-out pose R² from 0.14 to 0.02. Most recorded episodes also end by
time-out or by the recording stopping, which are truncations, not terminals;
and the goal frame, the only one with r = 1, is an episode's last frame, so
leaving those pairs out instead would remove every reward from Eq. 7.

In ``lspe`` mode the D-SPN is conditioned on the *online* z_t, so Eq. 5 also
trains the trunk to make the future predictable (the SPR/BYOL mechanism
DESIGN.md relies on against collapse); in ``mico`` mode the condition is
detached and the D-SPN is a passenger that only serves the exploration
reward's Σ.

Everything random is drawn from seeded generators (the sampler's and one
torch generator), and a checkpoint carries all of them, so ``--resume``
continues bit-identically on a CPU. The checkpoint is written every
``save_every`` steps, at the end, and on Ctrl-C (after the step under way, then
the run stops with ``KeyboardInterrupt``): an interrupted run resumes to the
same weights as an uninterrupted one (on as many CPU threads: they order the sums).

Many GPUs (``torchrun --nproc-per-node N``, :mod:`lspe_offline.distributed`).
``batch_size`` is the global batch; each process gathers its share of the
windows and runs the conv trunk, where the compute is, on them alone. The
latents are then gathered, and the rest (Eq. 5, the fusion head, Eq. 7's
pairs, the inverse head) runs on the whole global batch in every process
alike: Eq. 7's partners come from the global batch as in one process, and so
does every random draw, so N processes take the steps one process takes at
that batch (to rounding; ``tests/test_distributed.py``). The gathered
gradient reaches each shard's trunk, DistributedDataParallel averages it, the
weights stay the same everywhere and so do the EMA targets moved from them.
Rank 0 logs and writes the checkpoint while the others wait.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from lspe_offline import distributed
from lspe_offline.checkpoint import (
    CONFIG_JSON,
    TRAINING_STATE,
    deferred_interrupt,
    load_pretrained,
    load_training_state,
    read_json,
    recover,
    write_json,
)
from lspe_offline.config import RunConfig, apply_threads, resolve_device, save_config, to_dict
from lspe_offline.data.cache import CacheConfig
from lspe_offline.errors import LspeError
from lspe_offline.model.diagnostics import diagnose, effective_rank, latent_std
from lspe_offline.model.encoder import color_jitter, random_shift
from lspe_offline.model.lspe import LSPEModel, ModelConfig
from lspe_offline.model.objectives import (
    dspn_loss,
    ema_update,
    inverse_dynamics_loss,
    temporal_bisimulation_loss,
)
from lspe_offline.progress import ProgressBar

log = logging.getLogger(__name__)

CHECKPOINT_DIR = "checkpoint"
DIAGNOSTICS_JSON = "diagnostics.json"
NORMALIZATION_JSON = "normalization.json"


@dataclass
class PretrainConfig(RunConfig, CacheConfig, ModelConfig):
    """Pretraining of the LSPE representation; the model's architecture fields and the run fields are
    inherited."""

    data: str = ""
    """Training data: an MCAP file, a ROS 2 bag folder, or a LeRobot dataset root."""
    out: str = "runs/pretrain"
    """Output folder: checkpoint/, tensorboard/, config.yaml, diagnostics.json."""
    seed: int = 0
    """Seed of the initial weights, the window sampler, augmentation, pairing and diffusion noise."""
    steps: int = 5000
    """Optimizer steps in total (a resumed run continues up to this number); the default takes about
    11 min on an idle 2-core CPU at 64x64."""
    batch_size: int = 64
    """Windows per minibatch, global: under torchrun each of N processes takes batch_size / N (a multiple
    of N is required)."""
    lr: float = 3e-4
    """Adam learning rate (constant, so a resumed run matches an uninterrupted one)."""
    tau: float = 0.99
    """EMA decay of the target trunk and fusion head (Eq. 7)."""
    gamma: float = 0.99
    """Discount γ of the temporal-aware bisimulation metric (Eq. 6-7)."""
    bisim_weight: float = 1.0
    """Weight of the temporal-aware bisimulation loss (Eq. 7)."""
    dspn_weight: float = 1.0
    """Weight of the D-SPN loss (Eq. 5)."""
    inverse_weight: float = 1.0
    """Weight of the inverse-dynamics collapse guard."""
    augment_pad: int = 4
    """DrQ random-shift padding in pixels (0: no augmentation)."""
    augment_color: float = 0.0
    """Colour jitter: each image's brightness times exp(U(−s, s)) and each channel's gain times
    exp(U(−s/3, s/3)) (:func:`~lspe_offline.model.encoder.color_jitter`); 0: none."""
    train_future: Literal["onestep", "ddim"] = "onestep"
    """Stand-in for the M-sample mean ẑ in training: onestep = x0 estimate at one noise level
    (1 net call); ddim = one short DDIM sample."""
    onestep_level: int = 90
    """Noise level (1..N) of the onestep estimate; high levels leak little of the true future."""
    train_ddim_steps: int = 2
    """DDIM steps of the ddim stand-in."""
    save_every: int = 1000
    """Write the checkpoint every this many steps (0: only at the end and on Ctrl-C, which always save)."""
    log_every: int = 20
    """TensorBoard and progress-bar interval in steps."""
    resume: bool = False
    """Continue from <out>/checkpoint (weights, optimizer, EMA, sampler and RNG state)."""
    diagnostics: bool = True
    """At the end: effective rank, latent std and the held-out pose probe, trained vs untrained."""
    probe_holdout: float = 0.25
    """Share of episodes held out for the pose probe."""
    probe_ridge: float = 1.0
    """L2 penalty of the ridge pose probe."""
    probe_frames: int = 4000
    """At most this many evenly spaced frames go into the diagnostics."""

    def model_config(self, **overrides: Any) -> ModelConfig:
        """The architecture part of this config (data-given fields passed as overrides)."""
        names = {f.name for f in dataclasses.fields(ModelConfig)}
        return ModelConfig(**{**{n: getattr(self, n) for n in names}, **overrides})


@dataclass
class PretrainResult:
    """What a pretraining run made and measured."""

    out: Path
    checkpoint: Path
    steps: int
    history: list[dict[str, float]] = field(default_factory=list)
    diagnostics: dict[str, Any] | None = None
    steps_per_second: float = 0.0

    def loss_summary(self, window: int = 50) -> dict[str, tuple[float, float]]:
        """(mean of the first ``window`` steps, mean of the last ``window``) per logged scalar."""
        if not self.history:
            return {}
        out = {}
        for k in self.history[0]:
            series = [h[k] for h in self.history if k in h]
            # Latent health is measured only on logging steps, so its window is the series' ends.
            n = window if len(series) == len(self.history) else max(1, min(3, len(series) // 2))
            out[k] = (float(np.mean(series[:n])), float(np.mean(series[-n:])))
        return out


# --- one update: a pure function of a batch that returns what it measured ------------

def compute_losses(model: LSPEModel, batch: dict[str, torch.Tensor], cfg: PretrainConfig,
                   generator: torch.Generator) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The weighted objective on one batch of windows, and its parts for logging.

    Every path (onestep or ddim stand-in, lspe or mico encoder) uses the batch's
    episode-end masks the same way (see the module docstring). Under torchrun ``batch`` is this
    process's shard, and the losses are those of the global batch (the module docstring).
    """
    rows = len(batch["obs_t"]) * distributed.world_size()
    obs_t, obs_t1, obs_tk = (_augment(batch[k], cfg.augment_pad, generator, rows, cfg.augment_color)
                             for k in ("obs_t", "obs_t1", "obs_tk"))
    b = obs_t.shape[0]

    z_t, z_t1 = model.encode(torch.cat([obs_t, obs_t1])).split(b)
    with torch.no_grad():
        zbar_t1, zbar_tk = model.encode_target(torch.cat([obs_t1, obs_tk])).split(b)
    # From here on the global batch, on every process alike (a single process has it already).
    z_t, z_t1, zbar_t1, zbar_tk = map(distributed.gather_shards, (z_t, z_t1, zbar_t1, zbar_tk))
    batch = {k: distributed.gather_shards(batch[k]) for k in ("mask_t1", "mask_tk", "reward", "action")}
    b = rows

    # Episode ends (module docstring): the sampler clamped offsets past an episode's last frame.
    # Eq. 5 trains only on items whose t+k exists; the inverse-dynamics head skips items without
    # a t+1; Eq. 7 bootstraps a last frame from itself (an absorbing state), not a done flag.
    mask_t1, mask_tk = batch["mask_t1"].float(), batch["mask_tk"].float()

    lspe = model.config.encoder == "lspe"
    cond = z_t if lspe else z_t.detach()
    loss_dspn = dspn_loss(model.dspn, zbar_tk, cond, generator, valid=mask_tk)

    if not lspe:
        z_future = torch.zeros_like(z_t)
    elif cfg.train_future == "onestep":
        z_future = model.dspn.onestep_estimate(zbar_tk, cond, cfg.onestep_level, generator)
    else:
        z_future = model.dspn.sample(cond, 1, cfg.train_ddim_steps, generator)[:, 0]

    # s_{t+1} keeps the future prediction of s_t, as Eq. 7 writes ū_{i+1}. Items whose t+k is
    # past the episode's end still get a prediction (u needs one); they only do not train ψ.
    u_t = model.fuse(z_t, z_future)
    u_t1 = model.fuse(z_t1, z_future)
    ubar_t1 = model.fuse_target(zbar_t1, z_future)

    partner = torch.randperm(b, generator=generator).to(u_t.device)
    loss_bisim = temporal_bisimulation_loss(u_t, ubar_t1, batch["reward"].float(), partner,
                                            cfg.gamma, model.config.distance_beta)
    action = (batch["action"].float() - model.action_mean) / model.action_std
    loss_inverse = inverse_dynamics_loss(model.inverse, u_t, u_t1, action, mask_t1)

    total = cfg.bisim_weight * loss_bisim + cfg.dspn_weight * loss_dspn + cfg.inverse_weight * loss_inverse
    parts = {"loss/total": total, "loss/bisim": loss_bisim, "loss/dspn": loss_dspn,
             "loss/inverse": loss_inverse}
    return total, {**parts, "_u": u_t.detach(), "_z": z_t.detach()}


def _augment(obs: torch.Tensor, pad: int, generator: torch.Generator, rows: int,
             color: float = 0.0) -> torch.Tensor:
    """DrQ's random shift (and, with ``color``, a colour jitter) of a shard of a global batch of
    ``rows``, with the draws one process makes for those rows: one draw per row of a global-shaped
    batch (the other rows blank)."""
    def both(x: torch.Tensor) -> torch.Tensor:
        return color_jitter(random_shift(x, pad, generator), color, generator)

    if rows == len(obs):
        return both(obs)
    full = obs.new_zeros((rows, *obs.shape[1:]))
    mine = distributed.shard(rows)
    full[mine] = obs
    return both(full)[mine]


class Objective(nn.Module):
    """:func:`compute_losses` as a module's forward: what DistributedDataParallel wraps under torchrun."""

    def __init__(self, model: LSPEModel, cfg: PretrainConfig):
        super().__init__()
        self.model, self.cfg = model, cfg

    def forward(self, batch: dict[str, torch.Tensor], generator: torch.Generator,
                ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        return compute_losses(self.model, batch, self.cfg, generator)


def train_step(model: LSPEModel, optimizer: torch.optim.Optimizer, batch: dict[str, torch.Tensor],
               cfg: PretrainConfig, generator: torch.Generator, measure: bool = True,
               objective: nn.Module | None = None) -> dict[str, float]:
    """One Adam step and the EMA update; returns the losses (and latent health when ``measure``).

    ``objective``: the :class:`Objective` of ``model`` that computes the losses (under torchrun wrapped
    by :func:`~lspe_offline.distributed.data_parallel`); None calls :func:`compute_losses` itself."""
    if objective is None:
        total, parts = compute_losses(model, batch, cfg, generator)
    else:
        total, parts = objective(batch, generator)
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    optimizer.step()
    ema_update(model.trunk_target, model.trunk, cfg.tau)
    ema_update(model.fusion_target, model.fusion, cfg.tau)
    u, z = parts.pop("_u"), parts.pop("_z")
    out = {k: float(v.detach()) for k, v in parts.items()}
    if measure:
        out.update({"latent/std_u": latent_std(u), "latent/std_z": latent_std(z),
                    "latent/effective_rank_u": effective_rank(u),
                    "latent/effective_rank_z": effective_rank(z)})
    return out


# --- the run ----------------------------------------------------------------------

def _dataset_summary(dataset: Any, path: str) -> dict[str, Any]:
    # The decoded cache's folder is named by the dataset's fingerprint when it has no attribute.
    fingerprint = getattr(dataset, "fingerprint", None) or Path(getattr(dataset, "root", "")).name
    return {"path": str(path), "fingerprint": str(fingerprint),
            "source": str(getattr(dataset, "meta", {}).get("source", "")),
            "frames": len(dataset.images),
            "episodes": len(np.unique(np.asarray(dataset.episode_index))),
            "fps": float(getattr(dataset, "fps", 0.0) or 0.0)}


def _check_resume(folder: Path, model_cfg: ModelConfig, summary: dict[str, Any]) -> None:
    saved = read_json(folder / CONFIG_JSON)
    if saved.get("model") != dataclasses.asdict(model_cfg):
        raise LspeError(f"{folder}: --resume with a different model config than the checkpoint's")
    saved_fp = saved.get("dataset", {}).get("fingerprint")
    if saved_fp and saved_fp != summary["fingerprint"]:
        raise LspeError(f"{folder}: --resume on different data (fingerprint {summary['fingerprint']} "
                        f"!= {saved_fp})")


def _open_frames(cfg: PretrainConfig) -> Any:
    """The decoded training frames, checked for what pretraining needs. A bag is converted at the model's
    image size (a dataset's own frame size wins), by rank 0 first under torchrun; the others then read
    the cache."""
    from lspe_offline.data.convert_config import ConvertConfig
    from lspe_offline.data.sources import open_training_data

    with distributed.main_first():
        dataset = open_training_data(cfg.data, cache_dir=cfg.cache_dir,
                                     convert_cfg=ConvertConfig(image_size=cfg.image_size))
    _, h, w, _ = dataset.images.shape
    if h != w:
        raise LspeError(f"{cfg.data}: images are {h}x{w}; the encoder takes square frames")
    longest = int(np.max(dataset.episode_to - dataset.episode_from, initial=0))
    if longest <= cfg.horizon:
        raise LspeError(f"{cfg.data}: the longest episode has {longest} frames; the D-SPN's target lies "
                        f"--horizon {cfg.horizon} frames ahead, so pretraining needs a longer one")
    return dataset


def _resume(ckpt: Path, model: LSPEModel, optimizer: torch.optim.Optimizer, sampler: Any,
            generator: torch.Generator, summary: dict[str, Any]) -> tuple[int, list[dict[str, float]]]:
    """Load the checkpoint's weights, optimiser, sampler and RNG states; returns (step, history), or
    (0, []) when a run was killed before its first checkpoint."""
    if distributed.is_main():
        recover(ckpt)  # what a kill -9 mid-save left beside the checkpoint
    distributed.barrier()  # the others read the checkpoint once rank 0 has put it back whole
    if not (ckpt / TRAINING_STATE).is_file():
        log.warning("--resume: no checkpoint in %s yet, starting from step 0", ckpt)
        return 0, []
    _check_resume(ckpt, model.config, summary)
    _, tensors = load_pretrained(ckpt)
    model.load_state_dict(tensors)
    state = load_training_state(ckpt)
    optimizer.load_state_dict(state["optimizer"])
    sampler.load_state_dict(state["sampler"])
    generator.set_state(state["generator"])
    torch.set_rng_state(state["torch_rng"])
    step = int(state["step"])
    log.info("resumed from %s at step %d", ckpt, step)
    return step, list(state["history"])


def pretrain(cfg: PretrainConfig) -> PretrainResult:
    """Train φ and ψ on ``cfg.data``; write ``<out>/checkpoint``, TensorBoard logs and diagnostics."""
    from torch.utils.tensorboard import SummaryWriter

    from lspe_offline.data.windows import WindowSampler

    if not cfg.data:
        raise LspeError("pretrain needs --data (an MCAP file, a bag folder or a LeRobot dataset)")
    device = distributed.setup(resolve_device(cfg.device))
    distributed.per_process(cfg.batch_size)  # a global batch that does not split fails before any work
    main = distributed.is_main()
    apply_threads(cfg.threads)
    out = Path(cfg.out)
    ckpt = out / CHECKPOINT_DIR
    dataset = _open_frames(cfg)
    model_cfg = cfg.model_config(image_size=int(dataset.images.shape[1]),
                                 action_dim=int(np.asarray(dataset.action).shape[1]))
    summary = _dataset_summary(dataset, cfg.data)

    model = LSPEModel(model_cfg, seed=cfg.seed).to(device)
    actions = torch.as_tensor(np.asarray(dataset.action), dtype=torch.float32)
    model.set_action_stats(actions.mean(0), actions.std(0))
    optimizer = torch.optim.Adam(model.online_parameters(), lr=cfg.lr)
    sampler = WindowSampler(dataset, horizon=cfg.horizon, batch_size=cfg.batch_size, seed=cfg.seed,
                            device=device, rank=distributed.rank(), world_size=distributed.world_size())
    # A stream of its own (seed + 1) so that augmentation and noise do not echo the sampler's draws.
    generator = torch.Generator().manual_seed(cfg.seed + 1)
    step, history = (_resume(ckpt, model, optimizer, sampler, generator, summary) if cfg.resume
                     else (0, []))

    if main:
        save_config(cfg, out)
    writer = SummaryWriter(str(out / "tensorboard"), purge_step=step or None) if main else None

    def save() -> None:
        if main:  # the state is the same on every process (the module docstring)
            extra_config = {"pretrain": to_dict(cfg), "dataset": summary, "step": step}
            norm = {"action": {"mean": model.action_mean.tolist(), "std": model.action_std.tolist()}}
            state = {"step": step, "optimizer": optimizer.state_dict(), "sampler": sampler.state_dict(),
                     "generator": generator.get_state(), "torch_rng": torch.get_rng_state(),
                     "history": history}
            model.save(ckpt, extra_json={NORMALIZATION_JSON: norm}, extra_config=extra_config,
                       training_state=state)
        distributed.barrier()

    model.train()
    objective = distributed.data_parallel(Objective(model, cfg), device)
    batches = iter(sampler)
    bar = ProgressBar(total=cfg.steps, initial=step, disable=not cfg.progress or not main, desc="pretrain",
               dynamic_ncols=True)
    t0, start_step, saved_at = time.perf_counter(), step, None
    with deferred_interrupt() as interrupted:
        while step < cfg.steps and not distributed.any_process(interrupted()):
            logging_step = (step + 1) % cfg.log_every == 0 or step + 1 == cfg.steps or step == 0
            metrics = train_step(model, optimizer, next(batches), cfg, generator, measure=logging_step,
                                 objective=objective)
            step += 1
            history.append(metrics)
            if logging_step and main:
                for k, v in metrics.items():
                    writer.add_scalar(k, v, step)
                rate = (step - start_step) / max(time.perf_counter() - t0, 1e-9)
                writer.add_scalar("speed/steps_per_s", rate, step)
                bar.set_postfix(bisim=f"{metrics['loss/bisim']:.3f}", dspn=f"{metrics['loss/dspn']:.3f}",
                                inv=f"{metrics['loss/inverse']:.3f}", it_s=f"{rate:.1f}")
            bar.update(1)
            if cfg.save_every > 0 and step % cfg.save_every == 0 and step < cfg.steps:
                save()
                saved_at = step
        bar.close()
        elapsed = time.perf_counter() - t0
        if saved_at != step:
            save()
        stopped = distributed.any_process(interrupted())  # a Ctrl-C during the last save waited for it
    if stopped:
        if writer is not None:
            writer.close()
        log.warning("interrupted at step %d of %d: checkpoint saved in %s (--resume continues from it)",
                    step, cfg.steps, ckpt)
        raise KeyboardInterrupt

    result = PretrainResult(out=out, checkpoint=ckpt, steps=step, history=history,
                            steps_per_second=(step - start_step) / elapsed if elapsed > 0 else 0.0)
    if writer is None:  # not rank 0: the outputs are its to write
        return result
    if cfg.diagnostics:
        model.eval()
        report = diagnose(model, dataset, seed=cfg.seed, holdout=cfg.probe_holdout,
                          ridge=cfg.probe_ridge, max_frames=cfg.probe_frames)
        report["loss"] = {k: {"start": s, "end": e} for k, (s, e) in result.loss_summary().items()}
        write_json(out / DIAGNOSTICS_JSON, report)
        for side in ("trained", "untrained"):
            for k, v in report[side].items():
                if v is not None:  # a pose probe too small to mean anything has no number
                    writer.add_scalar(f"diagnostics_{side}/{k}", v, step)
        result.diagnostics = report
    writer.close()
    return result
