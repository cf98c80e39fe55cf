"""Hindsight goals for goal-conditioned IQL: every recorded run becomes a run that reached somewhere.

A recorded dataset has one goal per episode, and only the runs that drove to it
ever earn the sparse reward; on a few dozen runs that is a few dozen successes,
too few for a policy to learn what the goal vector means. Hindsight relabelling
(Andrychowicz et al. 2017; offline, as in GCIQL / HIQL, Park et al. 2023)
replaces the goal of a share of each batch by a position the same episode
reaches later: the robot's own future is, in hindsight, a goal it reached.

For a sampled transition (s_t, a_t, s_{t+1}) of an episode that ends at frame
T, the hindsight goal is the odometry position of frame t + k with k uniform
on {1, ..., T − t} (HER's "future" strategy), so hindsight goals range from
the next step to the end of the run, the same distances as recorded goals;
with a ``horizon`` H, k is uniform on {1, ..., min(T − t, H)} (the graph
learner's actor, which only reaches waypoints a few seconds ahead).
It is written into both observations as the goal in that frame's robot frame
(:func:`goal_in_robot_frame`, then the dataset's feature normalisation), the
task reward becomes 1 when s_{t+1} lies within the success radius of it (and
the transition terminal), and the exploration bonus of the transition is
kept: r' = 1[reached] + β·F̃_t. The bonus belongs to the transition, not to
the goal, so LSPE, RND and ICM still shape exploration value on relabelled
goals.

Measured on the paper benchmark's three easy datasets (24 runs each, 1,500
IQL updates, 36 held-out layouts each, 108 episodes in all): success 8% with a
share of 0.5 (one dataset), 11% with 0.8 and 16% with 1.0. The default is 1.0:
every goal the policy trains on is one the run reached, and the recorded goal
enters through the features' normalisation and evaluation only. Lower it when
the recorded goals are the task and plentiful.

Everything is precomputed as tensors on the transitions' device, so a batch
costs one gather and a few element-wise operations, not a Python loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from lspe_offline.policy.planner import to_robot_frame as robot_frame


@dataclass
class HindsightGoals:
    """What relabelling needs per transition, and the goal columns' normalisation."""

    share: float
    """Share of each batch whose goal is replaced by a hindsight goal."""
    radius: float
    """Success radius (m): a hindsight goal within it of s_{t+1} is reached."""
    pose: torch.Tensor
    """[T, 3] pose of each transition's s_t."""
    next_pose: torch.Tensor
    """[T, 3] pose of its s_{t+1}."""
    position: torch.Tensor
    """[T] position of s_t in the episode-sorted row order."""
    last: torch.Tensor
    """[T] sorted position of its episode's last frame."""
    sorted_xy: torch.Tensor
    """[N, 2] odometry positions of all rows in episode-sorted order."""
    bonus: torch.Tensor
    """[T] r' − r: the exploration part of each transition's reward (kept under a new goal)."""
    goal_columns: tuple[int, int]
    """Columns of (goal_forward, goal_left) in the observation vector."""
    goal_mean: torch.Tensor
    goal_std: torch.Tensor
    horizon: int = 0
    """Hindsight goals at most this many frames ahead (0: up to the episode's end)."""

    @classmethod
    def build(cls, pose: np.ndarray, episode_index: np.ndarray, frame_index: np.ndarray,
              keep: np.ndarray, next_rows: np.ndarray, bonus: np.ndarray, goal_column: int,
              obs_mean: np.ndarray, obs_std: np.ndarray, share: float, radius: float,
              device: str, horizon: int = 0) -> HindsightGoals:
        order = np.lexsort((frame_index, episode_index))
        position = np.empty(len(order), dtype=np.int64)
        position[order] = np.arange(len(order))
        ep_sorted = episode_index[order]
        # Sorted position of each episode's last frame, for every sorted position.
        is_last = np.r_[ep_sorted[1:] != ep_sorted[:-1], True]
        last_positions = np.flatnonzero(is_last)
        last_of_sorted = last_positions[np.searchsorted(last_positions, np.arange(len(order)))]
        t = lambda a, dt=torch.float32: torch.as_tensor(np.ascontiguousarray(a), dtype=dt,
                                                        device=device)
        cols = slice(goal_column, goal_column + 2)
        return cls(share=float(share), radius=float(radius),
                   pose=t(pose[keep]), next_pose=t(pose[next_rows]),
                   position=t(position[keep], torch.int64),
                   last=t(last_of_sorted[position[keep]], torch.int64),
                   sorted_xy=t(pose[order, :2]), bonus=t(bonus),
                   goal_columns=(goal_column, goal_column + 1),
                   goal_mean=t(obs_mean[cols]), goal_std=t(obs_std[cols]), horizon=int(horizon))

    def future_positions(self, idx: torch.Tensor, draw: torch.Tensor) -> torch.Tensor:
        """Sorted row positions of the hindsight goals of transitions ``idx``, from uniform ``draw`` in
        [0, 1): t + k with k uniform on {1, ..., min(T − t, horizon)}, never past the episode's end."""
        now_at, last = self.position[idx], self.last[idx]
        span = (last - now_at).clamp_min(1)
        if self.horizon > 0:
            span = span.clamp_max(self.horizon)
        k = 1 + torch.floor(draw * span).long()
        return torch.minimum(now_at + k, last)

    def relabel(self, batch: dict[str, torch.Tensor], idx: torch.Tensor,
                generator: torch.Generator) -> dict[str, torch.Tensor]:
        """Replace the goal of a ``share`` of ``batch`` (rows ``idx`` of the transitions) in place."""
        n = len(idx)
        draws = torch.rand(n, 2, generator=generator).to(idx.device)
        chosen = draws[:, 0] < self.share
        # k uniform on {1, ..., min(T − t, horizon)}; a terminal transition (t = T) keeps its own position.
        future = self.future_positions(idx, draws[:, 1])
        goal = self.sorted_xy[future]
        now, nxt = self.pose[idx], self.next_pose[idx]
        g_now = (robot_frame(goal, now) - self.goal_mean) / self.goal_std
        g_next = (robot_frame(goal, nxt) - self.goal_mean) / self.goal_std
        reached = (torch.linalg.vector_norm(goal - nxt[:, :2], dim=1) <= self.radius).float()
        a, b = self.goal_columns
        pick = chosen[:, None]
        batch["observations"] = batch["observations"].clone()
        batch["next_observations"] = batch["next_observations"].clone()
        batch["observations"][:, a:b + 1] = torch.where(pick, g_now, batch["observations"][:, a:b + 1])
        batch["next_observations"][:, a:b + 1] = torch.where(pick, g_next,
                                                             batch["next_observations"][:, a:b + 1])
        batch["rewards"] = torch.where(chosen, reached + self.bonus[idx], batch["rewards"])
        batch["dones"] = torch.where(chosen, reached, batch["dones"])
        return batch
