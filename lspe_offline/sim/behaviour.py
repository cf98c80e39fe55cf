"""Recording behaviours: how a person drives the robot during a collection run.

An :class:`Operator` issues one velocity command per control step, built from
segments the way a teleoperator works: drive to a chosen spot along the door
graph (waypoint following with hand noise), wander with a random walk for a
few seconds, pause, and back off after bumping into something. A *goal run*
ends by driving to the run's goal along the layout's shortest path (sometimes
after a short wander); a *wandering run* visits random spots and never aims for
the goal. By default a wandering run also keeps out of the layout's goal room
(the recorder's ``starts="layout"`` mode, where every run shares that goal);
with ``avoid_goal_room=False`` it may visit every room (``starts="anywhere"``, where
each run has its own goal). Every random choice comes from the generator it is
given.

:func:`follow_path` is also the oracle that evaluation uses as an upper bound:
without noise it tracks the shortest path's straight segments, which the
layout keeps clear of walls and distractors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lspe_offline.robot import VX_LIMITS, WZ_LIMITS
from lspe_offline.sim.layout import Layout

WAYPOINT_RADIUS = 0.3
"""Distance (m) at which a waypoint counts as reached."""
CRUISE_SPEED = 0.8
"""Forward speed (m/s) of waypoint following (the Go2's limit is 1.0)."""


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def steer(pose: np.ndarray, target: np.ndarray, cruise: float = CRUISE_SPEED,
          final: bool = True) -> np.ndarray:
    """Turn-then-drive toward ``target``: turn in place when far off heading, slow for a final stop."""
    dx, dy = target[0] - pose[0], target[1] - pose[1]
    dist = math.hypot(dx, dy)
    err = wrap(math.atan2(dy, dx) - pose[2])
    wz = float(np.clip(2.5 * err, *WZ_LIMITS))
    if abs(err) > 0.6:
        vx = 0.0
    else:
        vx = cruise * math.cos(err) ** 2
        if final:
            vx = min(vx, 0.3 + 0.8 * dist)
    return np.array([float(np.clip(vx, *VX_LIMITS)), wz])


@dataclass
class PathFollower:
    """Waypoint following along a polyline (K, 2): the oracle, and the operator's driving."""

    waypoints: np.ndarray
    cruise: float = CRUISE_SPEED
    index: int = 1

    @property
    def done(self) -> bool:
        return self.index >= len(self.waypoints)

    def command(self, pose: np.ndarray) -> np.ndarray:
        while not self.done:
            target = self.waypoints[self.index]
            if math.hypot(target[0] - pose[0], target[1] - pose[1]) < WAYPOINT_RADIUS:
                self.index += 1
                continue
            return steer(pose, target, self.cruise, final=self.index == len(self.waypoints) - 1)
        return np.zeros(2)


def follow_path(layout: Layout, pose: np.ndarray, goal: np.ndarray) -> PathFollower:
    """An oracle that drives the shortest path from ``pose`` to ``goal``; call ``.command(pose)`` each
    step."""
    return PathFollower(layout.shortest_path(pose[:2], goal))


@dataclass
class _Segment:
    kind: str  # "path", "walk", "pause" or "backoff"
    steps: int
    follower: PathFollower | None = None
    cmd: np.ndarray = field(default_factory=lambda: np.zeros(2))


class Operator:
    """A teleoperator's commands for one run: segments of driving, wandering, pausing and backing off.

    ``to_goal`` makes it a goal run. ``noise`` scales the hand noise (an
    Ornstein-Uhlenbeck process on both sticks). ``avoid_goal_room`` keeps
    wandering out of the layout's goal room (``layout.goal_room``); without it
    every room may be a destination.
    """

    def __init__(self, layout: Layout, goal: np.ndarray, rng: np.random.Generator, to_goal: bool,
                 dt: float = 0.1, noise: float = 1.0, avoid_goal_room: bool = True):
        self.layout = layout
        self.avoid_room = layout.goal_room if avoid_goal_room else None
        self.goal = np.asarray(goal, dtype=np.float64)
        self.rng = rng
        self.to_goal = to_goal
        self.dt = dt
        self.noise = noise
        self._hand = np.zeros(2)
        self._segment: _Segment | None = None
        self._heading_for_goal = False
        # A goal run sometimes looks around first, as an operator getting their bearings would.
        self._prelude_steps = int(rng.uniform(2.0, 6.0) / dt) if to_goal and rng.random() < 0.3 else 0
        self._elapsed = 0

    def command(self, pose: np.ndarray, collided: bool) -> np.ndarray:
        """The (vx, wz) command for this step, given the pose and whether the last step hit something."""
        self._elapsed += 1
        if collided and (self._segment is None or self._segment.kind != "backoff"):
            self._segment = self._backoff()
        if self._segment is None or self._segment.steps <= 0 or (
                self._segment.follower is not None and self._segment.follower.done):
            self._segment = self._next_segment(pose)
        seg = self._segment
        seg.steps -= 1
        if seg.kind == "path":
            cmd = seg.follower.command(pose)
        elif seg.kind == "walk":
            # A random walk: the forward stick drifts around a slow walk, the yaw stick around zero.
            seg.cmd = seg.cmd + self.rng.normal([0.0, 0.0], [0.08, 0.25])
            seg.cmd = np.array([np.clip(seg.cmd[0], 0.0, 0.8), np.clip(seg.cmd[1], -1.0, 1.0)])
            cmd = seg.cmd.copy()
        else:
            cmd = seg.cmd.copy()
        if seg.kind in ("path", "walk"):
            cmd = cmd + self._hand_noise() * np.array([abs(cmd[0]) > 0.05, 1.0])
        return np.array([np.clip(cmd[0], *VX_LIMITS), np.clip(cmd[1], *WZ_LIMITS)])

    def _hand_noise(self) -> np.ndarray:
        theta, sigma = 2.0, np.array([0.15, 0.35]) * self.noise
        self._hand += -theta * self._hand * self.dt + sigma * math.sqrt(self.dt) * self.rng.normal(size=2)
        return self._hand

    def _backoff(self) -> _Segment:
        turn = float(self.rng.choice([-1.0, 1.0]) * self.rng.uniform(0.6, 1.2))
        return _Segment("backoff", int(self.rng.integers(5, 12)), cmd=np.array([-0.3, turn]))

    def _next_segment(self, pose: np.ndarray) -> _Segment:
        rng = self.rng
        if self.to_goal and self._elapsed > self._prelude_steps:
            return _Segment("path", 10**9, PathFollower(self.layout.shortest_path(pose[:2], self.goal),
                                                        cruise=rng.uniform(0.65, 0.9)))
        u = rng.random()
        if u < 0.6 and not self.to_goal:
            room = self._wander_room(pose)
            target = np.array(self.layout.random_point(rng, room))
            return _Segment("path", int(rng.uniform(15.0, 40.0) / self.dt),
                            PathFollower(self.layout.shortest_path(pose[:2], target),
                                         cruise=rng.uniform(0.5, 0.9)))
        if u < 0.9 or self.to_goal:
            return _Segment("walk", int(rng.uniform(2.0, 6.0) / self.dt),
                            cmd=np.array([rng.uniform(0.2, 0.6), rng.uniform(-0.5, 0.5)]))
        return _Segment("pause", int(rng.uniform(0.5, 2.0) / self.dt))

    def _wander_room(self, pose: np.ndarray) -> int:
        """A room to visit: usually a neighbour of the current one, never the avoided room."""
        here = self.layout.room_at(pose[0], pose[1])
        here = 0 if here is None else here
        options = [r for r in self.layout.neighbours(here) if r != self.avoid_room]
        if not options or self.rng.random() < 0.3:
            options = [r.index for r in self.layout.rooms if r.index != self.avoid_room] or [here]
        return int(options[int(self.rng.integers(len(options)))])
