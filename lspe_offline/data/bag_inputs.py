"""The bags a conversion reads: the user's paths expanded into bags, their fingerprints, their topics.

Everything here runs before anything is written, so a broken file or a missing topic fails fast.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

from lspe_offline.bags.reader import BagReader, bag_files, is_bag, read_summary
from lspe_offline.bags.topics import TopicMap
from lspe_offline.data import features as F
from lspe_offline.data.convert_config import ConvertConfig
from lspe_offline.errors import LspeError

log = logging.getLogger(__name__)


def expand_inputs(paths: Sequence[str | Path]) -> list[Path]:
    """Bags named by the user: ``.mcap`` files, ros2 bag directories, or folders holding them.

    A directory with ``metadata.yaml`` is one bag; any other directory is a
    folder of bags: each ``.mcap`` (or file-compressed ``.mcap.zstd``) file in
    it and each sub-directory that is a bag. Broken files raise here (empty,
    not MCAP) before anything is written.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    out: list[Path] = []
    for p in map(Path, paths):
        if not p.exists():
            raise LspeError(f"{p}: no such file or directory")
        if p.is_file() or (p / "metadata.yaml").is_file():
            bag_files(p)
            out.append(p)
            continue
        found = (sorted([*p.glob("*.mcap"), *p.glob("*.mcap.zstd")])
                 + sorted(d for d in p.iterdir() if d.is_dir() and is_bag(d)))
        for f in found:
            bag_files(f)
        if not found:
            raise LspeError(f"{p}: a folder with no .mcap files or ROS 2 bags in it")
        out.extend(found)
    if not out:
        raise LspeError("no bags given")
    return out


def file_fingerprint(path: Path, sample: int = 1 << 20) -> dict[str, Any]:
    """Size, mtime and a hash of the first and last MiB: cheap, and changes when the file does."""
    st = path.stat()
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        h.update(fh.read(sample))
        if st.st_size > sample:
            fh.seek(max(sample, st.st_size - sample))
            h.update(fh.read(sample))
    return {"name": path.name, "size": st.st_size, "mtime_ns": st.st_mtime_ns,
            "sha256_head_tail": h.hexdigest()}


def bag_fingerprint(path: Path) -> dict[str, Any]:
    return {"path": str(path), "files": [file_fingerprint(f) for f in bag_files(path)]}


class BagPlan(NamedTuple):
    """One input bag with its topics resolved: what a conversion (or one shard of it) reads."""

    path: Path
    roles: dict[str, str]
    split: str



def plan_bags(sources: Sequence[Path], topic_map: TopicMap, cfg: ConvertConfig) -> list[BagPlan]:
    """Resolve every bag's topics before writing anything: a missing topic fails fast."""
    plans = []
    for path in sources:
        reader = BagReader(path)
        topics = reader.topics()
        try:
            roles = topic_map.resolve(topics, str(path))
        except LspeError as exc:
            raise LspeError(f"{exc}{reader.cut_note()}") from None
        split = cfg.split
        if split == "auto":
            split = "marker" if "episode" in roles else "gap"
        plans.append(BagPlan(path, roles, split))
    with_truth = [plan for plan in plans if "truth" in plan.roles]
    if with_truth and len(with_truth) < len(plans):
        # One dataset has one set of features: ground truth for every bag's frames, or for none.
        log.warning("%d of %d bags have no ground-truth topic; the dataset is written without %s",
                    len(plans) - len(with_truth), len(plans), F.TRUTH)
        plans = [BagPlan(p.path, {r: t for r, t in p.roles.items() if r != "truth"}, p.split)
                 for p in plans]
    return plans


def plan_conversion(bags: Sequence[str | Path], cfg: ConvertConfig) -> tuple[list[BagPlan], str | None]:
    """The bags named, expanded and with their topics resolved, and the topic map's robot type: what a
    conversion reads, found before anything is written."""
    topic_map = TopicMap.load(cfg.topic_map)
    return plan_bags(expand_inputs(bags), topic_map, cfg), topic_map.robot_type


def message_total(reader: BagReader, topics: list[str]) -> int | None:
    """Message count of the topics from the files' summaries (None for a file without one)."""
    total = 0
    for f in reader.files:
        summary = read_summary(f)
        if summary is None or summary.statistics is None:
            return None
        ids = [c.id for c in summary.channels.values() if c.topic in topics]
        total += sum(summary.statistics.channel_message_counts.get(i, 0) for i in ids)
    return total
