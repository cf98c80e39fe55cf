"""A picture of a map: the optimised trajectories coloured by run, with the loop closures drawn."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lspe_offline.mapping.pose_graph import RecordingMap
from lspe_offline.mapping.trajectory_error import aligned


def _runs(ax, pose: np.ndarray, episode_index: np.ndarray, episodes: np.ndarray, cmap) -> None:
    for k, e in enumerate(episodes):
        run = episode_index == e
        ax.plot(pose[run, 0], pose[run, 1], lw=0.8, color=cmap(k % cmap.N))


def plot_map(m: RecordingMap, odom_pose: np.ndarray, episode_index: np.ndarray, path: str | Path,
             truth: np.ndarray | None = None, title: str = "map") -> None:
    """PNG at ``path``: the odometry as recorded, the map (kept closures thin grey, rejected ones faint
    red, left-out runs named in the title) and, given the truth, the map aligned onto it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    episode_index = np.asarray(episode_index)
    episodes = np.unique(episode_index)
    cmap = plt.get_cmap("tab20")
    panels = 3 if truth is not None else 2
    fig, axes = plt.subplots(1, panels, figsize=(6 * panels, 6))
    _runs(axes[0], np.asarray(odom_pose), episode_index, episodes, cmap)
    axes[0].set_title(f"odometry ({m.report.get('frame', '?')} frame)")
    shown = np.all(m.in_map[m.closures], axis=1) if len(m.closures) else np.zeros(0, bool)
    rejected, kept = {"color": "red", "alpha": 0.15, "lw": 0.4}, {"color": "0.3", "alpha": 0.5, "lw": 0.4}
    for ok, style in ((False, rejected), (True, kept)):
        ends = m.closures[shown & (m.kept == ok)]
        if len(ends):
            xy = m.pose[ends][:, :, :2]  # [K, 2 ends, 2]
            axes[1].plot(xy[:, :, 0].T, xy[:, :, 1].T, **style)
    _runs(axes[1], m.pose, episode_index, episodes, cmap)
    left_out = m.report.get("runs_left_out", [])
    axes[1].set_title(f"map: {m.report.get('runs_joined', '?')} runs joined, {int(m.kept.sum())} of "
                      f"{len(m.kept)} closures kept" + (f"\nleft out: runs {left_out}" if left_out else ""))
    if truth is not None:
        truth = np.asarray(truth)
        on = m.in_map
        axes[2].plot(truth[on, 0], truth[on, 1], ".", ms=1, color="0.7")
        moved = np.full_like(m.pose, np.nan)
        if on.sum() >= 3:
            moved[on] = aligned(m.pose[on], truth[on])
        _runs(axes[2], moved, episode_index, episodes, cmap)
        ate = m.report.get("ate_rmse_m")
        axes[2].set_title("map aligned on the truth (grey)" + (f": ATE RMSE {ate:.2f} m" if ate is not None else ""))
    for ax in axes:
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
