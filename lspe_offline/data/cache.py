"""A decoded, memory-mapped copy of a LeRobot dataset, built once, so training never decodes video.

Decoding through ``LeRobotDataset.__getitem__`` runs at a few hundred frames/s
(one seek + decode per frame); training needs tens of thousands. The cache
decodes each video file once, front to back, with PyAV (measured in
``bench/loader.py``: far faster than per-item decoding, because each frame is
decoded exactly once and in order), and writes:

- ``images.npy``: uint8 (N, H, W, 3), opened memory-mapped,
- small arrays kept in RAM: ``action`` (N, A), ``reward`` (N,), ``done`` (N,),
  ``success`` (N,), ``goal`` (N, 2), ``state`` (N, S), ``pose`` (N, 3),
  ``truth_pose`` (N, 3) (the ground truth of a simulated dataset; NaN without one), ``episode_index``, ``frame_index``, ``episode_from`` / ``episode_to`` (E,),
- ``meta.json``: fps, source, image key, which keys the dataset really had.

Foreign datasets (any LeRobot v3 dataset with an image feature, ``action`` and
a reward): the first image/video feature is used unless ``image_key`` says
otherwise; the reward is ``next.reward`` or ``reward``. Keys a dataset lacks
are filled so that a model can still consume them: ``goal`` and ``state`` with
zeros (no information), ``pose`` with NaN (unknown, only used for plots),
``done`` from the episode ends, ``success`` as reward > 0; ``meta["present"]``
says which were real.

The cache folder is named by a fingerprint of the dataset (``meta/info.json``,
the episode metadata files' bytes, and every data/video file's size and mtime),
so it is rebuilt when the data changes and reused otherwise.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lspe_offline.checkpoint import atomic_path, read_json, write_json
from lspe_offline.data import features as F
from lspe_offline.errors import LspeError
from lspe_offline.progress import ProgressBar

log = logging.getLogger(__name__)

CACHE_VERSION = 2
"""2: ``truth_pose`` (the ``truth.pose`` feature) joined the arrays."""
ARRAYS = ("action", "reward", "done", "success", "goal", "state", "pose", "truth_pose", "episode_index",
          "frame_index", "episode_from", "episode_to")


CACHE_ENV = "LSPE_CACHE_DIR"
#: The features' own root before there was one; still read, with a warning.
DEPRECATED_CACHE_ENV = "LSPE_CACHE"
_deprecation_said = False


def default_cache_dir() -> Path:
    """The one cache root: ``$LSPE_CACHE_DIR``, else ``~/.cache/lspe_offline``. Under it: ``decoded/``
    datasets, ``converted/`` bags and the policy's ``features/``."""
    global _deprecation_said
    env = os.environ.get(CACHE_ENV)
    if not env and os.environ.get(DEPRECATED_CACHE_ENV):
        env = os.environ[DEPRECATED_CACHE_ENV]
        if not _deprecation_said:
            _deprecation_said = True
            log.warning("$%s is deprecated: the cache root is $%s (%s is used this time)",
                        DEPRECATED_CACHE_ENV, CACHE_ENV, env)
    return Path(env) if env else Path.home() / ".cache" / "lspe_offline"


@dataclass
class CacheConfig:
    """Where a stage that reads recordings keeps what it derives from them."""

    cache_dir: Path | None = None
    """Cache folder of the data stage (bag conversions, decoded frames); default: $LSPE_CACHE_DIR, else
    ~/.cache/lspe_offline."""


def resolve_root(root_or_repo: str | Path) -> Path:
    """A local dataset root, or a repo id resolved by LeRobot (its local cache, or the Hub)."""
    path = Path(root_or_repo)
    if (path / "meta" / "info.json").is_file():
        return path
    if path.exists():
        raise LspeError(f"{path}: not a LeRobot dataset (no meta/info.json)")
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    try:
        return Path(LeRobotDatasetMetadata(str(root_or_repo)).root)
    except Exception as exc:  # noqa: BLE001 - hub/network errors come in many types
        raise LspeError(f"{root_or_repo}: not a local dataset and not loadable as a LeRobot "
                        f"repo id ({type(exc).__name__}: {str(exc)[:120]})") from None


