"""How bags become a LeRobot dataset: :class:`ConvertConfig`, the one config every part of a conversion reads.

Its own file, importing nothing of the conversion, so that the helpers of
:mod:`lspe_offline.data.convert` (the bags it reads, the episodes, the goals,
the frames, the writer, the report, the shards) import it without coming back
up to the module that runs them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from lspe_offline.data.images import IMAGE_FITS, ImageFit
from lspe_offline.errors import LspeError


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
