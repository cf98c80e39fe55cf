"""Bags to a new LeRobot dataset in this process: the path of the data, per bag.

1. :class:`~lspe_offline.bags.reader.BagReader` streams the messages of the
   topic map's roles in file order;
2. :func:`~lspe_offline.data.episodes.split_episodes` buffers one episode at a
   time (camera payloads still compressed);
3. :func:`~lspe_offline.data.episode_frames.align_episode` sorts each stream by
   stamp and puts it on the fps grid (:mod:`lspe_offline.data.align`): nearest
   image, interpolated odometry, held command, goal
   (:mod:`lspe_offline.data.goals`), sparse reward;
4. only the images the frames use are decoded and made square
   (:class:`~lspe_offline.data.image_decoder.ImageDecoder`,
   :func:`~lspe_offline.data.images.fit_image`: centre-cropped to a square,
   then resized with ``cv2.INTER_AREA``, unless ``image_fit`` says pad or
   stretch; JPEGs are decoded at a reduced DCT scale when the target is small,
   which is several times faster than a full decode and then the same area
   filter);
5. frames go to LeRobot through ``LeRobotDataset.create / add_frame /
   save_episode / finalize`` with streaming video encoding (frames go straight
   to the encoder thread instead of PNG files on disk), under the patches of
   :mod:`lspe_offline.data.lerobot_patches` (:mod:`lspe_offline.data.lerobot_writer`);
   a read-ahead thread (:mod:`lspe_offline.data.read_ahead`) aligns the next
   episode while LeRobot writes this one.

:func:`convert_plans` writes it all into a temporary sibling of ``out`` and
moves it into place at the end, so a failure leaves nothing half-written; the
shards of :mod:`lspe_offline.data.shards` each run :func:`write_dataset`.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import Executor, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from lspe_offline.bags.reader import BagReader
from lspe_offline.checkpoint import atomic_path
from lspe_offline.data import align
from lspe_offline.data.bag_inputs import BagPlan, bag_fingerprint, message_total
from lspe_offline.data.conversion_report import (
    ConvertReport,
    EpisodeSummary,
    image_summary,
    no_episode_error,
    save_report,
)
from lspe_offline.data.convert_config import ConvertConfig
from lspe_offline.data.episode_frames import EpisodeFrames, align_episode
from lspe_offline.data.episodes import EpisodeBuffer, SplitStats, split_episodes
from lspe_offline.data.image_decoder import ImageDecoder
from lspe_offline.data.lerobot_writer import create_dataset, write_episode, writer_settings
from lspe_offline.data.read_ahead import read_ahead
from lspe_offline.progress import ProgressBar

log = logging.getLogger(__name__)

NS = align.NS
#: A header stamp this far behind its topic's latest is a clock set back, not delivery order (which
#: reorders by milliseconds): the episode's stamps cannot be trusted, and it is skipped.
CLOCK_STEP_NS = NS // 2


def convert_plans(plans: Sequence[BagPlan], out: Path, cfg: ConvertConfig, robot_type: str | None,
                  ) -> ConvertReport:
    """Convert ``plans``' bags into one dataset at ``out``, swapped into place whole; returns the report."""
    started = time.perf_counter()
    with atomic_path(out) as tmp:
        report, decoder = write_dataset(plans, tmp, cfg, robot_type)
        if report.episodes == 0:
            raise no_episode_error(plans, cfg, decoder.undecodable)
        report.out = str(out)
        report.seconds = time.perf_counter() - started
        save_report(tmp, cfg, report)
    log.debug("%s", report.format())  # debug: the command line prints the report itself
    return report


