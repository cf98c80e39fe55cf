"""What replay writes to Rerun: entity paths, and one columnar send per entity.

Every per-frame quantity is sent with ``send_columns`` over the whole run at
once instead of one ``log`` call per frame: a thousand-frame replay is then a
few dozen sends, not tens of thousands, which is what keeps replay fast.
All entities share two timelines: ``frame`` (the frame number of the source)
and ``bag_time`` (the recording's own clock), or ``time`` since the start of
the episode for a dataset that kept no bag clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import rerun as rr

from lspe_offline.replay.pca import PCA

# Entity paths; the blueprint and the tests read these names.
CAMERA = "camera/image"
MAP_FLOOR = "map/floor_plan"
MAP_ROBOT = "map/robot"
MAP_HEADING = "map/heading"
MAP_TRAIL = "map/trail"
MAP_GOAL = "map/goal"
MAP_LOCALISED = "map/policy/localised"
MAP_WAYPOINT = "map/policy/waypoint"
MAP_WAYPOINT_LINE = "map/policy/to_waypoint"
COMMAND_VX = "command/vx"
COMMAND_WZ = "command/wz"
RECORDED = "recorded"
POLICY = "policy"
REWARD_TASK = "reward/task"
REWARD_EXPLORATION = "reward/exploration"
UNCERTAINTY = "uncertainty/trace_sigma"
LATENT_U = "latent/u"
LATENT_Z = "latent/z"
TRAJECTORY = "trajectory"
CURRENT = "current"
SAMPLES = "future_samples"
ACTUAL_FUTURE = "actual_future"
EPISODE = "episode"

FRAME_TIMELINE = "frame"
BAG_TIMELINE = "bag_time"
EPISODE_TIME_TIMELINE = "time"

_RECORDED_COLOR = (90, 160, 255)
_POLICY_COLOR = (255, 140, 40)
_SAMPLE_COLOR = (255, 140, 40, 200)
_CURRENT_COLOR = (255, 255, 255)
_FUTURE_COLOR = (80, 220, 120)


def episode_colors(episodes: np.ndarray) -> np.ndarray:
    """A fixed, distinct RGB per episode id (golden-angle hues), (N, 3) uint8."""
    hue = (np.asarray(episodes, np.float64) * 0.618033988749895) % 1.0
    h6 = hue * 6.0
    i = np.floor(h6).astype(int) % 6
    f = h6 - np.floor(h6)
    v, s = 0.95, 0.65
    ones = np.ones_like(f)
    p, q, t = v * (1 - s) * ones, v * (1 - s * f), v * (1 - s * (1 - f))
    vv = v * ones
    table = np.stack([np.stack(c, 1) for c in ((vv, t, p), (q, vv, p), (p, vv, t),
                                               (p, q, vv), (t, p, vv), (vv, p, q))], 0)
    rgb = table[i, np.arange(len(i))]
    return (rgb * 255).astype(np.uint8)


@dataclass
class Timelines:
    """The time columns shared by every per-frame send."""

    frame: np.ndarray
    bag_time_ns: np.ndarray | None = None
    episode_time_s: np.ndarray | None = None

    def columns(self, rows: np.ndarray | None = None) -> list[rr.TimeColumn]:
        """Time columns for all frames, or for the frame positions ``rows``."""
        sel = slice(None) if rows is None else rows
        cols = [rr.TimeColumn(FRAME_TIMELINE, sequence=self.frame[sel])]
        if self.bag_time_ns is not None:
            cols.append(rr.TimeColumn(BAG_TIMELINE, timestamp=self.bag_time_ns[sel].astype("datetime64[ns]")))
        elif self.episode_time_s is not None:
            cols.append(rr.TimeColumn(EPISODE_TIME_TIMELINE, duration=self.episode_time_s[sel]))
        return cols


def send_scalars(rec: rr.RecordingStream, path: str, times: Timelines, values: np.ndarray,
                 rows: np.ndarray | None = None) -> None:
    """One scalar series; NaN rows (no value for that frame) are left out, not plotted as gaps."""
    values = np.asarray(values, np.float64)
    ok = np.isfinite(values) if rows is None else np.isfinite(values[rows])
    sel = np.flatnonzero(ok) if rows is None else np.asarray(rows)[ok]
    if sel.size == 0:
        return
    rec.send_columns(path, indexes=times.columns(sel), columns=rr.Scalars.columns(scalars=values[sel]))


def log_series_style(rec: rr.RecordingStream, path: str, name: str, color: tuple[int, ...],
                     width: float = 1.5) -> None:
    rec.log(path, rr.SeriesLines(names=name, colors=[color], widths=width), static=True)


def log_camera_jpeg(rec: rr.RecordingStream, times: Timelines, jpeg: list[bytes]) -> None:
    """Encoded frames as they are: no decode, no re-encode."""
    rec.send_columns(CAMERA, indexes=times.columns(),
                     columns=rr.EncodedImage.columns(blob=jpeg, media_type=["image/jpeg"] * len(jpeg)))


def log_camera_raw(rec: rr.RecordingStream, times: Timelines, images: np.ndarray) -> None:
    """Decoded RGB frames, (N, H, W, 3) uint8."""
    n, h, w, _ = images.shape
    fmt = rr.components.ImageFormat(width=w, height=h, color_model="RGB", channel_datatype="U8")
    rec.log(CAMERA, rr.Image.from_fields(format=fmt), static=True)
    rec.send_columns(CAMERA, indexes=times.columns(),
                     columns=rr.Image.columns(buffer=np.ascontiguousarray(images).reshape(n, -1)))


def log_map(rec: rr.RecordingStream, times: Timelines, xy_map: np.ndarray, yaw_map: np.ndarray,
            episode: np.ndarray, goal_map: np.ndarray | None, arrow_len: float) -> None:
    """Robot marker, heading arrow, the episode's path so far, and the goal, in map coordinates.

    ``yaw_map`` is the heading already turned into map axes (the map's y may
    point down). The trail restarts with each episode so that runs do not
    draw over one another.
    """
    n = xy_map.shape[0]
    colors = episode_colors(episode)
    cols = times.columns()
    rec.send_columns(MAP_ROBOT, indexes=cols,
                     columns=rr.Points2D.columns(positions=xy_map.astype(np.float32), colors=colors,
                                                 radii=np.full(n, arrow_len * 0.35, np.float32)))
    vec = np.stack([np.cos(yaw_map), np.sin(yaw_map)], 1) * arrow_len
    rec.send_columns(MAP_HEADING, indexes=cols,
                     columns=rr.Arrows2D.columns(origins=xy_map.astype(np.float32),
                                                 vectors=vec.astype(np.float32), colors=colors))
    starts = np.r_[0, np.flatnonzero(np.diff(episode) != 0) + 1]
    first = np.zeros(n, np.int64)
    for a, b in zip(starts, np.r_[starts[1:], n]):
        first[a:b] = a
    strips = [xy_map[first[i]: i + 1].astype(np.float32) if i > first[i]
              else np.repeat(xy_map[i: i + 1], 2, 0).astype(np.float32) for i in range(n)]
    rec.send_columns(MAP_TRAIL, indexes=cols,
                     columns=rr.LineStrips2D.columns(strips=strips, colors=colors))
    if goal_map is not None:
        ok = np.flatnonzero(np.isfinite(goal_map).all(axis=1))
        if ok.size:
            rec.send_columns(MAP_GOAL, indexes=times.columns(ok),
                             columns=rr.Points2D.columns(positions=goal_map[ok].astype(np.float32),
                                                         colors=np.tile([[255, 215, 0]], (ok.size, 1)),
                                                         radii=np.full(ok.size, arrow_len * 0.5,
                                                                       np.float32)))


def log_waypoints(rec: rr.RecordingStream, times: Timelines, localised_map: np.ndarray,
                  waypoint_map: np.ndarray, radius: float) -> None:
    """The graph learner's high level, in map coordinates: where it believed the robot was (a cyan
    ring) and the waypoint it sent the actor to, with the line between them."""
    n = localised_map.shape[0]
    cols = times.columns()
    rec.send_columns(MAP_LOCALISED, indexes=cols,
                     columns=rr.Points2D.columns(positions=localised_map.astype(np.float32),
                                                 colors=np.tile([[0, 200, 255]], (n, 1)),
                                                 radii=np.full(n, radius, np.float32)))
    strips = [np.stack([a, b]).astype(np.float32) for a, b in zip(localised_map, waypoint_map)]
    rec.send_columns(MAP_WAYPOINT, indexes=cols,
                     columns=rr.Points2D.columns(positions=waypoint_map.astype(np.float32),
                                                 colors=np.tile([[255, 80, 200]], (n, 1)),
                                                 radii=np.full(n, radius, np.float32)))
    rec.send_columns(MAP_WAYPOINT_LINE, indexes=cols,
                     columns=rr.LineStrips2D.columns(strips=strips, colors=np.tile([[255, 80, 200]], (n, 1))))


def log_floor_plans(rec: rr.RecordingStream, times: Timelines, rows: list[int],
                    plans: list[np.ndarray]) -> None:
    """Each episode's floor plan, from the episode's first frame until the next one replaces it."""
    for row, plan in zip(rows, plans):
        idx = np.asarray([row])
        h, w, _ = plan.shape
        fmt = rr.components.ImageFormat(width=w, height=h, color_model="RGB", channel_datatype="U8")
        rec.send_columns(MAP_FLOOR, indexes=times.columns(idx),
                         columns=[*rr.Image.columns(buffer=np.ascontiguousarray(plan).reshape(1, -1),
                                                    format=[fmt], draw_order=[-10.0])])


def log_commands(rec: rr.RecordingStream, times: Timelines, recorded: np.ndarray,
                 policy: np.ndarray | None) -> None:
    """Recorded command, and the policy's action for the same frame beside it."""
    for j, (path, unit) in enumerate(((COMMAND_VX, "m/s"), (COMMAND_WZ, "rad/s"))):
        log_series_style(rec, f"{path}/{RECORDED}", f"recorded {unit}", _RECORDED_COLOR)
        send_scalars(rec, f"{path}/{RECORDED}", times, recorded[:, j])
        if policy is not None:
            log_series_style(rec, f"{path}/{POLICY}", f"policy {unit}", _POLICY_COLOR)
            send_scalars(rec, f"{path}/{POLICY}", times, policy[:, j])


