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

from lspe_offline.bags.reader import is_bag
from lspe_offline.checkpoint import atomic_path
from lspe_offline.config import DeviceConfig, resolve_device
from lspe_offline.data.cache import CacheConfig
from lspe_offline.errors import LspeError
from lspe_offline.model.lspe import SamplingConfig
from lspe_offline.progress import ProgressBar
from lspe_offline.replay import rerun_log as ent
from lspe_offline.replay.blueprint import replay_blueprint
from lspe_offline.replay.foresight import Foresight, compute_foresight, policy_actions
from lspe_offline.replay.pca import PCA
from lspe_offline.replay.run import (
    RunFrames,
    filter_episodes,
    frame_times_ns,
    frames_from_dataset,
    lerobot_root,
    read_bag,
)

log = logging.getLogger(__name__)

APPLICATION_ID = "lspe_offline_replay"


@dataclass
class ReplayConfig(DeviceConfig, CacheConfig, SamplingConfig):
    """What to replay, with which model, and where the recording goes."""

    data: Path | None = None
    """The run: an MCAP bag, a ros2 bag directory, or a LeRobot dataset root."""
    checkpoint: Path | None = None
    """A pretrained LSPE checkpoint folder; adds the latent views, tr(Σ_t), F_t and the task reward."""
    policy: Path | None = None
    """A trained policy folder; adds its action for each frame beside the recorded command."""
    out: Path | None = None
    """The .rrd file to write (written under a temporary name, moved into place when complete; another
    suffix is refused, :mod:`lspe_offline.outputs`)."""
    spawn: bool = False
    """Stream to a Rerun viewer started for it instead of writing a file."""
    episodes: list[int] | None = None
    """Only these episodes (comma-separated ids); all when unset."""
    topic_map: Path | None = None
    """Topic map YAML for a bag (default datasets/go2.yaml)."""
    batch_size: int = 256
    """Frames per batched forward pass of the model and the policy."""
    seed: int = 0
    """Seeds the D-SPN sampling noise and the per-episode ERF directions (as relabel does)."""
    device: str = "cpu"
    map_px_per_m: float = 20.0
    """Scale of the top-down map (pixels per metre)."""

    def check(self, dataset_given: bool = False) -> None:
        """Raise naming the field that cannot work (before anything is read or written)."""
        if self.data is None:
            raise LspeError("data: a bag or dataset to replay is required (--data)")
        if not dataset_given and not Path(self.data).exists():
            raise LspeError(f"{self.data}: no such file or directory (data)")
        if self.out is None and not self.spawn:
            raise LspeError("out: give --out FILE.rrd or --spawn")
        if self.out is not None and self.spawn:
            raise LspeError("out: --out and --spawn exclude each other")
        for name in ("checkpoint", "policy", "topic_map"):
            value = getattr(self, name)
            if value is not None and not Path(value).exists():
                raise LspeError(f"{value}: no such file or directory ({name})")
        if self.num_samples < 2:
            raise LspeError(f"num_samples: Eq. 9 needs at least 2 D-SPN samples, got {self.num_samples}")
        if self.batch_size < 1:
            raise LspeError(f"batch_size: must be positive, got {self.batch_size}")


def warn_other_encoder(checkpoint: Path, policy: Path) -> None:
    """One line when the latents shown (``--checkpoint``) are not those the policy acts on (its own
    ``encoder/``): a comparison can mean it, a replay of one model usually does not."""
    from lspe_offline.checkpoint import weights_digest
    from lspe_offline.model.lspe import resolve_checkpoint
    from lspe_offline.policy.inference import ENCODER_DIR, policy_folder

    own = weights_digest(policy_folder(policy) / ENCODER_DIR)
    if own is not None and own != weights_digest(resolve_checkpoint(checkpoint)):
        log.warning("%s: its encoder is not %s: the latent views and F_t shown come from another "
                    "representation than the one its actions do", policy, checkpoint)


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


@dataclass
class ReplayView:
    """What one replay shows: the frames, and the dataset rows the model and policy scored.

    ``pos[i]`` is the frame (row of ``frames``) that dataset row ``rows[i]`` is
    shown at: itself for a dataset, the camera message nearest its time for a bag.
    """

    frames: RunFrames
    rows: np.ndarray | None = None
    pos: np.ndarray | None = None
    task_reward: np.ndarray | None = None
    foresight: Foresight | None = None
    policy_action: np.ndarray | None = None
    policy_plan: dict[str, np.ndarray] | None = None
    """The graph learner's localisation and waypoint per dataset row (world x, y), or None."""

    def model_times(self) -> ent.Timelines:
        f, p = self.frames, self.pos
        return ent.Timelines(frame=f.index[p],
                             bag_time_ns=None if f.time_ns is None else f.time_ns[p],
                             episode_time_s=None if f.episode_time_s is None else f.episode_time_s[p])


