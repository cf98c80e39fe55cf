"""``info``: what a bag holds, per topic, and the episodes it can see."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from lspe_offline.bags.reader import BagReader
from lspe_offline.bags.topics import EPISODE


@dataclass
class InfoConfig:
    """What ``lspe-offline info`` looks for."""

    gap: float = 2.0
    """Seconds of silence that split a bag's episodes."""


@dataclass
class TopicStats:
    topic: str
    msgtype: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    largest_gap_ns: int = 0
    out_of_order: int = 0
    _prev_ns: int | None = None

    def add(self, t_ns: int) -> None:
        self.count += 1
        self.first_ns = t_ns if self.first_ns is None else min(self.first_ns, t_ns)
        self.last_ns = t_ns if self.last_ns is None else max(self.last_ns, t_ns)
        if self._prev_ns is not None:
            gap = t_ns - self._prev_ns
            if gap < 0:
                self.out_of_order += 1
            self.largest_gap_ns = max(self.largest_gap_ns, gap)
        self._prev_ns = t_ns

    @property
    def rate_hz(self) -> float:
        if self.count < 2 or self.first_ns is None or self.last_ns is None:
            return 0.0
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span if span > 0 else 0.0


@dataclass
class BagInfo:
    path: Path
    files: list[Path]
    size_bytes: int
    topics: dict[str, TopicStats]
    start_ns: int | None
    end_ns: int | None
    episodes_marked: int
    episodes_by_gap: int
    gap_threshold_s: float
    warnings: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def to_dict(self) -> dict:
        return {
            "path": str(self.path),
            "files": [str(f) for f in self.files],
            "size_bytes": self.size_bytes,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": round(self.duration_s, 3),
            "episodes_marked": self.episodes_marked,
            "episodes_by_gap": self.episodes_by_gap,
            "gap_threshold_s": self.gap_threshold_s,
            "topics": {
                t: {
                    "type": s.msgtype,
                    "count": s.count,
                    "rate_hz": round(s.rate_hz, 3),
                    "largest_gap_s": round(s.largest_gap_ns / 1e9, 4),
                    "out_of_order": s.out_of_order,
                }
                for t, s in sorted(self.topics.items())
            },
            "warnings": self.warnings,
        }

    def format(self) -> str:
        lines = [
            f"bag:       {self.path}",
            f"files:     {len(self.files)} ({self.size_bytes / 1e6:.1f} MB)",
            f"duration:  {self.duration_s:.1f} s",
            f"episodes:  {self.episodes_marked} marked on {EPISODE}, "
            f"{self.episodes_by_gap} by time gaps > {self.gap_threshold_s:g} s",
            "",
            f"{'topic':<34} {'type':<34} {'count':>7} {'rate Hz':>8} {'max gap s':>10}",
        ]
        for t, s in sorted(self.topics.items()):
            lines.append(f"{t:<34} {s.msgtype:<34} {s.count:>7} {s.rate_hz:>8.2f} "
                         f"{s.largest_gap_ns / 1e9:>10.3f}")
        for w in self.warnings:
            lines.append(f"warning: {w}")
        return "\n".join(lines)


def bag_info(path: str | Path, gap_threshold_s: float = 2.0) -> BagInfo:
    """Scan a bag once (messages are not decoded, except episode markers)."""
    reader = BagReader(path)
    stats: dict[str, TopicStats] = {}
    markers = 0
    all_prev: int | None = None
    gap_episodes = 0
    start = end = None
    gap_ns = int(gap_threshold_s * 1e9)
    for msg in reader.messages(decode=False):
        s = stats.get(msg.topic)
        if s is None:
            s = stats[msg.topic] = TopicStats(msg.topic, msg.msgtype)
        s.add(msg.log_time_ns)
        t = msg.log_time_ns
        start = t if start is None else min(start, t)
        end = t if end is None else max(end, t)
        if all_prev is None or t - all_prev > gap_ns:
            gap_episodes += 1
        all_prev = t if all_prev is None else max(all_prev, t)
        if msg.topic == EPISODE and b"start" in msg.data:
            markers += 1
    warnings = list(reader.report.problems)
    for s in stats.values():
        if s.out_of_order:
            warnings.append(f"{s.topic}: {s.out_of_order} message(s) logged out of time order")
    return BagInfo(
        path=Path(path),
        files=reader.files,
        size_bytes=sum(f.stat().st_size for f in reader.files),
        topics=stats,
        start_ns=start,
        end_ns=end,
        episodes_marked=markers,
        episodes_by_gap=gap_episodes,
        gap_threshold_s=gap_threshold_s,
        warnings=warnings,
    )