def log_latent_view(rec: rr.RecordingStream, root: str, times: Timelines, pca: PCA,
                    latent: np.ndarray, samples: np.ndarray, episode: np.ndarray,
                    actual_future: np.ndarray | None = None, point_radius: float = 0.0) -> None:
    """One 3-D latent view: the whole trajectory (static, per episode), where the run is now,
    the M sampled points for this frame and, where given, the true point they aim at.
    """
    traj = pca.transform(latent)
    spread = float(np.abs(traj).max()) if traj.size else 1.0
    radius = point_radius or max(spread, 1e-6) * 0.02
    starts = np.r_[0, np.flatnonzero(np.diff(episode) != 0) + 1]
    ends = np.r_[starts[1:], len(episode)]
    strips = [traj[a:b] if b - a > 1 else np.repeat(traj[a:b], 2, 0) for a, b in zip(starts, ends)]
    rec.log(f"{root}/{TRAJECTORY}", rr.LineStrips3D(strips, colors=episode_colors(episode[starts]),
                                                    radii=radius * 0.25), static=True)
    n = latent.shape[0]
    cols = times.columns()
    rec.send_columns(f"{root}/{CURRENT}", indexes=cols,
                     columns=rr.Points3D.columns(positions=traj, colors=np.tile(_CURRENT_COLOR, (n, 1)),
                                                 radii=np.full(n, radius * 2.0, np.float32)))
    m = samples.shape[1]
    flat = pca.transform(samples.reshape(n * m, -1))
    rec.send_columns(f"{root}/{SAMPLES}", indexes=cols,
                     columns=rr.Points3D.columns(positions=flat, colors=np.tile(_SAMPLE_COLOR, (n * m, 1)),
                                                 radii=np.full(n * m, radius, np.float32)
                                                 ).partition([m] * n))
    if actual_future is not None:
        ok = np.flatnonzero(np.isfinite(actual_future).all(axis=1))
        if ok.size:
            fut = pca.transform(actual_future[ok])
            rec.send_columns(f"{root}/{ACTUAL_FUTURE}", indexes=times.columns(ok),
                             columns=rr.Points3D.columns(positions=fut,
                                                         colors=np.tile(_FUTURE_COLOR, (ok.size, 1)),
                                                         radii=np.full(ok.size, radius * 1.6, np.float32)))
