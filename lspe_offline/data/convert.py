"""ROS 2 bags to LeRobot v3 datasets: ``lspe-offline convert BAG... --out DIR``.

The path of the data, per bag:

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

The bags are found and their topics resolved first (:mod:`lspe_offline.data.bag_inputs`).

Everything is written into a temporary sibling of ``out`` and moved into place
at the end, so a failure leaves nothing half-written. The resolved config and a
conversion report (frames, drops, worst alignment error, per-episode lengths,
source fingerprints; :mod:`lspe_offline.data.conversion_report`) are saved in
``meta/`` beside LeRobot's own metadata.

Many bags at once: ``--workers N`` (or a cluster ``--executor``) cuts the bags
into contiguous shards that this same path converts side by side, each into a
dataset of its own, merged in order at the end (:mod:`lspe_offline.data.shards`).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lspe_offline.bags.reader import BagReader
from lspe_offline.bags.topics import TopicMap
from lspe_offline.checkpoint import atomic_path
from lspe_offline.data import align
from lspe_offline.data.bag_inputs import (
    BagPlan,
    bag_fingerprint,
    expand_inputs,
    file_fingerprint,
    message_total,
    plan_bags,
)
from lspe_offline.data.conversion_report import (
    CONFIG_FILE,
    REPORT_FILE,
    ConvertReport,
    EpisodeSummary,
    image_summary,
    no_episode_error,
    save_report,
)
from lspe_offline.data.episode_frames import EpisodeFrames, align_episode
from lspe_offline.data.episodes import EpisodeBuffer, SplitStats, split_episodes
from lspe_offline.data.image_decoder import ImageDecoder
from lspe_offline.data.images import IMAGE_FITS, ImageFit
from lspe_offline.data.lerobot_writer import create_dataset, dataset_features, write_episode, writer_settings
from lspe_offline.data.read_ahead import read_ahead
from lspe_offline.errors import LspeError
from lspe_offline.outputs import OutputSpec, prepare_output, refuse_output_in_inputs
from lspe_offline.progress import ProgressBar

__all__ = [
    "CONFIG_FILE", "OUTPUT", "REPORT_FILE", "BagPlan", "ConvertConfig", "ConvertReport", "EpisodeFrames",
    "EpisodeSummary", "ImageDecoder", "align_episode", "bag_fingerprint", "check_config", "convert",
    "dataset_features", "expand_inputs", "file_fingerprint", "image_summary", "no_episode_error",
    "plan_bags", "save_report", "write_dataset",
]

log = logging.getLogger(__name__)

#: A dataset folder is convert's own when it carries the conversion report, and holds LeRobot's folders.
OUTPUT = OutputSpec("convert", marker=REPORT_FILE, known=("meta", "data", "videos", "images"), atomic=True)
NS = align.NS
#: A header stamp this far behind its topic's latest is a clock set back, not delivery order (which
#: reorders by milliseconds): the episode's stamps cannot be trusted, and it is skipped.
CLOCK_STEP_NS = NS // 2


@dataclass
class ConvertConfig:
    """How bags become a LeRobot dataset."""

    out: Path | None = None
    """Output dataset folder (must not exist, or be empty, unless --overwrite)."""
    repo_id: str = "local/go2_lspe"
    """LeRobot repo id written into the dataset's metadata."""
    fps: int = 10
    """Frame rate of the aligned dataset."""
    image_size: int = 64
    """Frames become image_size x image_size, the aspect ratio kept as --image-fit says (cv2.INTER_AREA)."""
    image_fit: ImageFit = "crop"
    """How a non-square camera frame becomes square: crop (centre square, then resize), pad (resize the
    long side, black borders) or stretch (resize as is, squashing the long side)."""
    topic_map: Path | None = None
    """Topic map YAML (default datasets/go2.yaml)."""
    split: Literal["auto", "marker", "gap", "duration", "bag"] = "auto"
    """Episode split: marker topic, time gap, fixed duration, one per bag; auto = marker if present
    else gap."""
    gap_s: float = 2.0
    """Silence (s) that starts a new episode in split 'gap'."""
    duration_s: float = 30.0
    """Episode length (s) in split 'duration'."""
    goal_source: Literal["auto", "fixed", "topic", "marker", "hindsight"] = "auto"
    """Where goals come from; auto = --goal, else goal topic, else marker JSON, else hindsight."""
    goal: tuple[float, ...] | None = None
    """A fixed goal X,Y in the odometry frame (metres)."""
    success_radius: float = 0.5
    """Reward 1 and episode end at the first frame within this distance (m) of the goal."""
    max_align_error_s: float = 0.075
    """Frames with no camera image or odometry sample this close in time are dropped (0.075 s
    lets a 15 Hz camera miss one frame without losing a 10 fps frame)."""
    min_episode_frames: int = 2
    """Episodes with fewer aligned frames are skipped (and counted)."""
    task: str = "navigate to the goal"
    """Task string for episodes whose marker carries none."""
    fast_jpeg: bool = True
    """Decode JPEGs at a reduced DCT scale when the target size allows it."""
    overwrite: bool = False
    """Replace an existing output folder that convert wrote (any other folder is refused)."""
    progress: bool = True
    """Show a tqdm progress bar."""
    workers: int = 1
    """Processes converting shards of the bags at once; 1 converts in this process. More cut the bags
    into as many contiguous shards (at most one per bag) that datatrove converts side by side and
    LeRobot's aggregate_datasets merges (lspe_offline.data.shards): the same dataset as one process.
    With slurm or ray: the number of shard jobs, 1 meaning one per bag."""
    executor: Literal["local", "slurm", "ray"] = "local"
    """Who runs the shard jobs: local (this machine, --workers processes), slurm (sbatch from a login
    node: the shards as an array job, the merge as a job after them) or ray (a running Ray cluster)."""
    staging: Path | None = None
    """Folder of the shard datasets and datatrove's logs and completions (default: .NAME.staging beside
    --out; on a cluster, a shared filesystem). Kept after a failure: a rerun converts only the shards
    that did not finish."""
    keep_staging: bool = False
    """Keep the shard datasets in the staging folder after a successful merge."""
    slurm_partition: str = ""
    """Slurm partition of the shard and merge jobs (executor slurm)."""
    slurm_time: str = "04:00:00"
    """Slurm time limit of one shard job (executor slurm)."""


