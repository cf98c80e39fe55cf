"""Odometry as a robot reports it: integrated from the body's own motion, drifting, restarting at power-up.

The simulator knows where the robot truly is; a Go2 does not. Its ``/odom``
(go2_ros2_sdk's, or ``/utlidar/robot_odom``) is leg-and-IMU dead reckoning in a
frame that starts at (0, 0, 0) when the robot powers up. :class:`Odometer`
turns the true motion into what such odometry reports:

- ``exact``: the true pose in the layout's world frame (the simulator's old
  ``/odom``; a perfect GPS and compass, for comparison only).
- ``go2``: each step's true body-frame motion (forward, left, turn) is integrated
  with

  - a *distance-scale error* per run, drawn from N(0, ``scale_error``) (default
    3 %): legged odometry counts foot contacts and slips, and published legged
    odometry drifts by 1–5 % of the distance walked;
  - a *gyro bias* per run, drawn from N(0, ``gyro_bias_deg_min``) in °/min
    (default 2 °/min, about 0.03 °/s: the zero-rate offset left in a consumer
    MEMS gyro after its start-up calibration); it acts every step, so the
    heading creeps while the robot stands, as Go2 users report;
  - noise that does not depend on the odometry's rate: a random walk of 1 cm
    per √m driven on each translation component, and on the heading N(0, 1 %
    of the step's turn) plus an angle random walk of 0.02 °/√s;
  - a noisy twist: forward speed scaled by the run's scale error plus N(0, 0.02
    m/s), yaw rate plus the gyro bias plus N(0, 0.01 rad/s).

The heavier drift a user may want to try (5 %, 10 °/min: 4 m median error at a
60 s run's end in one session) is ``--odom-scale-error 0.05 --odom-gyro-bias 10``.

``origin`` says where the frame starts: ``run``, at (0, 0, 0) on every run's
first step (a robot powered up for each run, or carried between them: runs
share no frame); ``session``, once for the whole bag: the first run starts at
(0, 0, 0) and the frame carries on across runs, its error growing (the robot
walked from one run's start to the next, its odometry with it). With ``exact``,
``session`` is the world frame itself and ``run`` restarts it without drift.

Every draw comes from the generator passed in, so a seeded recording or
evaluation episode drifts the same way every time. The true pose is never part
of what :meth:`Odometer.step` returns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from lspe_offline.errors import LspeError
from lspe_offline.se2 import compose, inverse, relative

ODOMETRY_KINDS = ("exact", "go2")
XY_WALK = 0.01
"""go2: random walk of each translation component, m per √m driven."""
TURN_NOISE = 0.01
"""go2: heading noise, a share of each step's turn."""
ANGLE_WALK = math.radians(0.02)
"""go2: the gyro's angle random walk, rad per √s (the heading's noise standing still)."""
ODOMETRY_ORIGINS = ("session", "run")


@dataclass
class DriftConfig:
    """How the simulated robot's odometry drifts (:mod:`lspe_offline.sim.odometry`)."""

    odometry: Literal["exact", "go2"] = "exact"
    """exact: odometry is the true pose in the world frame; go2: integrated from the body's motion with
    a per-run distance-scale error, a gyro bias and per-step noise, as a Go2 reports it."""
    odom_scale_error: float = 0.03
    """go2: standard deviation of a run's distance-scale error (0.03 = 3 %)."""
    odom_gyro_bias: float = 2.0
    """go2: standard deviation of a run's gyro bias, degrees per minute (the heading creeps standing too)."""


@dataclass
class OdometryConfig(DriftConfig):
    """How the simulated robot's odometry reports its motion, and where its frame starts."""

    odometry_origin: Literal["session", "run"] = "session"
    """session: one odometry frame for the whole bag; run: (0, 0, 0) at every run's start (power-up)."""


def check_odometry(cfg: DriftConfig, where: str = "config") -> None:
    """Raise :class:`LspeError` naming the first odometry field that cannot work."""
    checks = [
        ("odometry", cfg.odometry in ODOMETRY_KINDS, "must be exact or go2"),
        ("odometry_origin", getattr(cfg, "odometry_origin", "run") in ODOMETRY_ORIGINS,
         "must be session or run"),
        ("odom_scale_error", 0.0 <= cfg.odom_scale_error <= 0.5, "must be in [0, 0.5]"),
        ("odom_gyro_bias", 0.0 <= cfg.odom_gyro_bias <= 360.0, "must be in [0, 360] degrees/min"),
    ]
    for name, ok, why in checks:
        if not ok:
            raise LspeError(f"{where} field '{name}': {why}, got {getattr(cfg, name)!r}")


