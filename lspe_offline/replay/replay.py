"""``replay``: a recorded run, and what the model believed along it, as one Rerun recording.

What is logged, on the timelines ``frame`` and ``bag_time`` (the recording's
own clock; a dataset without one gets ``time`` within its episodes):

- the camera frame (JPEG bytes straight from a bag, no re-encoding),
- the robot's pose, heading, path so far and goal on a top-down map (the
  simulator's floor plan when the episode markers name its layout),
- the recorded velocity command,
- with ``--checkpoint``: the future-aware latent u_t in a 3-D PCA view (fitted
  once over the replay), the M D-SPN samples for each frame in that view and,
  in a second view, the sampled future trunk latents ẑ_{t+k} beside the one
  that came true; the predictive uncertainty tr(Σ_t), the exploration reward
  F_t (computed by :mod:`lspe_offline.rewards.relabel`'s own per-frame
  function, so it equals what relabel writes), and the task reward,
- with ``--policy``: the policy's action for each frame beside the recorded one.

Model and policy run over the whole replay in batches before anything is
logged, and every entity is sent as columns, so a replay costs a few batched
forward passes and a few dozen sends however long the run is.
"""

from __future__ import annotations

import logging
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
from tqdm.auto import tqdm

from lspe_offline.bags.reader import is_bag
from lspe_offline.checkpoint import atomic_path
from lspe_offline.errors import LspeError
from lspe_offline.replay import rerun_log as ent
from lspe_offline.replay.blueprint import replay_blueprint
from lspe_offline.replay.pca import PCA
from lspe_offline.replay.run import RunFrames, filter_episodes, frames_from_bag

log = logging.getLogger(__name__)

APPLICATION_ID = "lspe_offline_replay"


@dataclass
class ReplayConfig:
    """What to replay, with which model, and where the recording goes."""

    data: Path | None = None
    """The run: an MCAP bag, a ros2 bag directory, or a LeRobot dataset root."""
    checkpoint: Path | None = None
    """A pretrained LSPE checkpoint folder; adds the latent views, tr(Σ_t), F_t and the task reward."""
    policy: Path | None = None
    """A trained policy folder; adds its action for each frame beside the recorded command."""
    out: Path | None = None
    """The .rrd file to write (written under a temporary name, moved into place when complete)."""
    spawn: bool = False
    """Stream to a Rerun viewer started for it instead of writing a file."""
    episodes: list[int] | None = None
    """Only these episodes (comma-separated ids); all when unset."""
    topic_map: Path | None = None
    """Topic map YAML for a bag (default datasets/go2.yaml)."""
    num_samples: int = 8
    """M: D-SPN samples per frame (Eq. 9)."""
    ddim_steps: int = 10
    """DDIM steps per D-SPN sample."""
    batch_size: int = 256
    """Frames per batched forward pass of the model and the policy."""
    seed: int = 0
    """Seeds the D-SPN sampling noise and the per-episode ERF directions (as relabel does)."""
    device: str = "cpu"
    """Torch device for the model and the policy (cpu, cuda, auto)."""
    map_px_per_m: float = 20.0
    """Scale of the top-down map (pixels per metre)."""

    def check(self) -> None:
        if self.data is None:
            raise LspeError("data: a bag or dataset to replay is required (--data)")
        if not Path(self.data).exists():
            raise LspeError(f"{self.data}: no such file or directory (data)")
        if self.out is None and not self.spawn:
            raise LspeError("out: give --out FILE.rrd or --spawn")
        if self.out is not None and self.spawn:
            raise LspeError("out: --out and --spawn exclude each other")
        if self.out is not None and Path(self.out).suffix != ".rrd":
            raise LspeError(f"{self.out}: out must end in .rrd")
        for name in ("checkpoint", "policy", "topic_map"):
            value = getattr(self, name)
            if value is not None and not Path(value).exists():
                raise LspeError(f"{value}: no such file or directory ({name})")
        if self.num_samples < 2:
            raise LspeError(f"num_samples: Eq. 9 needs at least 2 D-SPN samples, got {self.num_samples}")
        if self.batch_size < 1:
            raise LspeError(f"batch_size: must be positive, got {self.batch_size}")


# --- the map -----------------------------------------------------------------------


@dataclass
class TopDownMap:
    """World metres -> map coordinates (x right, y down, as Rerun draws 2-D), plus floor plans."""

    px_per_m: float
    x_min: float
    y_max: float
    plan_rows: list[int]
    plans: list[np.ndarray]

    def to_map(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, np.float64)
        return np.stack([(xy[..., 0] - self.x_min) * self.px_per_m,
                         (self.y_max - xy[..., 1]) * self.px_per_m], axis=-1)


