"""ROS 2 bags to LeRobot v3 datasets: ``lspe-offline convert BAG... --out DIR``.

:func:`convert` claims ``out``, finds the bags and resolves their topics
before anything is written (:mod:`lspe_offline.data.bag_inputs`), then
converts them in this process (:mod:`lspe_offline.data.bags_to_dataset`,
where the path of the data is told) into a temporary sibling of ``out``
moved into place at the end, so a failure leaves nothing half-written. The
resolved config (:mod:`lspe_offline.data.convert_config`) and a conversion
report (frames, drops, worst alignment error, per-episode lengths, source
fingerprints; :mod:`lspe_offline.data.conversion_report`) are saved in
``meta/`` beside LeRobot's own metadata.

Many bags at once: ``--workers N`` (or a cluster ``--executor``) cuts the bags
into contiguous shards that this same path converts side by side, each into a
dataset of its own, merged in order at the end (:mod:`lspe_offline.data.shards`).

No module of the data stage imports this one: the command line and the
pipeline do.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

from lspe_offline.data.bag_inputs import (
    BagPlan,
    bag_fingerprint,
    expand_inputs,
    file_fingerprint,
    plan_bags,
    plan_conversion,
)
from lspe_offline.data.bags_to_dataset import convert_plans, write_dataset
from lspe_offline.data.conversion_report import (
    CONFIG_FILE,
    OUTPUT,
    REPORT_FILE,
    ConvertReport,
    EpisodeSummary,
    image_summary,
    no_episode_error,
    save_report,
)
from lspe_offline.data.convert_config import ConvertConfig, check_config
from lspe_offline.data.episode_frames import EpisodeFrames, align_episode
from lspe_offline.data.image_decoder import ImageDecoder
from lspe_offline.data.lerobot_writer import dataset_features
from lspe_offline.errors import LspeError
from lspe_offline.outputs import prepare_output, refuse_output_in_inputs

__all__ = [
    "CONFIG_FILE", "OUTPUT", "REPORT_FILE", "BagPlan", "ConvertConfig", "ConvertReport", "EpisodeFrames",
    "EpisodeSummary", "ImageDecoder", "align_episode", "bag_fingerprint", "check_config", "convert",
    "dataset_features", "expand_inputs", "file_fingerprint", "image_summary", "no_episode_error",
    "plan_bags", "save_report", "write_dataset",
]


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
    plans, robot_type = plan_conversion(bags, cfg)
    if cfg.workers > 1 or cfg.executor != "local":
        from lspe_offline.data.shards import convert_in_shards

        return convert_in_shards(plans, out, cfg, robot_type)
    return convert_plans(plans, out, cfg, robot_type)  # prepare_output allowed it