class Odometer:
    """One robot's odometry over a recording or an evaluation episode (see the module docstring).

    Call :meth:`start_run` with the true pose at each run's start, then :meth:`step` with the true pose
    after each stretch of motion; both return the odometry pose (x, y, yaw) in the odometry frame, and
    :meth:`twist` the body velocity odometry reports for the last stretch.
    """

    def __init__(self, cfg: DriftConfig, rng: np.random.Generator):
        check_odometry(cfg)
        self.cfg = cfg
        self.origin = getattr(cfg, "odometry_origin", "run")
        self.rng = rng
        self.true = np.zeros(3)
        self.pose = np.zeros(3)
        self._world_to_odom: np.ndarray | None = None  # session: the frame's offset, carried across runs
        self.scale = 1.0
        self.bias = 0.0  # rad/s
        self._twist = (0.0, 0.0)

    @property
    def drifts(self) -> bool:
        return self.cfg.odometry == "go2"

    def start_run(self, true_pose: np.ndarray) -> np.ndarray:
        """The odometry pose at a run's first step, the robot truly at ``true_pose``."""
        true_pose = np.asarray(true_pose, dtype=np.float64).reshape(3)
        if self.origin == "run" or self._world_to_odom is None:
            if self.cfg.odometry == "exact" and self.origin == "session":
                self._world_to_odom = np.zeros(3)  # the world frame itself
            else:  # power-up: (0, 0, 0) wherever the robot stands
                self._world_to_odom = inverse(true_pose)
        self.true = true_pose.copy()
        self.pose = compose(self._world_to_odom, true_pose)
        if self.drifts:
            self.scale = 1.0 + float(self.rng.normal(0.0, self.cfg.odom_scale_error))
            self.bias = math.radians(float(self.rng.normal(0.0, self.cfg.odom_gyro_bias))) / 60.0
        self._twist = (0.0, 0.0)
        return self.pose.copy()

    def step(self, true_pose: np.ndarray, dt: float) -> np.ndarray:
        """The odometry pose once the robot has truly moved to ``true_pose`` over ``dt`` seconds."""
        true_pose = np.asarray(true_pose, dtype=np.float64).reshape(3)
        motion = relative(self.true, true_pose)  # the body-frame motion the legs and the IMU felt
        self.true = true_pose.copy()
        if not self.drifts:
            self.pose = compose(self._world_to_odom, true_pose)
            self._twist = (float(motion[0] / dt), float(motion[2] / dt)) if dt > 0 else (0.0, 0.0)
            return self.pose.copy()
        dist = math.hypot(motion[0], motion[1])
        walk = XY_WALK * math.sqrt(dist)
        felt = np.array([
            self.scale * motion[0] + self.rng.normal(0.0, walk + 1e-12),
            self.scale * motion[1] + self.rng.normal(0.0, walk + 1e-12),
            motion[2] + self.bias * dt + self.rng.normal(0.0, TURN_NOISE * abs(motion[2])
                                                         + ANGLE_WALK * math.sqrt(max(dt, 0.0)) + 1e-12),
        ])
        self.pose = compose(self.pose, felt)
        # The frame's offset from the world follows the error, so a session's next run starts in it.
        self._world_to_odom = compose(self.pose, inverse(true_pose))
        if dt > 0:
            self._twist = (float(self.scale * motion[0] / dt + self.rng.normal(0.0, 0.02)),
                           float(motion[2] / dt + self.bias + self.rng.normal(0.0, 0.01)))
        return self.pose.copy()

    def twist(self) -> tuple[float, float]:
        """(forward m/s, yaw rate rad/s) the odometry reports for the last :meth:`step`."""
        return self._twist

    def to_odom(self, world_xy: np.ndarray) -> np.ndarray:
        """Where the world point ``world_xy`` lies in the odometry frame *now* (the frame's current
        offset): how a goal given in the robot's frame at a run's start is put into odometry."""
        p = compose(self._world_to_odom, np.array([world_xy[0], world_xy[1], 0.0]))
        return p[:2]