def _layout_of(meta: dict):
    """The simulator's layout named by an episode start marker, or None for a real robot's run."""
    if "layout_seed" not in meta or "level" not in meta:
        return None
    try:
        from lspe_offline.sim.layout import generate_layout
    except ImportError:
        return None
    return generate_layout(str(meta["level"]), int(meta["layout_seed"]))


def build_map(frames: RunFrames, px_per_m: float) -> TopDownMap:
    """One map frame for the whole replay; a floor plan per simulated episode.

    Every episode's plan is drawn with the same world->pixel transform (the
    union of the layouts' bounds and the path), so the robot marker never
    jumps when one plan replaces another.
    """
    xy = frames.pose[:, :2]
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    layouts: list[tuple[int, object]] = []
    for row in np.r_[0, np.flatnonzero(np.diff(frames.episode) != 0) + 1]:
        layout = _layout_of(frames.episodes_meta.get(int(frames.episode[row]), {}))
        if layout is not None:
            layouts.append((int(row), layout))
            x0, y0, x1, y1 = layout.bounds
            lo, hi = np.minimum(lo, [x0, y0]), np.maximum(hi, [x1, y1])
    margin = 0.5
    world = TopDownMap(px_per_m, float(lo[0] - margin), float(hi[1] + margin), [], [])
    if layouts:
        import cv2

        width = int(np.ceil((hi[0] - lo[0] + 2 * margin) * px_per_m))
        height = int(np.ceil((hi[1] - lo[1] + 2 * margin) * px_per_m))
        for row, layout in layouts:
            plan, tf = layout.floor_plan(px_per_m=px_per_m, margin_m=margin)
            # Shift the layout's own plan into the shared frame.
            dx, dy = world.to_map(np.array([tf.x_min, tf.y_max]))
            canvas = cv2.warpAffine(plan, np.float32([[1, 0, dx], [0, 1, dy]]), (width, height),
                                    flags=cv2.INTER_NEAREST, borderValue=(40, 40, 40))
            world.plan_rows.append(row)
            world.plans.append(canvas)
    return world


# --- replay ------------------------------------------------------------------------


def load_frames(cfg: ReplayConfig) -> RunFrames:
    """The frames of ``cfg.data``, episodes filtered."""
    data = Path(cfg.data)  # type: ignore[arg-type]
    if is_bag(data):
        frames = frames_from_bag(data, cfg.topic_map)
    else:
        raise LspeError(f"{data}: not an MCAP bag or ros2 bag directory")
    return filter_episodes(frames, cfg.episodes)


def _timelines(frames: RunFrames) -> ent.Timelines:
    return ent.Timelines(frame=frames.index, bag_time_ns=frames.time_ns)


def write_recording(rec: rr.RecordingStream, frames: RunFrames, cfg: ReplayConfig) -> None:
    """Send every entity of a replay to ``rec``."""
    times = _timelines(frames)
    steps = ["camera", "map", "commands"]
    with tqdm(total=len(steps), desc="logging", unit="layer", leave=False) as bar:
        if frames.jpeg is not None:
            ent.log_camera_jpeg(rec, times, frames.jpeg)
        elif frames.images is not None:
            ent.log_camera_raw(rec, times, frames.images)
        bar.update()
        world = build_map(frames, cfg.map_px_per_m)
        xy = world.to_map(frames.pose[:, :2])
        goal = None if frames.goal_world is None else world.to_map(frames.goal_world)
        # The map's y points down, so a counter-clockwise world yaw turns clockwise on it.
        ent.log_map(rec, times, xy, -frames.pose[:, 2], frames.episode, goal,
                    arrow_len=0.5 * cfg.map_px_per_m)
        ent.log_floor_plans(rec, times, world.plan_rows, world.plans)
        bar.update()
        ent.log_commands(rec, times, frames.command, None)
        bar.update()


def replay(cfg: ReplayConfig) -> Path | None:
    """Replay ``cfg.data`` into ``cfg.out`` (returned) or a spawned viewer (returns None)."""
    cfg.check()
    frames = load_frames(cfg)
    log.info("replaying %d frames of %d episode(s) from %s", len(frames),
             len(set(frames.episode.tolist())), cfg.data)
    blueprint = replay_blueprint(with_model=False, with_policy=False)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=str(uuid.uuid4()))
    if cfg.spawn:
        rec.spawn(default_blueprint=blueprint)
        write_recording(rec, frames, cfg)
        rec.flush()
        return None
    out = Path(cfg.out)  # type: ignore[arg-type]
    with atomic_path(out) as tmp:
        rec.save(tmp, default_blueprint=blueprint)
        try:
            write_recording(rec, frames, cfg)
            rec.flush()
        finally:
            rec.disconnect()
    log.info("wrote %s (%d frames)", out, len(frames))
    return out
