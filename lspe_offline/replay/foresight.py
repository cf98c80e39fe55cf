"""The model's view of a run: latents, D-SPN samples, tr(Σ_t), F_t, and the policy's actions.

F_t is not recomputed here. :func:`lspe_offline.rewards.relabel.erf_bonus` —
the very function ``relabel`` scores a dataset with — runs over the whole
dataset with relabel's seed, direction, batch size and M, and returns the
latents and samples of every row with the bonus (``return_latents``), so the
ones shown are the ones F_t was computed from, at the cost of a single pass.

It always runs over every frame of the dataset, even when replay shows only
some episodes, as relabel does (the ERF's D-SPN samples start from the policy
features' fixed noise, ``feature_seed`` 0 as in relabel's default).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from lspe_offline.data.cache import measured_pose
from lspe_offline.errors import LspeError
from lspe_offline.progress import ProgressBar


@dataclass
class Foresight:
    """Per dataset row: what the LSPE model made of the frame."""

    z: np.ndarray
    """(N, dz) trunk latent z_t."""
    z_samples: np.ndarray
    """(N, M, dz) D-SPN samples of z_{t+k}."""
    u: np.ndarray
    """(N, d) future-aware latent u_t."""
    u_samples: np.ndarray
    """(N, M, d) latent of each sample, g([z_t; ẑ^{(m)}_{t+k}]) (what Σ_t is the covariance of)."""
    trace_sigma: np.ndarray
    """(N,) tr(Σ_t), Eq. 9."""
    bonus: np.ndarray
    """(N,) F_t as relabel computes it (0 on an episode's last frame)."""
    horizon: int
    """k: how many frames ahead the D-SPN predicts."""
    z_future: np.ndarray
    """(N, dz) z of the frame k steps later in the same episode, NaN where the episode ends first."""

    def take(self, rows: np.ndarray) -> Foresight:
        """The same quantities for dataset rows ``rows`` only."""
        return Foresight(z=self.z[rows], z_samples=self.z_samples[rows], u=self.u[rows],
                         u_samples=self.u_samples[rows], trace_sigma=self.trace_sigma[rows],
                         bonus=self.bonus[rows], horizon=self.horizon, z_future=self.z_future[rows])


def future_rows(episode: np.ndarray, frame_index: np.ndarray, k: int) -> np.ndarray:
    """Row of the frame k steps later in the same episode, or −1."""
    key = {(int(e), int(f)): i for i, (e, f) in enumerate(zip(episode, frame_index))}
    return np.asarray([key.get((int(e), int(f) + k), -1) for e, f in zip(episode, frame_index)],
                      dtype=np.int64)


def compute_foresight(dataset, checkpoint: Path, num_samples: int, ddim_steps: int, batch_size: int,
                      seed: int, device: str, direction: str = "random") -> Foresight:
    """Run the checkpoint over every row of ``dataset`` and score F_t exactly as relabel does."""
    from lspe_offline.data.episodes import successor_rows
    from lspe_offline.model.lspe import load_lspe_model
    from lspe_offline.rewards.erf import predictive_covariance
    from lspe_offline.rewards.relabel import erf_bonus

    model = load_lspe_model(checkpoint, device)
    images = np.asarray(dataset.images)
    if images.ndim != 4 or images.shape[-1] != 3:
        raise LspeError(f"{getattr(dataset, 'root', 'dataset')}: images must be (N, H, W, 3), "
                        f"got {images.shape}")
    episode = np.asarray(dataset.episode_index).astype(np.int64)
    frame_index = np.asarray(dataset.frame_index).astype(np.int64)
    successor = successor_rows(episode, frame_index)
    bonus, outs = erf_bonus(model, images, episode, frame_index, successor, direction, seed, num_samples,
                            ddim_steps, batch_size, device, progress=True, return_latents=True)
    n = len(images)
    with torch.inference_mode():
        trace = np.concatenate([
            torch.diagonal(predictive_covariance(torch.from_numpy(outs["u_samples"][a:a + 4096])),
                           dim1=-2, dim2=-1).sum(-1).numpy()
            for a in ProgressBar(range(0, n, 4096), desc="tr Σ", leave=False)])
    k = int(model.config.horizon)
    fut = future_rows(episode, frame_index, k)
    z_future = np.full_like(outs["z"], np.nan)
    z_future[fut >= 0] = outs["z"][fut[fut >= 0]]
    return Foresight(z=outs["z"], z_samples=outs["samples"], u=outs["u"], u_samples=outs["u_samples"],
                     trace_sigma=trace.astype(np.float32), bonus=np.asarray(bonus, np.float32),
                     horizon=k, z_future=z_future)


def _tracked_actions(policy, images: np.ndarray, goals: np.ndarray, states: np.ndarray,
                     commands: np.ndarray, episode: np.ndarray, frame: np.ndarray,
                     ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """:func:`policy_actions` of a policy that carries its pose estimate from step to step: every
    episode driven through in order, from a fresh memory, with step t of all episodes in one batch."""
    from lspe_offline.policy.planner import to_world

    order = np.lexsort((frame, episode))
    _, starts = np.unique(episode[order], return_index=True)
    lengths = np.diff(np.r_[starts, len(order)])
    memory = np.zeros((len(starts), policy.memory_dim), np.float32)
    actions = np.zeros((len(images), 2), np.float32)
    localised = np.zeros((len(images), 2), np.float32)
    waypoint = np.zeros((len(images), 2), np.float32)
    planner = policy.module.planner
    for t in ProgressBar(range(int(lengths.max(initial=0))), desc="policy", leave=False):
        live = np.flatnonzero(lengths > t)
        rows = order[starts[live] + t]
        # A copy: the dataset's images are a read-only memory map.
        act, memory[live] = policy.step_batch(np.array(images[rows]), goals[rows], states[rows],
                                              commands[rows], memory[live])
        actions[rows] = act
        est = torch.from_numpy(memory[live, :3])
        with torch.inference_mode():
            wp, _ = planner.plan(est, torch.from_numpy(goals[rows]))
        localised[rows] = memory[live, :2]
        waypoint[rows] = to_world(wp, est).numpy()
    return actions, {"localised": localised, "waypoint": waypoint}


def policy_actions(policy_path: Path, dataset, batch_size: int, device: str,
                   ) -> tuple[np.ndarray, dict[str, np.ndarray] | None]:
    """The policy's action for every row of ``dataset``, in batches: (N, 2); and, for the ``graph``
    learner, its high level's view of each row (world coordinates): ``localised`` (N, 2), where it
    believed the robot was, and ``waypoint`` (N, 2), the subgoal it sent the actor to.

    Each row gets what the robot knew then: the previous frame's velocity and command, and, for a
    policy that tracks its pose, the memory of the episode's previous frame.
    """
    from lspe_offline.policy.body_feature import previous_state
    from lspe_offline.policy.inference import Policy
    from lspe_offline.policy.planner import to_world

    policy = Policy.load(policy_path, device=device, threads=None)
    images = np.asarray(dataset.images)
    goals = np.asarray(dataset.goal, np.float32)
    poses = np.asarray(measured_pose(dataset), np.float32) if policy.privileged else None
    episode, frame = np.asarray(dataset.episode_index), np.asarray(dataset.frame_index)
    states = previous_state(np.asarray(dataset.state, np.float32), episode, frame)
    commands = previous_state(np.asarray(dataset.action, np.float32), episode, frame)
    if policy.tracks:
        return _tracked_actions(policy, images, goals, states, commands, episode, frame)
    parts, plans = [], []
    for a in ProgressBar(range(0, len(images), batch_size), desc="policy", leave=False):
        # A copy per batch: the dataset's images are a read-only memory map.
        batch = np.array(images[a:a + batch_size])
        pose = None if poses is None else poses[a:a + batch_size]
        act = policy.act_batch(batch, goals[a:a + batch_size], states[a:a + batch_size],
                               commands[a:a + batch_size], pose)
        parts.append(np.asarray(act, np.float32))
        plan = policy.waypoints(batch, goals[a:a + batch_size], pose)
        if plan is not None:
            est = torch.from_numpy(plan["pose"])
            plans.append((plan["pose"][:, :2],
                          to_world(torch.from_numpy(plan["waypoint"]), est).numpy()))
    actions = np.concatenate(parts) if parts else np.zeros((0, 2), np.float32)
    if not plans:
        return actions, None
    return actions, {"localised": np.concatenate([p[0] for p in plans]).astype(np.float32),
                     "waypoint": np.concatenate([p[1] for p in plans]).astype(np.float32)}