def dataset_markers(dataset, data: Path) -> dict[int, dict]:
    """Episode -> start marker, from the conversion report a converted dataset carries."""
    from lspe_offline.checkpoint import read_json

    root = lerobot_root(dataset, data)
    report = None if root is None else root / "meta" / "lspe_conversion.json"
    if report is None or not report.is_file():
        return {}
    summaries = read_json(report).get("episode_summaries", [])
    return {int(s["episode_index"]): s["marker"] for s in summaries if s.get("marker")}


def _match_rows_to_frames(dataset, frames: RunFrames, row_times: np.ndarray | None,
                          ) -> np.ndarray | None:
    """For each dataset row, the bag frame nearest its time (the image the converter took);
    None when the row times cannot be recovered."""
    t = frame_times_ns(dataset)
    if t is None:
        t = row_times
    if t is None or frames.time_ns is None:
        return None
    order = np.argsort(frames.time_ns, kind="stable")
    right = np.searchsorted(frames.time_ns[order], t).clip(0, len(order) - 1)
    left = (right - 1).clip(0, len(order) - 1)
    closer_left = np.abs(frames.time_ns[order][left] - t) <= np.abs(frames.time_ns[order][right] - t)
    return order[np.where(closer_left, left, right)]


def prepare(cfg: ReplayConfig, dataset=None) -> ReplayView:
    """Read the run, run the model and the policy over it in batches, and filter episodes."""
    data = Path(cfg.data)  # type: ignore[arg-type]
    bag = dataset is None and is_bag(data)
    wants_model = cfg.checkpoint is not None or cfg.policy is not None
    pos = None
    if (not bag or wants_model) and dataset is None:
        if not bag and not (data / "meta").is_dir():
            raise LspeError(f"{data}: not an MCAP bag, a ros2 bag directory or a LeRobot dataset "
                            "(no meta/ folder)")
        from lspe_offline.data.sources import open_dataset  # converts a bag: LeRobot's import only then

        dataset = open_dataset(data, cache_dir=cfg.cache_dir)
    if bag:
        frames, row_times = read_bag(data, cfg.topic_map, dataset if wants_model else None)
    if bag and wants_model:
        pos = _match_rows_to_frames(dataset, frames, row_times)
        if pos is None:
            log.warning("%s: the bag time of its converted dataset's rows could not be recovered, "
                        "so replay shows the dataset's frames (decoded) instead of the bag's "
                        "JPEG stream", data)
            bag = False
    if not bag:
        frames = frames_from_dataset(dataset, data, dataset_markers(dataset, data))
        pos = np.arange(len(frames))

    if cfg.episodes:
        have = sorted(set(frames.episode.tolist()))
        missing = sorted(set(cfg.episodes) - set(have))
        if missing:
            raise LspeError(f"{data}: --episodes {', '.join(map(str, missing))} not in the run "
                            f"(it has episodes {', '.join(map(str, have)) or 'none'})")
    if dataset is None:
        return ReplayView(filter_episodes(frames, cfg.episodes))

    foresight = None
    device = resolve_device(cfg.device)
    if cfg.checkpoint is not None and cfg.policy is not None:
        warn_other_encoder(Path(cfg.checkpoint), Path(cfg.policy))
    if cfg.checkpoint is not None:
        foresight = compute_foresight(dataset, Path(cfg.checkpoint), cfg.num_samples, cfg.ddim_steps,
                                      cfg.batch_size, cfg.seed, device)
    actions = plan = None
    if cfg.policy is not None:
        actions, plan = policy_actions(Path(cfg.policy), dataset, cfg.batch_size, device)
    reward = np.asarray(dataset.reward, np.float32).reshape(-1)

    keep_frames = np.ones(len(frames), bool) if not cfg.episodes else np.isin(frames.episode, cfg.episodes)
    rows = np.flatnonzero(keep_frames[pos])
    new_pos = np.cumsum(keep_frames) - 1
    return ReplayView(
        frames=frames.select(keep_frames),
        rows=rows,
        pos=new_pos[pos[rows]],
        task_reward=reward[rows],
        foresight=None if foresight is None else foresight.take(rows),
        policy_action=None if actions is None else actions[rows],
        policy_plan=None if plan is None else {k: v[rows] for k, v in plan.items()},
    )