def dataset_fingerprint(root: Path, extra: dict[str, Any] | None = None) -> str:
    """Hash of what defines a dataset's content; changes when any file of it does."""
    h = hashlib.sha256()
    h.update(json.dumps({"cache_version": CACHE_VERSION, **(extra or {})}, sort_keys=True).encode())
    h.update((root / "meta" / "info.json").read_bytes())
    for f in sorted((root / "meta" / "episodes").rglob("*.parquet")):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(f.read_bytes())
    for sub in ("data", "videos", "images"):
        for f in sorted((root / sub).rglob("*")):
            if f.is_file():
                st = f.stat()
                h.update(f"{f.relative_to(root).as_posix()}:{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()[:20]


@dataclass
class DecodedDataset:
    """Frames and per-frame arrays of a dataset, decoded; images memory-mapped.

    Build or reuse one with :meth:`open`. ``images[i]`` is frame ``i`` (global
    index), ``episode_from[e]:episode_to[e]`` the frames of episode ``e``.
    """

    root: Path
    images: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    done: np.ndarray
    success: np.ndarray
    goal: np.ndarray
    state: np.ndarray
    pose: np.ndarray
    truth_pose: np.ndarray
    """(N, 3) ground-truth pose (world frame) for measurement only; NaN rows without one."""
    episode_index: np.ndarray
    frame_index: np.ndarray
    episode_from: np.ndarray
    episode_to: np.ndarray
    fps: int
    meta: dict[str, Any] = field(default_factory=dict)
    episode_start: np.ndarray = field(init=False, repr=False)
    episode_last: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # Per-frame bounds of its own episode: windows clamp to these without a lookup.
        lengths = self.episode_to - self.episode_from
        self.episode_start = np.repeat(self.episode_from, lengths).astype(np.int64)
        self.episode_last = np.repeat(self.episode_to - 1, lengths).astype(np.int64)

    def __len__(self) -> int:
        return int(self.images.shape[0])

    @property
    def num_episodes(self) -> int:
        return int(len(self.episode_from))

    @property
    def image_shape(self) -> tuple[int, int, int]:
        return tuple(self.images.shape[1:])  # type: ignore[return-value]

    @property
    def fingerprint(self) -> str:
        """What this decoded copy holds: the dataset's files and the image key and size it was decoded
        with (:func:`dataset_fingerprint`, the end of the cache folder's name). The policy's feature
        cache is keyed by it, and train-policy checks relabel's rewards were made on the same one."""
        return self.root.name.rsplit("-", 1)[-1]

    @classmethod
    def open(cls, root_or_repo: str | Path, cache_dir: str | Path | None = None,
             image_key: str | None = None, image_size: int | None = None,
             progress: bool = True) -> DecodedDataset:
        """The decoded cache of a dataset: reused when its fingerprint matches, else built."""
        root = resolve_root(root_or_repo)
        cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        fp = dataset_fingerprint(root, {"image_key": image_key, "image_size": image_size})
        folder = cache_dir / "decoded" / f"{root.name}-{fp}"
        if (folder / "meta.json").is_file():
            check_cache_of(root, folder)
            log.info("decoded cache: reusing %s", folder)
        else:
            log.info("decoded cache: building %s from %s", folder, root)
            build_cache(root, folder, image_key=image_key, image_size=image_size, progress=progress)
        return cls.load(folder)

    @classmethod
    def load(cls, folder: str | Path) -> DecodedDataset:
        folder = Path(folder)
        meta = read_json(folder / "meta.json")
        arrays = {k: np.load(folder / f"{k}.npy") for k in ARRAYS}
        images = np.load(folder / "images.npy", mmap_mode="r")
        return cls(root=folder, images=images, fps=int(meta["fps"]), meta=meta, **arrays)


def measured_pose(dataset: Any) -> np.ndarray:
    """Where the robot truly was at each frame, where a dataset knows: its ground truth (a simulated
    bag's ``truth.pose``), else the recorded odometry. For measurement and drawing only (a pose probe,
    a bonus's visit counts, a replay over the floor plan, the privileged diagnostics): a drifting odometry
    that restarts at every run is not where the robot was, and no deployable policy reads either."""
    pose = np.asarray(dataset.pose)
    truth = getattr(dataset, "truth_pose", None)
    if truth is not None and len(truth) == len(pose) and np.isfinite(truth).all():
        return np.asarray(truth)
    return pose


def check_cache_of(root: Path, folder: Path) -> None:
    """Refuse a decoded cache whose frames and episodes are not the dataset's (a cache folder copied or
    left from another dataset under the same name): training on it would pair other frames with these
    rewards."""
    meta, info = read_json(folder / "meta.json"), read_json(root / "meta" / "info.json")
    have = (meta.get("frames"), meta.get("episodes"))
    want = (info.get("total_frames", have[0]), info.get("total_episodes", have[1]))
    if have != want:
        raise LspeError(f"{folder}: the decoded cache holds {have[0]} frames of {have[1]} episodes and "
                        f"{root} has {want[0]} of {want[1]}: not this dataset's cache; delete it or give "
                        "another --cache-dir")


def find_reward_key(names: Any) -> str | None:
    """The reward feature among ``names``: ``next.reward`` (LeRobot's convention), else ``reward``."""
    return F.REWARD if F.REWARD in names else "reward" if "reward" in names else None


def find_image_key(info: dict[str, Any], image_key: str | None, root: Path) -> str:
    """``image_key`` checked, or the first image / video feature that is not a depth map."""
    feats = info["features"]
    if image_key is not None:
        if image_key not in feats or feats[image_key]["dtype"] not in ("video", "image"):
            raise LspeError(f"{root}: no image feature {image_key!r}; features: {', '.join(feats)}")
        return image_key
    for name, spec in feats.items():
        if spec.get("dtype") in ("video", "image") and not spec.get("info", {}).get("is_depth_map"):
            return name
    raise LspeError(f"{root}: no image or video feature; features: {', '.join(feats)}")


def _read_table(root: Path) -> Any:
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((root / "data").rglob("*.parquet"))
    if not files:
        raise LspeError(f"{root}: no data/*.parquet files")
    table = pa.concat_tables([pq.read_table(f) for f in files])
    return table.sort_by("index")


def _column(table: Any, name: str, width: int | None = None) -> np.ndarray:
    """A column as float/bool numpy: lists become (N, width), scalars/length-1 lists (N,)."""
    col = table.column(name).combine_chunks()
    import pyarrow as pa

    if pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type):
        flat = col.flatten().to_numpy(zero_copy_only=False)
        arr = flat.reshape(len(col), -1)
        return arr[:, 0] if width == 1 else arr
    return col.to_numpy(zero_copy_only=False)


