"""How far a map is from the truth, with ``evo`` (the field's standard for trajectory error).

ATE: every mapped frame's position error after one SE(3) Umeyama alignment of
the whole map to the truth (rotation and translation, no scale; the map's frame
is arbitrary). RPE: the error of the motion over 10 frames (1 s at 10 Hz),
within each run (runs are not consecutive in time), pooled over runs; it needs
no alignment. Both on the translation part, as RMSE and median.
"""

from __future__ import annotations

import contextlib
import io
import logging

import numpy as np


def _trajectory(pose: np.ndarray):
    from evo.core.trajectory import PoseTrajectory3D

    xyz = np.stack([pose[:, 0], pose[:, 1], np.zeros(len(pose))], 1)
    half = pose[:, 2] / 2
    quat = np.stack([np.cos(half), np.zeros(len(pose)), np.zeros(len(pose)), np.sin(half)], 1)
    return PoseTrajectory3D(positions_xyz=xyz, orientations_quat_wxyz=quat,
                            timestamps=np.arange(len(pose), dtype=np.float64))


@contextlib.contextmanager
def _quiet():
    """evo logs and prints as it goes; a library stays silent."""
    logger = logging.getLogger("evo")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        logger.setLevel(level)


def aligned(pose: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """[n, 3] ``pose`` moved onto ``truth`` by evo's Umeyama alignment (SE(3), no scale)."""
    with _quiet():
        est = _trajectory(pose)
        est.align(_trajectory(truth), correct_scale=False)
    xyz, quat = est.positions_xyz, est.orientations_quat_wxyz
    yaw = 2 * np.arctan2(quat[:, 3], quat[:, 0])
    return np.stack([xyz[:, 0], xyz[:, 1], (yaw + np.pi) % (2 * np.pi) - np.pi], 1)


def trajectory_error(pose: np.ndarray, truth: np.ndarray, episode_index: np.ndarray,
                     frame_index: np.ndarray, in_map: np.ndarray) -> dict:
    """{"ate_rmse_m", "ate_median_m", "rpe_rmse_m", "rpe_median_m"} of the frames in the map (evo)."""
    from evo.core import metrics

    order = np.lexsort((frame_index, episode_index))
    order = order[np.asarray(in_map)[order]]
    if len(order) < 3:
        return {}
    est, ref = np.asarray(pose, dtype=np.float64)[order], np.asarray(truth, dtype=np.float64)[order]
    episodes = np.asarray(episode_index)[order]
    with _quiet():
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((_trajectory(ref), _trajectory(aligned(est, ref))))
        rpe_errors = []
        for e in np.unique(episodes):
            run = episodes == e
            if run.sum() <= 10:
                continue
            rpe = metrics.RPE(metrics.PoseRelation.translation_part, delta=10, delta_unit=metrics.Unit.frames)
            rpe.process_data((_trajectory(ref[run]), _trajectory(est[run])))
            rpe_errors.append(rpe.error)
    out = {"ate_rmse_m": float(np.sqrt(np.mean(ape.error ** 2))), "ate_median_m": float(np.median(ape.error))}
    if rpe_errors:
        rpe_all = np.concatenate(rpe_errors)
        out.update(rpe_rmse_m=float(np.sqrt(np.mean(rpe_all ** 2))), rpe_median_m=float(np.median(rpe_all)))
    return {k: round(v, 4) for k, v in out.items()}