def check_config(cfg: ConvertConfig) -> None:
    """Raise :class:`LspeError` naming the first field that cannot work."""
    if cfg.fps <= 0 or cfg.image_size <= 0:
        raise LspeError(f"fps and image_size must be positive (got {cfg.fps}, {cfg.image_size})")
    if cfg.image_fit not in IMAGE_FITS:
        raise LspeError(f"config field 'image_fit': one of {', '.join(IMAGE_FITS)}, got {cfg.image_fit!r}")
    if cfg.workers < 1:
        raise LspeError(f"workers must be >= 1 (got {cfg.workers})")


def convert(bags: Sequence[str | Path] | str | Path, out: str | Path | None = None,
            cfg: ConvertConfig | None = None) -> ConvertReport:
    """Convert bags into one LeRobot v3 dataset at ``out``; returns what was made and lost.

    With ``cfg.workers`` > 1 or a cluster ``cfg.executor``, shards of the bags
    are converted by datatrove and merged (:mod:`lspe_offline.data.shards`).
    """
    cfg = cfg or ConvertConfig()
    out = Path(out if out is not None else (cfg.out or ""))
    if not str(out) or out == Path("."):
        raise LspeError("convert needs an output folder (--out DIR)")
    cfg = dataclasses.replace(cfg, out=out)
    bags = [bags] if isinstance(bags, (str, Path)) else list(bags)
    refuse_output_in_inputs(out, {"bags": bags})  # the CLI checked; a library call gets the same rule
    prepare_output(out, OUTPUT, overwrite=cfg.overwrite)
    check_config(cfg)
    sources = expand_inputs(bags)
    topic_map = TopicMap.load(cfg.topic_map)
    plans = plan_bags(sources, topic_map, cfg)
    if cfg.workers > 1 or cfg.executor != "local":
        from lspe_offline.data.shards import convert_in_shards

        return convert_in_shards(plans, out, cfg, topic_map.robot_type)

    started = time.perf_counter()
    with atomic_path(out) as tmp:  # prepare_output allowed it
        report, decoder = write_dataset(plans, tmp, cfg, topic_map.robot_type)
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
        ds = create_dataset(root, cfg, robot_type)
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
