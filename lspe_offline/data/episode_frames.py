"""One episode put on the fps grid: :class:`EpisodeFrames`, made by :func:`align_episode`.

The grid arithmetic (nearest sample, interpolation, held commands) is :mod:`lspe_offline.data.align`;
this module applies it to one buffered episode, decoding only the images the frames use.
"""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import Executor, Future
from dataclasses import dataclass
from typing import Any

import numpy as np

from lspe_offline.bags.reader import BagMessage
from lspe_offline.data import align
from lspe_offline.data.convert_config import ConvertConfig
from lspe_offline.data.episodes import EpisodeBuffer
from lspe_offline.data.goals import episode_goals
from lspe_offline.data.image_decoder import ImageDecoder
from lspe_offline.errors import LspeError

NS = align.NS


@dataclass
class EpisodeFrames:
    """One episode on the fps grid: every per-frame array of the dataset's features."""

    t_ns: np.ndarray
    images: np.ndarray
    state: np.ndarray
    pose: np.ndarray
    action: np.ndarray
    goal_world: np.ndarray
    goal_robot: np.ndarray
    reward: np.ndarray
    done: np.ndarray
    success: np.ndarray
    align_error_ns: np.ndarray
    odom_error_ns: np.ndarray
    goal_source: str
    frames_dropped: int
    corrupt_images: int
    truncated_at_goal: bool
    nonfinite_samples: int = 0
    """Odometry and command samples dropped for being NaN or infinite."""
    longest_silence_ns: int = 0
    """The longest stretch of the episode without a camera image (a clock jump shows as hours)."""
    truth: np.ndarray | None = None
    """(N, 3) ground-truth pose per frame from the ``truth`` topic (measurement only); None without one."""

    def __len__(self) -> int:
        return len(self.t_ns)


def align_episode(buf: EpisodeBuffer, cfg: ConvertConfig, decoder: ImageDecoder,
                  camera_topic: str, pool: Executor | None = None) -> EpisodeFrames | None:
    """Put one episode on the fps grid; None when nothing aligns (no camera or no odometry).

    Only the images frames pick are decoded (with ``pool``, several at once:
    OpenCV releases the GIL), and only the odometry samples that bracket a
    frame time are decoded for the interpolation.
    """
    cam_t, cam_msgs = buf.sorted_camera()
    odom_t, odom_at = buf.odometry_sampler()
    cmd_t, cmd_v = buf.sorted_commands()
    if len(cam_t) == 0 or len(odom_t) == 0:
        return None
    tol = int(cfg.max_align_error_s * NS)
    period = NS / cfg.fps
    lo = max(int(cam_t[0]) - tol, int(odom_t[0]))
    hi = min(int(cam_t[-1]) + tol, int(odom_t[-1]))
    phase = align.command_phase_ns(cmd_t, int(period))
    # Frames only where the camera has images: a frame further than tol + a period from every image
    # is dropped below anyway, and counted as dropped all the same.
    near_camera = align.spans(cam_t, 2 * (tol + period), margin_ns=tol + period)
    grid = align.frame_grid(lo, hi, cfg.fps, phase, spans=near_camera)
    outside = align.frame_count(lo, hi, cfg.fps, phase) - len(grid)
    if len(grid) == 0:
        return None

    cam_idx, cam_err = align.nearest(cam_t, grid)
    _, odom_err = align.nearest(odom_t, grid)
    keep = (cam_err <= tol) & (odom_err <= tol)

    frames, corrupt = _decode_picked(buf, decoder, camera_topic, pool, cam_t, cam_msgs, grid, cam_idx,
                                     cam_err, keep, tol)

    dropped = int((~keep).sum()) + outside
    grid, cam_err, odom_err = grid[keep], cam_err[keep], odom_err[keep]
    if len(grid) == 0:
        return None
    images = np.stack([frames[i] for i in np.flatnonzero(keep)])
    frames.clear()
    # np.interp reads only the two samples around each query: decode just those.
    below = np.searchsorted(odom_t, grid, side="right") - 1
    need = np.unique(np.concatenate([below, below + 1]).clip(0, len(odom_t) - 1))
    odom_pose, odom_twist = odom_at(need)
    finite = np.isfinite(odom_pose).all(1) & np.isfinite(odom_twist).all(1)
    cmd_finite = np.isfinite(cmd_v).all(1)
    nonfinite = int((~finite).sum() + (~cmd_finite).sum())
    if not finite.all():
        # A NaN or infinite sample is dropped; a frame with no finite sample left in tolerance goes too.
        need, odom_pose, odom_twist = need[finite], odom_pose[finite], odom_twist[finite]
        _, odom_err = align.nearest(odom_t[need], grid)
        near = odom_err <= tol
        dropped += int((~near).sum())
        grid, images, cam_err, odom_err = grid[near], images[near], cam_err[near], odom_err[near]
        if len(grid) == 0:
            return None
    cmd_t, cmd_v = cmd_t[cmd_finite], cmd_v[cmd_finite]
    pose, twist = align.interpolate_odometry(odom_t[need], odom_pose, odom_twist, grid)
    source_t, source_pose = buf.sorted_pose_source()
    if len(source_t):  # a SLAM pose where the bag has one; the odometry keeps the body velocity
        pose = align.interpolate_odometry(source_t, source_pose, np.zeros((len(source_t), 2)), grid)[0]
    # A small lookahead absorbs log-time jitter of commands issued at the frame's own step.
    action, _ = align.hold_last(cmd_t, cmd_v, grid, lookahead_ns=int(0.3 * period))
    goal_world, source = episode_goals(buf, cfg, grid, pose)

    truth_t, truth_pose = buf.sorted_truth()
    truth = (align.interpolate_odometry(truth_t, truth_pose, np.zeros((len(truth_t), 2)), grid)[0]
             if len(truth_t) else None)

    n = len(grid)
    hit = align.first_success(pose, goal_world, cfg.success_radius)
    truncated = hit is not None and hit + 1 < n
    if hit is not None:
        n = hit + 1
    reward = np.zeros(n, dtype=np.float32)
    success = np.zeros(n, dtype=bool)
    done = np.zeros(n, dtype=bool)
    done[-1] = True
    if hit is not None:
        reward[hit] = 1.0
        success[hit] = True
    return EpisodeFrames(
        t_ns=grid[:n], images=images[:n], state=twist[:n], pose=pose[:n], action=action[:n],
        goal_world=goal_world[:n], goal_robot=align.goal_in_robot_frame(goal_world[:n], pose[:n]),
        reward=reward, done=done, success=success, align_error_ns=cam_err[:n],
        odom_error_ns=odom_err[:n], goal_source=source, frames_dropped=dropped,
        corrupt_images=corrupt, truncated_at_goal=truncated, nonfinite_samples=nonfinite,
        longest_silence_ns=int(np.diff(cam_t).max(initial=0)),
        truth=truth[:n] if truth is not None else None,
    )