def build_cache(root: Path, folder: Path, image_key: str | None = None,
                image_size: int | None = None, progress: bool = True) -> Path:
    """Decode a dataset into ``folder`` (atomically: a crash leaves no half-built cache)."""
    info = read_json(root / "meta" / "info.json")
    key = find_image_key(info, image_key, root)
    spec = info["features"][key]
    h, w = int(spec["shape"][0]), int(spec["shape"][1])
    if image_size is not None:
        h = w = int(image_size)
    table = _read_table(root)
    names = set(table.column_names)
    n = table.num_rows
    if "action" not in names:
        raise LspeError(f"{root}: no 'action' feature; features: {', '.join(sorted(names))}")
    reward_key = find_reward_key(names)
    if reward_key is None:
        raise LspeError(f"{root}: no reward feature ('next.reward' or 'reward'); "
                        f"features: {', '.join(sorted(names))}")
    episodes = _episodes(root)
    ep_index = _column(table, "episode_index").astype(np.int64)
    frame_index = _column(table, "frame_index").astype(np.int64)
    index = _column(table, "index").astype(np.int64)
    if not np.array_equal(index, np.arange(n)):
        raise LspeError(f"{root}: frame indices are not 0..{n - 1} (a filtered or partial dataset)")
    ep_from = np.asarray(episodes["dataset_from_index"], dtype=np.int64)
    ep_to = np.asarray(episodes["dataset_to_index"], dtype=np.int64)

    present = {k: k in names for k in (F.GOAL, F.STATE, F.POSE, F.TRUTH, F.DONE, F.SUCCESS)}
    reward = _column(table, reward_key, 1).astype(np.float32)
    if F.DONE in names:
        done = _column(table, F.DONE, 1).astype(np.float32)
    else:
        done = np.zeros(n, np.float32)
        done[ep_to - 1] = 1.0
    arrays = {
        "action": _column(table, "action").astype(np.float32).reshape(n, -1),
        "reward": reward,
        "done": done,
        "success": (_column(table, F.SUCCESS, 1).astype(bool) if present[F.SUCCESS] else reward > 0),
        "goal": (_column(table, F.GOAL).astype(np.float32).reshape(n, -1) if present[F.GOAL]
                 else np.zeros((n, 2), np.float32)),
        "state": (_column(table, F.STATE).astype(np.float32).reshape(n, -1) if present[F.STATE]
                  else np.zeros((n, 2), np.float32)),
        "pose": (_column(table, F.POSE).astype(np.float32).reshape(n, -1) if present[F.POSE]
                 else np.full((n, 3), np.nan, np.float32)),
        "truth_pose": (_column(table, F.TRUTH).astype(np.float32).reshape(n, -1) if present[F.TRUTH]
                       else np.full((n, 3), np.nan, np.float32)),
        "episode_index": ep_index,
        "frame_index": frame_index,
        "episode_from": ep_from,
        "episode_to": ep_to,
    }
    with atomic_path(folder) as tmp:
        tmp.mkdir(parents=True)
        images = np.lib.format.open_memmap(tmp / "images.npy", mode="w+", dtype=np.uint8,
                                           shape=(n, h, w, 3))
        if spec["dtype"] == "video":
            filled = _decode_videos(root, key, episodes, info, images, progress)
        else:
            filled = _decode_images(root, key, table, images, progress)
        images.flush()
        del images
        if filled != n:
            raise LspeError(f"{root}: decoded {filled} of {n} frames of {key}")
        for k, v in arrays.items():
            np.save(tmp / f"{k}.npy", v)
        write_json(tmp / "meta.json", {
            "source": str(root), "fps": int(info["fps"]), "image_key": key,
            "reward_key": reward_key, "frames": n, "episodes": int(len(ep_from)),
            "present": present, "robot_type": info.get("robot_type"),
            "cache_version": CACHE_VERSION,
        })
    return folder