def write_dataset(plans: Sequence[BagPlan], root: Path, cfg: ConvertConfig, robot_type: str | None,
                  ) -> tuple[ConvertReport, ImageDecoder]:
    """Convert ``plans``' bags, in order, into a new LeRobot dataset at ``root`` (which must not exist).

    Returns the report (``out`` and ``seconds`` left to the caller) and the
    image decoder, which counted the camera images that would not decode. A
    dataset of no episode is left for the caller to refuse.
    """
    report = ConvertReport(out=str(root), sources=[bag_fingerprint(plan.path) for plan in plans])
    decoder = ImageDecoder(cfg.image_size, cfg.fast_jpeg, cfg.image_fit)
    errors_ms: list[np.ndarray] = []
    pool = ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1)),
                              thread_name_prefix="lspe-jpeg")
    with pool, writer_settings():
        ds = create_dataset(root, cfg, robot_type, truth=any("truth" in plan.roles for plan in plans))
        try:
            for path, roles, split in plans:
                _convert_bag(ds, path, roles, split, cfg, decoder, report, errors_ms, pool)
        except BaseException:
            if ds.has_pending_frames():
                ds.clear_episode_buffer()
            raise
        finally:
            ds.finalize()
    if errors_ms:
        all_err = np.concatenate(errors_ms)
        report.mean_align_error_ms = float(all_err.mean())
    report.images = image_summary(cfg, decoder.camera_sizes)
    return report, decoder


def _duration(ns: int) -> str:
    seconds = ns / NS
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds:.1f} s"


def _count_written(report: ConvertReport, ep: EpisodeFrames, buf: EpisodeBuffer, path: Path,
                   task: str) -> None:
    """Add an episode just written to the dataset to the conversion's report."""
    summary = EpisodeSummary(
        episode_index=report.episodes, bag=str(path), index_in_bag=buf.index_in_bag,
        length=len(ep), task=task, goal_source=ep.goal_source,
        success=bool(ep.success.any()), frames_dropped=ep.frames_dropped,
        corrupt_images=ep.corrupt_images, worst_align_error_ms=float(ep.align_error_ns.max() / 1e6),
        marker={**(buf.marker_start or {}), **{f"end_{k}": v for k, v in
                                               (buf.marker_end or {}).items()}} or None,
    )
    report.episode_summaries.append(summary)
    report.episode_lengths.append(len(ep))
    report.episodes += 1
    report.frames += len(ep)
    report.frames_dropped += ep.frames_dropped
    report.corrupt_images += ep.corrupt_images
    report.truncated_at_goal += int(ep.truncated_at_goal)
    report.worst_align_error_ms = max(report.worst_align_error_ms, summary.worst_align_error_ms)
    report.worst_odometry_error_ms = max(report.worst_odometry_error_ms,
                                         float(ep.odom_error_ns.max() / 1e6))


