"""Multi-rate alignment of one episode's streams onto a fixed-fps frame grid.

LeRobot stamps frame ``i`` of an episode as ``i / fps``, so whatever the bag's
rates (camera 15 Hz, odometry 50 Hz, commands 10 Hz), each frame must be given
the values *at its grid time*:

- camera: the image nearest in time (its error is reported; frames with no
  image within tolerance are dropped),
- odometry: linearly interpolated (yaw unwrapped first, so a turn through
  +-pi does not average to zero),
- command: the last one issued at or before the frame (zero-order hold), the
  value a robot's controller actually applies.

All functions here are pure numpy on nanosecond int64 times, so they are unit
tested without bags.
"""

from __future__ import annotations

import math

import numpy as np

NS = 1_000_000_000


def command_phase_ns(cmd_t: np.ndarray, period_ns: int) -> int | None:
    """The circular-mean phase of command times modulo the frame period.

    Anchoring the grid on the command clock makes frame ``i`` coincide with
    control step ``i``, so "last command held" picks the command that step
    applied, even when log times carry a few milliseconds of jitter.
    """
    if len(cmd_t) == 0:
        return None
    angles = 2.0 * np.pi * (np.mod(cmd_t, period_ns) / period_ns)
    mean = math.atan2(float(np.sin(angles).mean()), float(np.cos(angles).mean()))
    return int(round((mean % (2.0 * np.pi)) / (2.0 * np.pi) * period_ns)) % period_ns


def frame_grid(lo_ns: int, hi_ns: int, fps: int, phase_ns: int | None = None,
               spans: list[tuple[int, int]] | None = None) -> np.ndarray:
    """Frame times ``t0 + i/fps`` covering [lo, hi], starting at the first one with the given phase.

    With ``spans`` ([a, b] pairs), only the frames that fall inside one: the same times, without
    those of the stretches between (a clock jump of hours inside an episode would otherwise be
    hours of frames, all to be dropped). :func:`frame_count` is the number without spans.
    """
    t0, period, n = _grid(lo_ns, hi_ns, fps, phase_ns)
    if n <= 0:
        return np.zeros(0, dtype=np.int64)
    if spans is None:
        index = np.arange(n)
    else:
        parts = [np.arange(max(0, math.ceil((a - t0) / period)),
                           min(n - 1, math.floor((b - t0) / period)) + 1) for a, b in spans]
        index = np.unique(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.int64)
    return (t0 + np.round(index * period)).astype(np.int64)


def frame_count(lo_ns: int, hi_ns: int, fps: int, phase_ns: int | None = None) -> int:
    """How many frames :func:`frame_grid` puts on [lo, hi] (without spans)."""
    return max(0, _grid(lo_ns, hi_ns, fps, phase_ns)[2])


def _grid(lo_ns: int, hi_ns: int, fps: int, phase_ns: int | None) -> tuple[int, float, int]:
    """(first frame time, period, frame count) of the grid on [lo, hi]."""
    period = NS // fps if NS % fps == 0 else NS / fps
    if hi_ns < lo_ns:
        return lo_ns, period, 0
    t0 = lo_ns
    if phase_ns is not None:
        # The first time >= lo whose offset modulo the period equals the phase.
        t0 = lo_ns + int((phase_ns - lo_ns) % period)
    return t0, period, int(math.floor((hi_ns - t0) / period)) + 1


def spans(t: np.ndarray, max_gap_ns: float, margin_ns: float = 0) -> list[tuple[int, int]]:
    """[first - margin, last + margin] of each run of sorted times ``t`` with no gap over ``max_gap_ns``."""
    if len(t) == 0:
        return []
    cuts = np.flatnonzero(np.diff(t) > max_gap_ns)
    starts, ends = np.r_[0, cuts + 1], np.r_[cuts, len(t) - 1]
    return [(int(t[a] - margin_ns), int(t[b] + margin_ns)) for a, b in zip(starts, ends)]


def nearest(src_t: np.ndarray, query_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest source time for each query (``src_t`` sorted), and |error| in ns."""
    if len(src_t) == 0:
        return np.zeros(len(query_t), dtype=np.int64), np.full(len(query_t), np.iinfo(np.int64).max)
    right = np.searchsorted(src_t, query_t, side="left").clip(0, len(src_t) - 1)
    left = (right - 1).clip(0, len(src_t) - 1)
    err_r = np.abs(src_t[right] - query_t)
    err_l = np.abs(src_t[left] - query_t)
    idx = np.where(err_l <= err_r, left, right)
    return idx.astype(np.int64), np.minimum(err_l, err_r)


def interpolate_odometry(odom_t: np.ndarray, pose: np.ndarray, twist: np.ndarray,
                         query_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose (x, y, yaw) and twist (vx, wz) at the query times, linearly interpolated.

    ``odom_t`` must be sorted and unique. Yaw is unwrapped before interpolating
    and wrapped back to (-pi, pi] after. Queries outside the samples take the
    nearest end value (callers drop frames too far from any sample).
    """
    t = (odom_t - odom_t[0]).astype(np.float64)
    q = (query_t - odom_t[0]).astype(np.float64)
    yaw = np.unwrap(pose[:, 2])
    out_pose = np.stack([np.interp(q, t, pose[:, 0]), np.interp(q, t, pose[:, 1]),
                         wrap_angle(np.interp(q, t, yaw))], axis=1)
    out_twist = np.stack([np.interp(q, t, twist[:, 0]), np.interp(q, t, twist[:, 1])], axis=1)
    return out_pose, out_twist


def hold_last(src_t: np.ndarray, values: np.ndarray, query_t: np.ndarray,
              lookahead_ns: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The last value issued at or before each query (+ a small lookahead for log jitter).

    Returns (values, had_one): before the first source time the value is zero
    and ``had_one`` is False (a robot given no command stands still).
    """
    idx = np.searchsorted(src_t, query_t + lookahead_ns, side="right") - 1
    had = idx >= 0
    out = np.zeros((len(query_t),) + values.shape[1:], dtype=np.float64)
    if len(src_t):
        out[had] = values[idx[had]]
    return out, had


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def goal_in_robot_frame(goal_xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World-frame goals (N, 2) seen from poses (N, 3): (forward, left) in metres."""
    dx = goal_xy[:, 0] - pose[:, 0]
    dy = goal_xy[:, 1] - pose[:, 1]
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=1)


def first_success(pose: np.ndarray, goal_xy: np.ndarray, radius: float) -> int | None:
    """Index of the first frame whose position lies within ``radius`` of its goal (DESIGN.md)."""
    dist = np.hypot(pose[:, 0] - goal_xy[:, 0], pose[:, 1] - goal_xy[:, 1])
    hits = np.flatnonzero(dist <= radius)
    return int(hits[0]) if len(hits) else None