def _episodes(root: Path) -> dict[str, list[Any]]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((root / "meta" / "episodes").rglob("*.parquet"))
    if not files:
        raise LspeError(f"{root}: no meta/episodes/*.parquet")
    tables = [pq.read_table(f) for f in files]
    cols = [c for c in tables[0].column_names if not c.startswith("stats/")]
    table = pa.concat_tables([t.select(cols) for t in tables]).sort_by("episode_index")
    return table.to_pydict()


def _decode_videos(root: Path, key: str, episodes: dict[str, list[Any]], info: dict[str, Any],
                   images: np.ndarray, progress: bool) -> int:
    """Decode every video file of ``key`` front to back, each frame into its global slot."""
    import av
    import cv2

    fps = float(info["fps"])
    template = (info.get("video_path")
                or "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4")
    by_file: dict[tuple[int, int], list[int]] = {}
    for e in range(len(episodes["episode_index"])):
        k = (int(episodes[f"videos/{key}/chunk_index"][e]), int(episodes[f"videos/{key}/file_index"][e]))
        by_file.setdefault(k, []).append(e)
    h, w = images.shape[1:3]
    filled = 0
    bar = ProgressBar(total=len(images), unit="frame", desc="decode", disable=None if progress else True,
               leave=False)
    for (chunk, file), eps in sorted(by_file.items()):
        path = root / template.format(video_key=key, chunk_index=chunk, file_index=file)
        starts = np.array([episodes[f"videos/{key}/from_timestamp"][e] for e in eps], dtype=np.float64)
        order = np.argsort(starts)
        starts = starts[order]
        eps = [eps[i] for i in order]
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            for frame in container.decode(stream):
                t = float(frame.pts * stream.time_base)
                j = int(np.searchsorted(starts, t + 0.5 / fps, side="right")) - 1
                if j < 0:
                    continue
                e = eps[j]
                local = int(round((t - starts[j]) * fps))
                length = int(episodes["dataset_to_index"][e] - episodes["dataset_from_index"][e])
                if not 0 <= local < length:
                    continue
                img = frame.to_ndarray(format="rgb24")
                if img.shape[0] != h or img.shape[1] != w:
                    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
                images[int(episodes["dataset_from_index"][e]) + local] = img
                filled += 1
                bar.update(1)
    bar.close()
    return filled


def _decode_images(root: Path, key: str, table: Any, images: np.ndarray, progress: bool) -> int:
    """Image features stored in parquet (PNG/JPEG bytes, or a path relative to the root)."""
    import cv2

    h, w = images.shape[1:3]
    col = table.column(key).combine_chunks().to_pylist()
    for i, item in enumerate(ProgressBar(col, unit="frame", desc="decode", disable=None if progress else True,
                                  leave=False)):
        data = item.get("bytes") if isinstance(item, dict) else None
        if data is None and isinstance(item, dict) and item.get("path"):
            data = (root / item["path"]).read_bytes()
        if data is None:
            raise LspeError(f"{root}: frame {i} of {key} has no image bytes")
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise LspeError(f"{root}: frame {i} of {key} does not decode")
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        if img.shape[0] != h or img.shape[1] != w:
            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        images[i] = img
    return len(col)