def _decode_picked(buf: EpisodeBuffer, decoder: ImageDecoder, camera_topic: str, pool: Executor | None,
                   cam_t: np.ndarray, cam_msgs: list, grid: np.ndarray, cam_idx: np.ndarray,
                   cam_err: np.ndarray, keep: np.ndarray, tol: int) -> tuple[dict[int, np.ndarray], int]:
    """Decode the image each kept frame picks ((frames by grid row, corrupt images)); a corrupt one
    falls back to its other neighbour in tolerance. ``keep``, ``cam_idx`` and ``cam_err`` are updated
    in place: a frame with no decodable image in tolerance is no longer kept."""

    def decode(j: int) -> np.ndarray | None:
        msg = cam_msgs[j]
        try:
            return decoder(msg.decode() if isinstance(msg, BagMessage) else msg, camera_topic)
        except LspeError as exc:
            raise LspeError(f"{buf.bag}: {exc}") from None

    first = list(dict.fromkeys(int(j) for j in cam_idx[keep]))
    decoded: dict[int, Any] = {}
    if pool is not None and first:
        # The first image alone, so the decoder settles its JPEG scale before the others run.
        decoded[first[0]] = decode(first[0])
        decoded.update({j: pool.submit(decode, j) for j in first[1:]})
    frames: dict[int, np.ndarray] = {}
    bad: set[int] = set()
    for i in np.flatnonzero(keep):
        img, used, err = None, None, None
        for j in _neighbours(cam_t, int(cam_idx[i]), int(grid[i]), tol):
            if j in bad:
                continue
            if j not in decoded:
                decoded[j] = decode(j)
            img = decoded[j]
            if isinstance(img, Future):
                img = decoded[j] = img.result()
            if img is None:
                bad.add(j)
                continue
            used, err = j, abs(int(cam_t[j]) - int(grid[i]))
            break
        if img is None:
            keep[i] = False
            continue
        frames[i] = img
        cam_idx[i], cam_err[i] = used, err
    return frames, len(bad)


def _neighbours(cam_t: np.ndarray, j: int, t: int, tol: int) -> Iterator[int]:
    """Camera indices within tolerance of ``t``, nearest first (the nearest is ``j``)."""
    cands = [k for k in range(max(0, j - 2), min(len(cam_t), j + 3)) if abs(int(cam_t[k]) - t) <= tol]
    yield from sorted(cands, key=lambda k: abs(int(cam_t[k]) - t))
