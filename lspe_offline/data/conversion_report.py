"""What a conversion made and lost: the report saved as ``meta/lspe_conversion.json`` beside the
resolved config, and the error of a conversion that made nothing."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lspe_offline.bags.reader import BagReader
from lspe_offline.checkpoint import write_json
from lspe_offline.config import save_config, to_dict
from lspe_offline.data.bag_inputs import BagPlan
from lspe_offline.data.convert_config import ConvertConfig
from lspe_offline.data.images import FIT_DESCRIPTIONS
from lspe_offline.errors import LspeError
from lspe_offline.outputs import OutputSpec

REPORT_FILE = "meta/lspe_conversion.json"
CONFIG_FILE = "meta/lspe_convert_config.yaml"
#: A dataset folder is convert's own when it carries the conversion report, and holds LeRobot's folders.
OUTPUT = OutputSpec("convert", marker=REPORT_FILE, known=("meta", "data", "videos", "images"), atomic=True)


@dataclass
class EpisodeSummary:
    """One converted episode, as the report lists it."""

    episode_index: int
    bag: str
    index_in_bag: int
    length: int
    task: str
    goal_source: str
    success: bool
    frames_dropped: int
    corrupt_images: int
    worst_align_error_ms: float
    marker: dict[str, Any] | None = None


@dataclass
class ConvertReport:
    """What a conversion produced and lost; saved as ``meta/lspe_conversion.json``."""

    out: str
    episodes: int = 0
    frames: int = 0
    frames_dropped: int = 0
    corrupt_images: int = 0
    episodes_skipped: int = 0
    truncated_at_goal: int = 0
    worst_align_error_ms: float = 0.0
    mean_align_error_ms: float = 0.0
    worst_odometry_error_ms: float = 0.0
    messages_read: int = 0
    messages_outside_episodes: int = 0
    bytes_total: int = 0
    bytes_unread: int = 0
    messages_salvaged: int = 0
    truncated_files: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    episode_lengths: list[int] = field(default_factory=list)
    episode_summaries: list[EpisodeSummary] = field(default_factory=list)
    sources: list[dict[str, Any]] = field(default_factory=list)
    images: dict[str, Any] = field(default_factory=dict)
    """Frame size, fit and the camera sizes seen, with what was done to them in words."""
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def format(self) -> str:
        return (f"{self.out}: {self.episodes} episodes, {self.frames} frames "
                f"({self.frames_dropped} dropped, {self.corrupt_images} corrupt images, "
                f"{self.episodes_skipped} episodes skipped); worst alignment error "
                f"{self.worst_align_error_ms:.1f} ms; {self.seconds:.1f} s")


def image_summary(cfg: ConvertConfig, camera_sizes: set[tuple[int, int]]) -> dict[str, Any]:
    """What the conversion did to the camera frames, for ``meta/lspe_conversion.json``."""
    sizes = sorted(camera_sizes)
    square = all(h == w for h, w in sizes)
    how = FIT_DESCRIPTIONS[cfg.image_fit].format(size=cfg.image_size)
    return {"size": cfg.image_size, "fit": cfg.image_fit,
            "camera_sizes": [[h, w] for h, w in sizes],
            "how": f"square frames resized to {cfg.image_size}x{cfg.image_size}" if square and sizes else how}


def no_episode_error(plans: Sequence[BagPlan], cfg: ConvertConfig, undecodable: int) -> LspeError:
    """The error of a conversion that aligned no episode long enough, with what may explain it."""
    cameras = ", ".join(sorted({plan.roles["camera"] for plan in plans}))
    why = f"; {undecodable} camera images on {cameras} would not decode" if undecodable else ""
    cut = "".join(BagReader(plan.path).cut_note() for plan in plans)
    return LspeError(f"{', '.join(str(plan.path) for plan in plans)}: no episode with at least "
                     f"{cfg.min_episode_frames} aligned frames{why}{cut}")


def save_report(root: Path, cfg: ConvertConfig, report: ConvertReport) -> None:
    """The resolved config and the conversion report, in the dataset's ``meta/``."""
    save_config(cfg, root / Path(CONFIG_FILE).parent, Path(CONFIG_FILE).name)
    write_json(root / REPORT_FILE, {"config": to_dict(cfg), **report.to_dict()})

