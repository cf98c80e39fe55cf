"""The LeRobot v3 dataset a conversion writes: its features, its frames, and the settings its writer
runs under (the patches of :mod:`lspe_offline.data.lerobot_patches`, quiet encoders)."""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from lspe_offline.data import features as F
from lspe_offline.data.convert_config import ConvertConfig
from lspe_offline.data.episode_frames import EpisodeFrames
from lspe_offline.data.lerobot_patches import conversion_patches

#: LeRobot names the video codec it picked at INFO, several times a dataset.
CODEC_LOGGER = "lerobot.configs.video"


def dataset_features(image_size: int, truth: bool = False) -> dict[str, dict[str, Any]]:
    """LeRobot feature spec of a converted dataset (names and shapes from :mod:`features`); ``truth``
    adds the ground-truth pose of bags that carry one."""
    spec = {
        F.IMAGE: {"dtype": "video", "shape": (image_size, image_size, 3),
                  "names": ["height", "width", "channel"]},
        F.STATE: {"dtype": "float32", "shape": (2,), "names": F.STATE_NAMES},
        F.GOAL: {"dtype": "float32", "shape": (2,), "names": F.GOAL_NAMES},
        F.POSE: {"dtype": "float32", "shape": (3,), "names": F.POSE_NAMES},
        F.ACTION: {"dtype": "float32", "shape": (2,), "names": F.ACTION_NAMES},
        F.REWARD: {"dtype": "float32", "shape": (1,), "names": None},
        F.DONE: {"dtype": "bool", "shape": (1,), "names": None},
        F.SUCCESS: {"dtype": "bool", "shape": (1,), "names": None},
    }
    if truth:
        spec[F.TRUTH] = {"dtype": "float32", "shape": (3,), "names": F.POSE_NAMES}
    return spec


def write_episode(ds: Any, ep: EpisodeFrames, task: str) -> None:
    f32 = np.float32
    state, goal, pose, action = (ep.state.astype(f32), ep.goal_robot.astype(f32),
                                 ep.pose.astype(f32), ep.action.astype(f32))
    truth = None
    if F.TRUTH in ds.features:
        truth = ep.truth.astype(f32) if ep.truth is not None else np.full((len(ep), 3), np.nan, f32)
    for i in range(len(ep)):
        frame = {
            F.IMAGE: ep.images[i],
            F.STATE: state[i], F.GOAL: goal[i], F.POSE: pose[i], F.ACTION: action[i],
            F.REWARD: ep.reward[i : i + 1], F.DONE: ep.done[i : i + 1],
            F.SUCCESS: ep.success[i : i + 1], "task": task,
        }
        if truth is not None:
            frame[F.TRUTH] = truth[i]
        ds.add_frame(frame)
    ds.save_episode()


def create_dataset(root: Path, cfg: ConvertConfig, robot_type: str | None, truth: bool = False) -> Any:
    """A new, empty LeRobot dataset at ``root`` (which must not exist), encoding video as frames come;
    with ``truth``, a ground-truth pose feature too."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset.create(
        repo_id=cfg.repo_id, fps=cfg.fps, features=dataset_features(cfg.image_size, truth),
        root=root, robot_type=robot_type, use_videos=True,
        video_backend="pyav", streaming_encoding=True,
        # LeRobot drops a frame whose put waits 0.1 s on a full queue: on a busy machine
        # the encoder may lag, so the queue holds a whole episode (already in memory).
        encoder_queue_maxsize=1 << 20,
    )


@contextlib.contextmanager
def quiet_unless_verbose(*loggers: str) -> Iterator[None]:
    """The named loggers at WARNING, and libav's own printer too, unless ``lspe_offline`` logs at DEBUG
    (``lspe-offline --verbose``).

    LeRobot's encoder hands libav's messages back to FFmpeg's printer after each file
    (``av.logging.restore_default_callback``), which then prints ``[mp4 @ 0x…] Starting second
    pass …`` for every episode; its threshold is libav's own level.
    """
    if logging.getLogger("lspe_offline").isEnabledFor(logging.DEBUG):
        yield
        return
    import av

    named = [logging.getLogger(name) for name in loggers]
    levels = [logger.level for logger in named]
    for logger in named:
        logger.setLevel(logging.WARNING)
    av.logging.set_libav_level(av.logging.WARNING)
    try:
        yield
    finally:
        av.logging.set_libav_level(av.logging.INFO)  # FFmpeg's default
        for logger, level in zip(named, levels, strict=True):
            logger.setLevel(level)


@contextlib.contextmanager
def writer_settings() -> Iterator[None]:
    """What the LeRobot writer runs under: the conversion patches, SVT-AV1 and the datasets progress
    bars quiet, and the codec lines quiet unless verbose."""
    import datasets

    os.environ.setdefault("SVT_LOG", "1")
    was_enabled = datasets.is_progress_bar_enabled()
    datasets.disable_progress_bars()
    try:
        with conversion_patches(), quiet_unless_verbose(CODEC_LOGGER):
            yield
    finally:
        if was_enabled:
            datasets.enable_progress_bars()