def _convert_bag(ds: Any, path: Path, roles: dict[str, str], split: str, cfg: ConvertConfig,
                 decoder: ImageDecoder, report: ConvertReport, errors_ms: list[np.ndarray],
                 pool: Executor | None = None) -> None:
    reader = BagReader(path)
    topics = sorted(set(roles.values()))
    stats = SplitStats()
    warnings: list[str] = []
    nonfinite = 0
    undecodable = decoder.undecodable
    decoder.start_bag()
    sizes_before, decoder.camera_sizes = decoder.camera_sizes, set()  # this bag's sizes, merged below
    # Camera and odometry are read with their header alone decoded; the rest on demand.
    lazy = [roles[r] for r in ("camera", "odometry") if r in roles]
    bar = ProgressBar(reader.messages(topics, lazy=lazy), total=message_total(reader, topics), unit="msg",
               desc=f"convert {path.name}", disable=None if cfg.progress else True,
               mininterval=0.5, leave=False)
    try:
        def aligned() -> Iterator[tuple[EpisodeBuffer, EpisodeFrames | None]]:
            for buf in split_episodes(bar, roles, path, split, cfg.gap_s, cfg.duration_s, stats):
                clock_set_back = max(buf.stamp_backstep_ns.values(), default=0) > CLOCK_STEP_NS
                yield buf, None if clock_set_back else align_episode(buf, cfg, decoder, roles["camera"], pool)

        for buf, ep in read_ahead(aligned(), depth=2):
            back = {roles[r]: ns for r, ns in buf.stamp_backstep_ns.items() if ns > CLOCK_STEP_NS}
            if back:
                warnings.append(f"{path}: episode {buf.index_in_bag}: header stamps step back "
                                + ", ".join(f"{ns / NS:.2f} s on {t}" for t, ns in sorted(back.items()))
                                + " (a clock set back?); the episode is skipped")
            if ep is not None:
                nonfinite += ep.nonfinite_samples
                if ep.longest_silence_ns > cfg.gap_s * NS:
                    silence = _duration(ep.longest_silence_ns)
                    warnings.append(f"{path}: episode {buf.index_in_bag}: no camera image for {silence} "
                                    f"(a camera dropout, or a clock jump); its frames there are dropped")
            if ep is None or len(ep) < cfg.min_episode_frames:
                report.episodes_skipped += 1
                if ep is not None:
                    report.frames_dropped += ep.frames_dropped + len(ep)
                    report.corrupt_images += ep.corrupt_images
                continue
            task = str((buf.marker_start or {}).get("task") or cfg.task)
            write_episode(ds, ep, task)
            errors_ms.append(ep.align_error_ns / 1e6)
            _count_written(report, ep, buf, path, task)
    finally:
        bar.close()
        bag_sizes, decoder.camera_sizes = decoder.camera_sizes, sizes_before | decoder.camera_sizes
    heights, widths = [h for h, _ in bag_sizes], [w for _, w in bag_sizes]
    # Sizes of JPEGs decoded at a reduced DCT scale are known to within the scale (8 px).
    if bag_sizes and (max(heights) - min(heights) > 8 or max(widths) - min(widths) > 8):
        seen = ", ".join(f"{w}x{h}" for h, w in sorted(bag_sizes))
        warnings.append(f"{path}: camera frame size changes within the bag ({seen}); every frame was "
                        f"fitted to {cfg.image_size}x{cfg.image_size} by {cfg.image_fit}")
    if decoder.undecodable > undecodable:
        warnings.append(f"{path}: {decoder.undecodable - undecodable} camera images on {roles['camera']} "
                        f"would not decode; their frames took the next image in tolerance, or were dropped")
    if nonfinite:
        warnings.append(f"{path}: dropped {nonfinite} NaN or infinite samples of {roles['odometry']} and "
                        f"{roles['command']} (and the frames with no finite sample near them)")
    if stats.empty_episodes:
        report.episodes_skipped += stats.empty_episodes
        warnings.append(f"{path}: {stats.empty_episodes} episode(s) with no messages between their "
                        f"markers skipped")
    warnings.extend(reader.report.corrupt_chunks)
    for warning in warnings:
        log.warning("%s", warning)
    report.warnings.extend(warnings)
    report.messages_read += reader.report.messages
    report.messages_outside_episodes += stats.outside_episodes
    report.bytes_total += reader.report.bytes_total
    report.bytes_unread += reader.report.bytes_unread
    report.messages_salvaged += reader.report.messages_salvaged
    if reader.report.truncated:
        lost = reader.report.bytes_unread
        pct = 100.0 * lost / max(1, reader.report.bytes_total)
        msg = (f"{path}: truncated; converted what its complete chunks hold and "
               f"{reader.report.messages_salvaged} messages recovered from the cut chunk; "
               f"{lost} bytes ({pct:.1f}%) from the cut on could not be read whole")
        log.warning("%s", msg)
        report.warnings.append(msg)
        report.truncated_files.extend(str(p) for p in reader.report.truncated)
    if report.corrupt_images:
        log.debug("%s: %d corrupt images skipped so far", path, report.corrupt_images)
    if stats.unmatched_markers:
        report.warnings.append(f"{path}: {stats.unmatched_markers} episode start/end marker(s) unmatched")
