"""The goal of each frame of an episode, and which source gave it (DESIGN.md: topic, command line,
marker, hindsight)."""

from __future__ import annotations

import numpy as np

from lspe_offline.data import align
from lspe_offline.data.convert_config import ConvertConfig
from lspe_offline.data.episodes import EpisodeBuffer
from lspe_offline.errors import LspeError


def episode_goals(buf: EpisodeBuffer, cfg: ConvertConfig, grid: np.ndarray, pose: np.ndarray,
                  ) -> tuple[np.ndarray, str]:
    """World-frame goal per frame (on ``grid``, at ``pose``), and which source gave it."""
    n = len(grid)
    marker_goal = (buf.marker_start or {}).get("goal")
    goal_t, goal_v = buf.sorted_goals()
    has_topic = len(goal_t) > 0 or buf.inherited_goal is not None
    source = cfg.goal_source
    if source == "auto":
        if cfg.goal is not None:
            source = "fixed"
        elif has_topic:
            source = "topic"
        elif marker_goal is not None:
            source = "marker"
        else:
            source = "hindsight"
    if source == "fixed":
        if cfg.goal is None or len(cfg.goal) != 2:
            raise LspeError(f"goal_source 'fixed' needs --goal X,Y (got {cfg.goal})")
        return np.tile(np.asarray(cfg.goal, dtype=np.float64), (n, 1)), source
    if source == "topic":
        if len(goal_t):
            held, had = align.hold_last(goal_t, goal_v, grid)
            # Frames before the episode's first goal message take the one that came before it.
            first = np.asarray(buf.inherited_goal if buf.inherited_goal is not None else goal_v[0])
            held[~had] = first
            return held, source
        if buf.inherited_goal is not None:
            return np.tile(np.asarray(buf.inherited_goal, dtype=np.float64), (n, 1)), source
        raise LspeError(f"{buf.bag}: goal_source 'topic' but episode {buf.index_in_bag} has no goal message")
    if source == "marker":
        if marker_goal is None or len(marker_goal) != 2:
            raise LspeError(f"{buf.bag}: goal_source 'marker' but episode {buf.index_in_bag}'s "
                            f"start marker has no 'goal' [x, y]")
        return np.tile(np.asarray(marker_goal, dtype=np.float64), (n, 1)), source
    return np.tile(pose[-1, :2], (n, 1)), "hindsight"
