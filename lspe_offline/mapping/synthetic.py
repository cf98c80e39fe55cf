"""A synthetic recording whose truth is known: for the mapping tests and ``bench/mapping.py``.

Runs wander between random waypoints of a rectangular floor at Go2-like speeds
(10 Hz). The odometry is the simulator's own (:mod:`lspe_offline.sim.odometry`):
a Go2's drift (per-run distance-scale error, gyro bias, per-step noise),
restarting at (0, 0, 0) every run (``origin="run"``) or carried on across runs
from one power-up (``origin="session"``), or the truth itself (``exact=True``);
with ``continued``, the last runs each start where the run before ended, the
odometry carried on (a robot that stays powered while it explores). Descriptors
are a noisy smooth function of the true pose (random Fourier features of
position and heading, ``length`` m and ``heading`` rad scales), normalised as
the planner normalises z; ``look_alike`` pairs of discs make one place's
descriptors those of another (two rooms that look the same).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lspe_offline.mapping.pose_graph import wrap
from lspe_offline.sim.odometry import Odometer, OdometryConfig


@dataclass
class SyntheticRecording:
    odom_pose: np.ndarray
    """[N, 3] (x, y, yaw) odometry per frame."""
    truth: np.ndarray
    """[N, 3] the true pose per frame."""
    episode_index: np.ndarray
    frame_index: np.ndarray
    descriptors: np.ndarray
    """[N, D] unit rows (cosine similarity = dot)."""


@dataclass
class Floor:
    width: float = 10.0
    height: float = 8.0
    look_alike: list[tuple[tuple[float, float], tuple[float, float], float]] = field(default_factory=list)
    """(centre a, centre b, radius): inside the disc at b, descriptors are those of the same offset from a."""


def unit_descriptors(z: np.ndarray) -> np.ndarray:
    """Standardised per dimension, then unit rows: the planner's normalisation of z."""
    z = (z - z.mean(0)) / z.std(0).clip(1e-6)
    return z / np.linalg.norm(z, axis=1, keepdims=True).clip(1e-6)


def wander(rng: np.random.Generator, frames: int, floor: Floor, dt: float = 0.1,
           speed: float = 0.5, turn: float = 1.2, reach: float = 3.0, start: np.ndarray | None = None) -> np.ndarray:
    """[frames, 3] true poses of one run: set down anywhere (or at ``start``), then driving to random
    waypoints."""
    margin = 0.4
    pose = np.array([rng.uniform(margin, floor.width - margin), rng.uniform(margin, floor.height - margin),
                     rng.uniform(-math.pi, math.pi)]) if start is None else np.array(start, dtype=float)
    goal = pose[:2].copy()
    out = np.empty((frames, 3))
    for t in range(frames):
        out[t] = pose
        if np.linalg.norm(goal - pose[:2]) < 0.3:  # the next waypoint, a few metres away
            goal = np.clip(pose[:2] + rng.uniform(-reach, reach, 2), margin,
                           [floor.width - margin, floor.height - margin])
        bearing = wrap(math.atan2(goal[1] - pose[1], goal[0] - pose[0]) - pose[2])
        wz = float(np.clip(2.0 * bearing, -turn, turn))
        vx = speed * max(0.0, math.cos(bearing)) ** 2
        pose = pose + np.array([vx * dt * math.cos(pose[2] + 0.5 * wz * dt),
                                vx * dt * math.sin(pose[2] + 0.5 * wz * dt), wz * dt])
        pose[2] = wrap(pose[2])
    return out


def odometry_of(truth: list[np.ndarray], origin: str, exact: bool, rng: np.random.Generator,
                dt: float = 0.1, continued: int = 0) -> np.ndarray:
    """The odometry the simulator's :class:`~lspe_offline.sim.odometry.Odometer` reports along each
    run's true path [T, 3] (a Go2's drift unless ``exact``), all runs concatenated; the last
    ``continued`` runs carry the odometry of the run before them on."""
    kind = "exact" if exact else "go2"
    odometer = Odometer(OdometryConfig(odometry=kind, odometry_origin=origin), rng)
    out = []
    for r, path in enumerate(truth):
        if r == len(truth) - continued:  # the explorer's power-up: one frame from here on
            odometer = Odometer(OdometryConfig(odometry=kind, odometry_origin="session"), rng)
        out.append(odometer.start_run(path[0]))
        out.extend(odometer.step(p, dt) for p in path[1:])
    return np.asarray(out)


def descriptors_of(pose: np.ndarray, floor: Floor, rng: np.random.Generator, dims: int = 64,
                   length: float = 0.3, heading: float = 0.35, noise: float = 0.3,
                   seed: int = 12345) -> np.ndarray:
    """[N, dims] unit descriptors: random Fourier features of (x, y, heading) plus per-frame noise."""
    seen = pose.copy()
    for a, b, radius in floor.look_alike:
        inside = np.linalg.norm(pose[:, :2] - np.asarray(b), axis=1) < radius
        seen[inside, :2] += np.asarray(a) - np.asarray(b)
    feats = np.stack([seen[:, 0] / length, seen[:, 1] / length,
                      np.cos(seen[:, 2]) / heading, np.sin(seen[:, 2]) / heading], 1)
    fixed = np.random.default_rng(seed)
    w, b = fixed.normal(size=(4, dims)), fixed.uniform(0, 2 * math.pi, dims)
    z = np.cos(feats @ w + b) + rng.normal(0.0, noise, (len(pose), dims))
    return unit_descriptors(z)


def synthetic_recording(runs: int = 6, frames: int = 300, seed: int = 0, origin: str = "run",
                        exact: bool = False, floor: Floor | None = None, dt: float = 0.1,
                        continued: int = 0) -> SyntheticRecording:
    """``runs`` runs of ``frames`` frames on one floor (see the module docstring); the last
    ``continued`` runs each start where the run before ended and carry its odometry on."""
    rng = np.random.default_rng(seed)
    floor = floor or Floor()
    truth: list[np.ndarray] = []
    for r in range(runs):
        start = truth[-1][-1] if r > runs - continued else None
        truth.append(wander(rng, frames, floor, dt, start=start))
    truth_all = np.concatenate(truth)
    return SyntheticRecording(
        odom_pose=odometry_of(truth, origin, exact, rng, dt, continued), truth=truth_all,
        episode_index=np.repeat(np.arange(runs), frames), frame_index=np.tile(np.arange(frames), runs),
        descriptors=descriptors_of(truth_all, floor, rng).astype(np.float32))
