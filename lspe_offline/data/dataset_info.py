"""``info`` on a LeRobot dataset: what it holds, and what each stage of this tool can do with it.

Read through LeRobot's own ``LeRobotDatasetMetadata`` (no video is decoded):
robot type, fps, episodes, frames and their lengths, tasks, every feature with
its dtype and shape, the camera's codec and size, the reward total. Then what
the stages need, in their own words:

- ``pretrain`` / ``relabel`` need an image or video feature, ``action`` and a
  reward (``next.reward`` or ``reward``); without one, they fail with the same
  message the decoder gives;
- ``train-policy`` uses ``observation.pose`` for hindsight goals and an
  ``observation.state`` the size of ``action`` (a velocity) for the slip
  feature, and falls back (with a warning) without them, by the same rule
  (:func:`~lspe_offline.data.features.state_matches_action`), as this report says
  ahead of time;
- a dataset made by ``convert`` also carries ``meta/lspe_conversion.json``:
  its frames dropped, worst alignment error and truncated sources are shown.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lspe_offline.checkpoint import read_json
from lspe_offline.data import features as F
from lspe_offline.data.cache import find_image_key, find_reward_key
from lspe_offline.data.conversion_report import REPORT_FILE
from lspe_offline.errors import LspeError


@dataclass
class DatasetInfo:
    root: str
    repo_id: str
    codebase_version: str | None
    robot_type: str | None
    fps: int
    episodes: int
    frames: int
    episode_frames: tuple[int, float, int]
    """Shortest, mean and longest episode in frames."""
    tasks: list[str]
    features: dict[str, dict[str, Any]]
    """name -> {dtype, shape}, in the dataset's order."""
    camera: dict[str, Any] | None
    """The image feature the tool trains on: key, dtype, size, codec."""
    reward_key: str | None
    reward_total: float | None
    """Sum of the reward over every frame (from LeRobot's stats): the successes of a sparse reward."""
    usable: dict[str, str]
    """Stage -> "yes", or what it lacks / how it falls back."""
    conversion: dict[str, Any] | None = None
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def format(self) -> str:
        lo, mean, hi = self.episode_frames
        duration = self.frames / self.fps if self.fps else 0.0
        lines = [
            f"dataset:   {self.root} ({self.codebase_version or 'unknown version'})",
            f"robot:     {self.robot_type or 'unknown'}, {self.fps} fps",
            f"episodes:  {self.episodes}, {self.frames} frames ({duration:.1f} s); "
            f"episode length {lo}–{hi} frames, mean {mean:.1f}",
            f"tasks:     {len(self.tasks)}" + (f" ({'; '.join(self.tasks[:3])}"
                                               f"{'; …' if len(self.tasks) > 3 else ''})"
                                               if self.tasks else ""),
        ]
        if self.camera is not None:
            c = self.camera
            lines.append(f"camera:    {c['key']} {c['dtype']} {c['height']}x{c['width']}"
                         + (f" {c['codec']}" if c.get("codec") else ""))
        if self.reward_key is not None:
            total = "unknown" if self.reward_total is None else f"{self.reward_total:g}"
            lines.append(f"reward:    {self.reward_key}, total {total}")
        lines += ["", f"{'feature':<28} {'dtype':<10} shape"]
        for name, spec in self.features.items():
            lines.append(f"{name:<28} {spec['dtype']:<10} {tuple(spec['shape'])}")
        lines.append("")
        for stage, verdict in self.usable.items():
            lines.append(f"{stage + ':':<14} {verdict}")
        if self.conversion is not None:
            c = self.conversion
            lines.append(f"converted:     from {c['sources']} source(s); {c['frames_dropped']} frames "
                         f"dropped, {c['corrupt_images']} corrupt images, worst alignment error "
                         f"{c['worst_align_error_ms']:.1f} ms"
                         + (f"; truncated: {', '.join(c['truncated_files'])}" if c["truncated_files"]
                            else ""))
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def dataset_info(root: str | Path) -> DatasetInfo:
    """Summarise the LeRobot dataset at ``root`` (its ``meta/`` only)."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    root = Path(root)
    if not (root / "meta" / "info.json").is_file():
        raise LspeError(f"{root}: not a LeRobot dataset (no meta/info.json)")
    try:
        meta = LeRobotDatasetMetadata(f"local/{root.name}", root=root)
    except Exception as exc:  # noqa: BLE001 - LeRobot's own reading errors come in many types
        raise LspeError(f"{root}: LeRobot cannot read its metadata ({type(exc).__name__}: "
                        f"{str(exc)[:160]})") from None
    feats = {k: {"dtype": v["dtype"], "shape": list(v["shape"])} for k, v in meta.features.items()}
    lengths = np.asarray(meta.episodes["length"], dtype=np.int64) if meta.total_episodes else np.zeros(1)

    camera = None
    usable: dict[str, str] = {}
    missing = []
    try:
        key = find_image_key({"features": meta.features}, None, root)
        spec = meta.features[key]
        camera = {"key": key, "dtype": spec["dtype"], "height": int(spec["shape"][0]),
                  "width": int(spec["shape"][1]), "codec": (spec.get("info") or {}).get("video.codec")}
    except LspeError:
        missing.append("an image or video feature")
    if "action" not in feats:
        missing.append("'action'")
    reward_key = find_reward_key(feats)
    if reward_key is None:
        missing.append("a reward ('next.reward' or 'reward')")
    training = "yes" if not missing else f"no: needs {', '.join(missing)}"
    usable["pretrain"] = usable["relabel"] = training
    if missing:
        usable["train-policy"] = training
    else:
        falls = []
        if F.POSE not in feats:
            falls.append("no observation.pose: trains without hindsight goals")
        # Without observation.state the decoded cache holds a 2-value zero state.
        state_width = feats[F.STATE]["shape"][0] if F.STATE in feats else 2
        if not F.state_matches_action(state_width, feats["action"]["shape"][0]):
            falls.append("observation.state is not the size of action: uses the previous frame's "
                         "state, not the slip")
        usable["train-policy"] = "yes" if not falls else "yes, " + "; ".join(falls)
        if F.POSE in feats:  # the graph learner's places: the pose graph over that odometry
            usable["map"] = ("yes (truth.pose beside it: the map's ATE and RPE are measured)"
                             if F.TRUTH in feats else "yes")

    reward_total = None
    stats = (meta.stats or {}).get(reward_key) if reward_key else None
    if stats is not None and "mean" in stats and "count" in stats:
        reward_total = float(np.ravel(stats["mean"])[0] * np.ravel(stats["count"])[0])

    conversion = None
    warnings: list[str] = []
    report_path = root / REPORT_FILE
    if report_path.is_file():
        report = read_json(report_path)
        conversion = {"sources": len(report.get("sources", [])),
                      "frames_dropped": int(report.get("frames_dropped", 0)),
                      "corrupt_images": int(report.get("corrupt_images", 0)),
                      "worst_align_error_ms": float(report.get("worst_align_error_ms", 0.0)),
                      "truncated_files": list(report.get("truncated_files", [])),
                      "messages_salvaged": int(report.get("messages_salvaged", 0))}
        warnings += list(report.get("warnings", []))
    return DatasetInfo(
        root=str(root), repo_id=meta.repo_id, codebase_version=getattr(meta.info, "codebase_version", None),
        robot_type=meta.robot_type, fps=int(meta.fps), episodes=int(meta.total_episodes),
        frames=int(meta.total_frames),
        episode_frames=(int(lengths.min()), round(float(lengths.mean()), 2), int(lengths.max())),
        tasks=[str(t) for t in meta.tasks.index] if meta.tasks is not None else [],
        features=feats, camera=camera, reward_key=reward_key, reward_total=reward_total,
        usable=usable, conversion=conversion, warnings=warnings,
    )