def _timelines(frames: RunFrames) -> ent.Timelines:
    return ent.Timelines(frame=frames.index, bag_time_ns=frames.time_ns,
                         episode_time_s=frames.episode_time_s)


def write_recording(rec: rr.RecordingStream, view: ReplayView, cfg: ReplayConfig) -> None:
    """Send every entity of a replay to ``rec``."""
    frames = view.frames
    times = _timelines(frames)
    steps = ["camera", "map", "commands", "model"]
    with ProgressBar(total=len(steps), desc="logging", unit="layer", leave=False) as bar:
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
        if view.policy_plan is not None:
            ent.log_waypoints(rec, view.model_times(), world.to_map(view.policy_plan["localised"]),
                              world.to_map(view.policy_plan["waypoint"]), radius=0.25 * cfg.map_px_per_m)
        bar.update()
        if view.policy_action is not None:
            # The policy scored dataset rows; it is shown against the command of those same rows.
            mt = view.model_times()
            ent.log_commands(rec, mt, frames.command[view.pos], view.policy_action)
        else:
            ent.log_commands(rec, times, frames.command, None)
        bar.update()
        if view.task_reward is not None:
            ent.log_series_style(rec, ent.REWARD_TASK, "task reward r", (120, 220, 120))
            ent.send_scalars(rec, ent.REWARD_TASK, view.model_times(), view.task_reward)
        elif frames.reward is not None:
            ent.log_series_style(rec, ent.REWARD_TASK, "task reward r", (120, 220, 120))
            ent.send_scalars(rec, ent.REWARD_TASK, times, frames.reward)
        if view.foresight is not None and len(view.rows):
            log_foresight(rec, view)
        bar.update()


def log_foresight(rec: rr.RecordingStream, view: ReplayView) -> None:
    """The latent views (PCA fitted once, on the frames shown) and the model's series."""
    fs = view.foresight
    mt = view.model_times()
    episode = view.frames.episode[view.pos]
    ent.log_series_style(rec, ent.REWARD_EXPLORATION, "F_t (Eq. 10)", (255, 140, 40))
    ent.send_scalars(rec, ent.REWARD_EXPLORATION, mt, fs.bonus)
    ent.log_series_style(rec, ent.UNCERTAINTY, "tr Σ_t (Eq. 9)", (200, 120, 255))
    ent.send_scalars(rec, ent.UNCERTAINTY, mt, fs.trace_sigma)
    u_pca = PCA.fit(fs.u)
    ent.log_latent_view(rec, ent.LATENT_U, mt, u_pca, fs.u, fs.u_samples, episode)
    z_pca = PCA.fit(fs.z)
    ent.log_latent_view(rec, ent.LATENT_Z, mt, z_pca, fs.z, fs.z_samples, episode,
                        actual_future=fs.z_future)
    rec.log(ent.LATENT_U, rr.TextDocument(
        f"PCA of u_t over {len(fs.u)} frames; variance explained "
        f"{', '.join(f'{v:.0%}' for v in u_pca.explained)}. White: u_t. Orange: the M latents "
        f"g([z_t; ẑ^(m)_(t+k)]) whose covariance is Σ_t."), static=True)
    rec.log(ent.LATENT_Z, rr.TextDocument(
        f"PCA of the trunk latent z_t; k = {fs.horizon}. Orange: the M D-SPN samples of z_(t+k); "
        f"green: the z_(t+k) that came true."), static=True)


def replay(cfg: ReplayConfig, dataset=None) -> Path | None:
    """Replay ``cfg.data`` into ``cfg.out`` (returned) or a spawned viewer (returns None).

    ``dataset`` may be passed in already opened (then ``cfg.data`` only names it).
    """
    cfg.check(dataset_given=dataset is not None)
    view = prepare(cfg, dataset)
    frames = view.frames
    log.info("replaying %d frames of %d episode(s) from %s", len(frames),
             len(set(frames.episode.tolist())), cfg.data)
    blueprint = replay_blueprint(with_model=view.foresight is not None,
                                 with_policy=view.policy_action is not None)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=str(uuid.uuid4()))
    if cfg.spawn:
        rec.spawn(default_blueprint=blueprint)
        write_recording(rec, view, cfg)
        rec.flush()
        return None
    out = Path(cfg.out)  # type: ignore[arg-type]
    with atomic_path(out) as tmp:
        rec.save(tmp, default_blueprint=blueprint)
        try:
            write_recording(rec, view, cfg)
            rec.flush()
        finally:
            rec.disconnect()
    log.info("wrote %s (%d frames)", out, len(frames))
    return out
