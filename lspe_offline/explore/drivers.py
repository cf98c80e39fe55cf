"""The robot's own drivers: what chooses each velocity command while it explores.

A driver follows the recorder's seeing-driver protocol
(:func:`lspe_offline.sim.recorder.record_run`): ``see(frame, odom_pose, twist)`` then
``command(odom_pose, bumped) -> (vx, wz)``, and ``start_run(seed, keep_grid, keep_places)`` at each
run's start (what to keep of the runs before: the grid in the odometry frame, when the odometry runs
on; a map driver's memory of the map's places). It reads
only what the robot has: its odometry (in the run's own frame), the camera frame, the body velocity
and its bump sensing (the foot contacts' "stopped by something"); never the true pose.

- :class:`FrontierDriver` (``erf``, ``rnd``, ``icm``): a visited-cell grid in the run's odometry
  frame, each cell carrying the mean bonus of the transitions that ended in it; every few seconds
  (or on reaching its target, or after a bump) it picks an unvisited cell beside a visited one,
  scored by the bonus around it, how open it looks (its unvisited neighbours) and the path length to
  it over visited cells and the turn toward it, and drives there, backing off and turning after a
  bump. The bonus alone
  differs between the three, so a comparison of their coverage isolates the bonus.
- :class:`MapFrontierDriver` (``erf-map``, ``erf-tour``): the ERF frontier driver, carried by a trained
  navigation policy between the places of that policy's map (the short recording's), in turns;
  ``erf-tour`` mostly travels (:data:`MAP_DRIVERS`).
- :class:`RandomWalkDriver` (``random``): the recorder's operator's wander (a random walk on both
  sticks in segments of a few seconds, backing off after a bump), without the operator's map.
- :class:`NoisyGoalDriver` (``noisynet``): goals drawn in the robot's frame a few metres away; a
  trained policy drives to them with NoisyNet-style Gaussian noise on its actor's weights,
  resampled with each goal, or without a policy a goal-seeking controller with
  Ornstein-Uhlenbeck noise on its actions.

Every random choice comes from the generator of the run (``start_run``'s seed).
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np

from lspe_offline.robot import VX_LIMITS, WZ_LIMITS
from lspe_offline.sim.behaviour import PathFollower, steer, wrap

Cell = tuple[int, int]
NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))


@dataclass
class FrontierConfig:
    """The frontier driver's knobs (the defaults' tiny measurement: bench/results/explore-coverage.md)."""

    cell: float = 0.75
    """Side (m) of a grid cell of the driver's visited map (odometry frame)."""
    replan_seconds: float = 4.0
    """Longest time (s) a target is kept before the driver picks again."""
    bonus_weight: float = 0.5
    """Weight of the bonus around a frontier cell in its score, as a z-score over the frontier cells."""
    open_weight: float = 0.5
    """Weight of a frontier cell's unvisited, unblocked neighbours (how open it looks)."""
    distance_weight: float = 0.3
    """Score lost per metre of path to a frontier cell."""
    turn_weight: float = 1.0
    """Score lost per π of turning toward a frontier cell's first waypoint (turning in place costs time)."""
    cruise: float = 0.6
    """Forward speed (m/s) toward a target."""
    backoff_seconds: float = 0.8
    """How long (s) the driver backs off and turns after a bump."""


def clip(cmd) -> np.ndarray:
    return np.array([float(np.clip(cmd[0], *VX_LIMITS)), float(np.clip(cmd[1], *WZ_LIMITS))])


class _Backoff:
    """After a bump: back off and turn to a random side for a while."""

    def __init__(self) -> None:
        self.steps = 0
        self.cmd = np.zeros(2)

    def start(self, rng: np.random.Generator, steps: int) -> None:
        self.steps = steps
        self.cmd = np.array([-0.3, float(rng.choice([-1.0, 1.0]) * rng.uniform(0.6, 1.2))])

    def next(self) -> np.ndarray | None:
        if self.steps <= 0:
            return None
        self.steps -= 1
        return self.cmd.copy()


class FrontierDriver:
    """Frontier exploration scored by a bonus (see the module docstring)."""

    def __init__(self, bonus, cfg: FrontierConfig | None = None, dt: float = 0.1, name: str | None = None):
        self.bonus = bonus
        self.cfg = cfg or FrontierConfig()
        self.dt = dt
        self.name = name or bonus.name
        self.start_run(0)

    def start_run(self, seed: int, keep_grid: bool = False, keep_places: bool = False) -> None:
        """A new run. Its odometry restarts, and so does the grid, unless ``keep_grid`` (the odometry
        runs on from the run before: a robot that stays powered). ``keep_places`` is for the map
        drivers (the frontier driver has no map-frame memory)."""
        self.rng = np.random.default_rng(seed)
        self.bonus.start_run(seed)
        if not keep_grid or not hasattr(self, "visits"):
            self.visits: dict[Cell, int] = {}
            self.cell_bonus: dict[Cell, list[float]] = {}
            self.blocked: set[Cell] = set()
            self.walls: set[tuple[Cell, Cell]] = set()
        self.target: Cell | None = None
        self.follower: PathFollower | None = None
        self.since_plan = 0
        self.backoff = _Backoff()
        self.wander = _Backoff()
        self.frame = None
        self.last_cmd = np.zeros(2)
        self.targets: list[Cell] = []

    def cell_of(self, xy) -> Cell:
        return (int(math.floor(xy[0] / self.cfg.cell)), int(math.floor(xy[1] / self.cfg.cell)))

    def centre(self, cell: Cell) -> np.ndarray:
        return (np.array(cell, dtype=np.float64) + 0.5) * self.cfg.cell

    def see(self, frame: np.ndarray, odom_pose: np.ndarray, twist) -> None:
        self.frame = frame

    def command(self, pose: np.ndarray, bumped: bool) -> np.ndarray:
        here, _ = self.observe(pose)
        cmd = self._command(pose, here, bumped)
        self.last_cmd = cmd
        return cmd

    def observe(self, pose: np.ndarray) -> tuple[Cell, float | None]:
        """Count a visit to the cell at ``pose`` and score the transition into it (None before the
        first frame): what :meth:`command` does before deciding, for a caller that drives itself."""
        here = self.cell_of(pose)
        self.visits[here] = self.visits.get(here, 0) + 1
        b = None
        if self.frame is not None:
            b = self.bonus.score(self.frame, self.last_cmd)
            self.cell_bonus.setdefault(here, []).append(b)
        return here, b

    def replan(self) -> None:
        """Forget the current target (someone else drove meanwhile): the next command picks again."""
        self.target, self.follower, self.since_plan = None, None, 0

    def _command(self, pose: np.ndarray, here: Cell, bumped: bool) -> np.ndarray:
        if bumped and self.backoff.steps <= 0:
            ahead = self.cell_of(pose[:2] + 0.45 * np.array([math.cos(pose[2]), math.sin(pose[2])]))
            if ahead not in self.visits:
                self.blocked.add(ahead)
            if ahead != here:  # a wall or a box between two cells: no path crosses there again
                self.walls.update({(here, ahead), (ahead, here)})
            if self.target is not None and max(abs(self.target[0] - ahead[0]),
                                               abs(self.target[1] - ahead[1])) <= 1:
                self.blocked.add(self.target)
            self.backoff.start(self.rng, max(1, round(self.cfg.backoff_seconds / self.dt)))
            self.target = None
        cmd = self.backoff.next()
        if cmd is not None:
            return cmd
        self.since_plan += 1
        if (self.target is None or here == self.target or self.target in self.blocked
                or self.since_plan * self.dt >= self.cfg.replan_seconds
                or (self.follower is not None and self.follower.done)):
            self._plan(here, pose)
        if self.follower is None:
            # Nothing reachable to go to (every frontier walled off): wander for a while, as the
            # operator's walk does, until new cells open the map again.
            if self.wander.steps <= 0:
                self.wander.steps = max(1, round(2.0 / self.dt))
                self.wander.cmd = np.array([0.4, float(self.rng.uniform(-0.6, 0.6))])
            self.since_plan = max(0, round(self.cfg.replan_seconds / self.dt) - self.wander.steps)
            return self.wander.next()
        return clip(self.follower.command(pose))

    def _around(self, cell: Cell) -> float | None:
        """Mean bonus of the transitions that ended in the visited cells around ``cell`` (None: none)."""
        values = [v for dx in (-1, 0, 1) for dy in (-1, 0, 1)
                  for v in self.cell_bonus.get((cell[0] + dx, cell[1] + dy), ())]
        return float(np.mean(values)) if values else None

    def _plan(self, here: Cell, pose: np.ndarray) -> None:
        """Pick the best frontier cell and a path to it over visited cells."""
        self.since_plan = 0
        dist, parent = self._distances(here)
        first = {here: here}  # each cell's first step on its path from here
        for cell in sorted(dist, key=dist.get):
            if cell != here:
                first[cell] = cell if parent[cell] == here else first[parent[cell]]
        candidates = []  # (frontier cell, its visited neighbour, score without the bonus)
        for cell, d in dist.items():
            for dx, dy in NEIGHBOURS:
                n = (cell[0] + dx, cell[1] + dy)
                if n in self.visits or n in self.blocked or not self._passable(cell, n):
                    continue
                openness = sum((n[0] + a, n[1] + b) not in self.visits and (n[0] + a, n[1] + b)
                               not in self.blocked for a, b in NEIGHBOURS)
                toward = self.centre(first[cell] if cell != here else n) - pose[:2]
                turn = abs(wrap(math.atan2(toward[1], toward[0]) - pose[2])) / math.pi
                candidates.append((n, cell, self.cfg.open_weight * openness / 8
                                   - self.cfg.distance_weight * (d + math.hypot(dx, dy) * self.cfg.cell)
                                   - self.cfg.turn_weight * turn + 1e-3 * self.rng.random()))
        # The bonus ranks the frontiers among themselves (a z-score over the candidates): its scale,
        # which differs between the ERF, RND and ICM and drifts as RND/ICM learn, does not matter.
        around = {cell: self._around(cell) for cell in {c[1] for c in candidates}}
        known = np.array([v for v in around.values() if v is not None])
        mean, std = (float(known.mean()), float(known.std())) if len(known) else (0.0, 0.0)
        best, best_score = None, -math.inf
        for n, cell, score in candidates:
            b = around[cell]
            if std > 1e-12 and b is not None:
                score += self.cfg.bonus_weight * float(np.clip((b - mean) / std, -3.0, 3.0))
            if score > best_score:
                best, best_score = (n, cell), score
        if best is None:
            self.target, self.follower = None, None
            return
        self.target = best[0]
        self.targets.append(self.target)
        chain = [best[1]]
        while chain[-1] != here:
            chain.append(parent[chain[-1]])
        points = [self.centre(c) for c in reversed(chain)]  # from here (waypoint 0, which the follower skips)
        # Aim through the target cell, one cell beyond its centre: arriving is entering the cell.
        beyond = self.centre(best[0]) + (self.centre(best[0]) - self.centre(best[1]))
        self.follower = PathFollower(np.array([*points, beyond]), cruise=self.cfg.cruise)

    def _passable(self, a: Cell, b: Cell, known: bool = False) -> bool:
        """Whether a move from cell a to its neighbour b may be planned: no bump was felt across it and,
        diagonally, it cuts no corner (both cells beside the diagonal were driven through when ``known``,
        neither is blocked)."""
        if (a, b) in self.walls:
            return False
        if a[0] == b[0] or a[1] == b[1]:
            return True
        sides = ((a[0], b[1]), (b[0], a[1]))
        return all(c not in self.blocked and (not known or c in self.visits) for c in sides)

    def _distances(self, here: Cell) -> tuple[dict[Cell, float], dict[Cell, Cell]]:
        """Path lengths (m) from ``here`` to every visited cell, moving over visited cells (Dijkstra)."""
        dist = {here: 0.0}
        parent: dict[Cell, Cell] = {}
        queue = [(0.0, here)]
        while queue:
            d, cell = heapq.heappop(queue)
            if d > dist[cell]:
                continue
            for dx, dy in NEIGHBOURS:
                n = (cell[0] + dx, cell[1] + dy)
                if n not in self.visits or not self._passable(cell, n, known=True):
                    continue
                nd = d + math.hypot(dx, dy) * self.cfg.cell
                if nd < dist.get(n, math.inf):
                    dist[n], parent[n] = nd, cell
                    heapq.heappush(queue, (nd, n))
        return dist, parent


TRAVEL_ENDS = ("arrived", "blocked", "timed out", "again")
"""How a map driver counts its travels (:attr:`MapFrontierDriver.travels`, per run; the session's
ledger keeps them): arrived, blocked (``travel_bumps`` blocked steps), timed out, and ``again``: set
out for the place the failed travel before it had."""
VISIT_M = 1.5
"""A map driver counts a step as a visit to every map cell within this many metres of its estimate."""
DOOR_PASS_STEPS = 10
"""``aim="doors"`` counts a cell's visits in passes of this many steps (a pass through a door is 10-30)."""
DOOR_WEIGHT = 3.0
"""``aim="doors"``: the weight of a cell's share of the map's shortest paths (1 at its busiest one)."""
REHEARSE_BEYOND = 2.0
"""``rehearse``: a travel's target is pushed this many metres of the map's path past the picked cell, so
that arriving means having driven through it."""
TRACK_SPACING = 0.2
"""``rehearse``: the odometry track keeps a point each time the robot has moved this far (m)."""
STEER_LOOKAHEAD = 1.5
"""``carry="map"``: the waypoint is the map cell within this many metres of path from the robot's
cell that is nearest the target by the map's paths (the graph policy's own lookahead)."""


def through_share(dist: np.ndarray, sources: int = 64) -> np.ndarray:
    """Each cell's share of the map's shortest paths that pass through it (betweenness, from
    ``sources`` evenly spaced start cells to every cell; ``dist``: all-pairs geodesic distances, inf
    where unconnected), scaled to a maximum of 1. High at the bottlenecks every route between two
    parts of the map must pass: in a building of rooms, its doors."""
    n = len(dist)
    counts = np.zeros(n)
    for i in np.unique(np.linspace(0, n - 1, min(n, sources)).round().astype(np.int64)):
        reach = np.isfinite(dist[i])
        via = dist[i][:, None] + dist  # [c, j]: i -> c -> j
        on = (via <= dist[i][None, :] + 1e-4) & reach[None, :] & reach[:, None]
        on[i] = False  # the start is on every path from it
        on[np.arange(n), np.arange(n)] = False  # and the end
        counts += on.sum(1)
    return counts / max(counts.max(), 1.0)


class MapFrontierDriver:
    """The ERF frontier driver, carried between the places of a map by a navigation policy.

    A graph-learner policy trained on a short recording holds a map of it (the cells of floor that
    recording drove through, their geodesic distances) and a tracker that localises the robot in that
    map from the camera and the body velocity (:mod:`lspe_offline.policy.planner`). The driver
    alternates: *travel* to a cell of that map, the policy driving; then *explore* there for
    ``local_seconds`` with the frontier driver (its own grid in the run's odometry frame, scored by
    the ERF). A cell's score: the map's edge (few map cells within 2 m: where the recording turned
    back or stopped), plus the mean ERF the robot measured near it in this session (``erf_weight``,
    a z-score over the cells measured; high where the D-SPN is unsure), less the visits near it in
    this session (log) and ``distance_weight`` per metre of the map's path to it. ``aim`` replaces
    the edge and this run's visits: ``thin``, −log(1 + the map's frames near the cell + the call's
    visits); ``doors``, the cell's share of the map's shortest paths (:func:`through_share`) less the
    log of the call's passes there (both keep their visits across the call's runs). Travel ends within
    ``arrive`` m of the cell (by the tracker's estimate), after ``travel_seconds``, or after
    ``travel_bumps`` blocked steps (a contact that lasts three steps ends it). ``carry`` says who
    drives a travel: the policy's actor (``policy``), or (``map``) a turn-then-drive controller along
    the map's path, toward the cell :data:`STEER_LOOKAHEAD` ahead, on the tracker's pose, backing off
    after a bump. ``rehearse`` > 0: each travel's target is pushed :data:`REHEARSE_BEYOND` m of the
    map's path past the picked cell (through it, as through a door), and a travel that arrives is
    driven again: back along the robot's own odometry track for ``rehearse_metres`` and forth to where
    it arrived, ``rehearse`` times, by a turn-then-drive controller (odometry is exact over a few
    metres, and the track is floor just driven), ending early after ``travel_bumps`` blocked steps.
    ``give_up``: the score a cell loses for each travel that set out for a cell within :data:`VISIT_M`
    m of path of it and did not arrive (kept as the visits are), so that a door the policy cannot
    drive through is tried a few times and then left for the doors it can (classic frontier
    exploration's blacklist of unreachable frontiers, softened).
    The policy steps every control step, so its tracker keeps up whoever drives. Without an estimate
    (no tracking policy) the robot explores locally.
    """

    def __init__(self, policy, frontier: FrontierDriver, dt: float = 0.1, travel_seconds: float = 30.0,
                 local_seconds: float = 40.0, arrive: float = 1.0, travel_bumps: int = 3,
                 erf_weight: float = 0.5, distance_weight: float = 0.1,
                 aim: Literal["edge", "thin", "doors"] = "edge", carry: Literal["policy", "map"] = "policy",
                 rehearse: int = 0, rehearse_metres: float = 5.0, give_up: float = 0.0,
                 name: str = "erf-map"):
        planner = getattr(policy.module, "planner", None)
        if planner is None:
            from lspe_offline.errors import LspeError

            raise LspeError(f"driver {name} needs a graph-learner policy (train-policy --learner graph): "
                            "its map is where the driver travels")
        self.policy, self.frontier, self.dt, self.name = policy, frontier, dt, name
        self.cell_xy = planner.cell_xy.cpu().numpy().astype(np.float64)
        dist = planner.dist.cpu().numpy().astype(np.float64)
        self.dist = np.where(dist < 1e8, dist, np.inf)
        around = (self.dist <= 2.0).sum(1).astype(np.float64)
        self.edge = -(around - around.mean()) / (around.std() + 1e-9)
        self.travel_steps, self.local_steps = int(travel_seconds / dt), int(local_seconds / dt)
        self.arrive, self.travel_bumps = arrive, travel_bumps
        self.erf_weight, self.distance_weight, self.aim, self.carry = erf_weight, distance_weight, aim, carry
        self.rehearse, self.rehearse_metres = int(rehearse), float(rehearse_metres)
        self.give_up = float(give_up)
        # doors: each cell's share of the map's shortest paths
        self.through = through_share(self.dist) if aim == "doors" else np.zeros(len(self.cell_xy))
        # thin: the frames the map was made of within VISIT_M of each cell (its bank holds every frame of
        # the runs it joined, up to MAX_PLACES evenly), in the units of ``visited`` (steps recorded there).
        self.recorded = np.zeros(len(self.cell_xy))
        if aim == "thin":
            bank = planner.bank_pose.cpu().numpy()[:, :2].astype(np.float64)
            for i, xy in enumerate(self.cell_xy):
                self.recorded[i] = float((np.hypot(*(bank - xy).T) < VISIT_M).sum())
        self.start_run(0)

    def start_run(self, seed: int, keep_grid: bool = False, keep_places: bool = False) -> None:
        """A new run: the tracker starts again (the robot may have been carried). ``keep_places``: the
        visits and ERF measured at the map's cells so far are kept (the map's frame does not restart
        with the odometry); ``keep_grid``: so is the frontier driver's grid (the odometry runs on)."""
        self.rng = np.random.default_rng(seed)
        self.frontier.start_run(seed, keep_grid=keep_grid)
        self.policy.reset()
        if not (keep_places or self.aim != "edge") or not hasattr(self, "visited"):
            self.erf_sum = np.zeros(len(self.cell_xy))
            self.erf_n = np.zeros(len(self.cell_xy))
            self.visited = np.zeros(len(self.cell_xy))
            self.failed = np.zeros(len(self.cell_xy))
        self.mode, self.steps, self.bumps, self.target = "travel", 0, 0, None
        self.frame, self.twist, self.last_cmd = None, (0.0, 0.0), np.zeros(2)
        self.targets: list[int] = []
        self.backoff = _Backoff()
        # rehearse: the odometry track, a point every TRACK_SPACING m (the last 40 m)
        self.track: deque[np.ndarray] = deque(maxlen=200)
        self.follower: PathFollower | None = None
        self.rehearsals = 0  # travels driven again this run
        self.travels = dict.fromkeys(TRAVEL_ENDS, 0)  # this run's travels by how they ended
        self.failed_target: int | None = None

    def see(self, frame: np.ndarray, odom_pose: np.ndarray, twist) -> None:
        self.frame, self.twist = frame, twist
        self.frontier.see(frame, odom_pose, twist)

    def estimate(self) -> np.ndarray | None:
        """The tracker's pose in the map (x, y, yaw), or None before it holds one."""
        memory = getattr(self.policy, "memory", None)
        if memory is None or float(memory[0, 3]) < 0.5:
            return None
        return np.asarray(memory[0, :3], dtype=np.float64)

    def pick(self, here: np.ndarray) -> int | None:
        gap = np.linalg.norm(self.cell_xy - here[:2], axis=1)
        path = self.dist[int(gap.argmin())]
        near = gap < 2.0
        ok = np.isfinite(path) & ~near
        if not ok.any():
            return None
        measured = self.erf_n > 0
        erf = np.zeros(len(self.cell_xy))
        if measured.sum() > 1:
            mean = self.erf_sum[measured] / self.erf_n[measured]
            erf[measured] = (mean - mean.mean()) / (mean.std() + 1e-12)
        if self.aim == "thin":  # where the recording (the map's and this call's) is thinnest
            here_score = -np.log1p(self.recorded + self.visited)
        elif self.aim == "doors":  # the map's bottlenecks, the least passed first
            here_score = DOOR_WEIGHT * self.through - np.log1p(self.visited / DOOR_PASS_STEPS)
        else:  # the map's edge, less this run's visits
            here_score = self.edge - np.log1p(self.visited)
        score = (here_score + self.erf_weight * erf - self.distance_weight * path
                 - self.give_up * self.failed + 1e-6 * self.rng.random(len(path)))
        return int(np.flatnonzero(ok)[score[ok].argmax()])

    def _cell(self, here: np.ndarray) -> int:
        """The map cell nearest ``here`` (x, y)."""
        return int(np.argmin(np.linalg.norm(self.cell_xy - here[:2], axis=1)))

    def _backing_off(self, bumped: bool) -> np.ndarray | None:
        """The back-off command after a bump (it starts at one and lasts ``backoff_seconds``), else None."""
        if bumped and self.backoff.steps <= 0:
            self.backoff.start(self.rng, max(1, round(self.frontier.cfg.backoff_seconds / self.dt)))
        return self.backoff.next()

    def beyond(self, here: np.ndarray, target: int) -> int:
        """``rehearse``: the map cell :data:`REHEARSE_BEYOND` m of path past ``target`` as seen from
        ``here`` (a cell whose path from here runs through the target), or the target itself where
        the map ends there."""
        start = self._cell(here)
        via = self.dist[start, target] + self.dist[target]
        past = np.isfinite(via) & (self.dist[start] >= via - 0.25) & (self.dist[target] <= REHEARSE_BEYOND)
        if not past.any():
            return target
        return int(np.flatnonzero(past)[self.dist[target][past].argmax()])

    def _rehearsal(self) -> PathFollower | None:
        """Back along the last ``rehearse_metres`` of the odometry track and forth again, ``rehearse``
        times (None: a track too short to drive)."""
        back, length = [self.track[-1]], 0.0
        for point in list(self.track)[-2::-1]:
            length += float(np.linalg.norm(point - back[-1]))
            back.append(point)
            if length >= self.rehearse_metres:
                break
        if length < 1.0:
            return None
        trip = back[1:] + back[-2::-1]  # out to the track's far end and home again
        return PathFollower(np.array([back[0], *(trip * self.rehearse)]), cruise=self.frontier.cfg.cruise)

    def waypoint(self, here: np.ndarray, target: int) -> np.ndarray:
        """``carry="map"``: the next point toward map cell ``target`` from ``here`` (x, y) along the map's
        paths: the cell within :data:`STEER_LOOKAHEAD` m of path nearest the target, or the target itself
        when it is that close."""
        start = self._cell(here)
        if self.dist[start, target] <= STEER_LOOKAHEAD:
            return self.cell_xy[target]
        ahead = np.flatnonzero(self.dist[start] <= STEER_LOOKAHEAD)
        return self.cell_xy[ahead[self.dist[ahead, target].argmin()]]

    def _steer(self, est: np.ndarray | None, bumped: bool) -> np.ndarray | None:
        """``carry="map"``'s travel command, or None where the policy's stands (no estimate or target)."""
        cmd = self._backing_off(bumped)
        if cmd is not None:
            return cmd
        if est is None or self.target is None:
            return None
        return steer(est, self.waypoint(est, self.target), cruise=self.frontier.cfg.cruise, final=False)

    def command(self, pose: np.ndarray, bumped: bool) -> np.ndarray:
        here, bonus = self.frontier.observe(pose)
        if self.rehearse and (not self.track or np.linalg.norm(pose[:2] - self.track[-1]) >= TRACK_SPACING):
            self.track.append(np.array(pose[:2], dtype=np.float64))
        est = self.estimate()
        if est is not None:
            d = np.linalg.norm(self.cell_xy - est[:2], axis=1)
            self.visited[d < VISIT_M] += 1
            if bonus is not None:
                c = int(d.argmin())
                self.erf_sum[c] += bonus
                self.erf_n[c] += 1
        if self.mode == "travel" and est is not None and self.target is None:
            self.target = self.pick(est)
            self.steps, self.bumps = self.travel_steps, 0
            if self.target is not None:
                self.targets.append(self.target)
                self.travels["again"] += int(self.target == self.failed_target)
                if self.rehearse:
                    self.target = self.beyond(est, self.target)
        if self.mode == "travel":
            self.bumps += int(bumped)
            self.steps -= 1
            arrived = (est is not None and self.target is not None
                       and np.linalg.norm(self.cell_xy[self.target] - est[:2]) < self.arrive)
            if est is not None and (self.target is None or arrived or self.steps <= 0
                                    or self.bumps >= self.travel_bumps):
                if self.target is not None:
                    why = "arrived" if arrived else "timed out" if self.steps <= 0 else "blocked"
                    self.travels[why] += 1
                    self.failed_target = None if arrived else self.targets[-1]
                    if not arrived:  # the places around it count as failed once
                        self.failed[self.dist[self.target] < VISIT_M] += 1
                self.mode, self.steps = "local", self.local_steps
                self.frontier.replan()
                self.follower = self._rehearsal() if arrived and self.rehearse else None
                if self.follower is not None:
                    self.mode, self.steps, self.bumps = "rehearse", self.travel_steps * self.rehearse, 0
                    self.rehearsals += 1
        goal = (1.0, 0.0)
        if est is not None and self.target is not None:
            dx, dy = self.cell_xy[self.target] - est[:2]
            c, s = math.cos(est[2]), math.sin(est[2])
            goal = (c * dx + s * dy, -s * dx + c * dy)
        # The policy steps every control step: its tracker follows the robot whoever drives.
        cmd = np.array(self.policy.act(self.frame, goal, self.twist, self.last_cmd)) if self.frame is not None \
            else np.zeros(2)
        if self.mode == "travel" and self.carry == "map":
            steered = self._steer(est, bumped)
            cmd = cmd if steered is None else steered
        if self.mode == "rehearse":
            self.bumps += int(bumped)
            self.steps -= 1
            backing = self._backing_off(bumped)
            cmd = backing if backing is not None else self.follower.command(pose)
            if self.follower.done or self.steps <= 0 or self.bumps >= self.travel_bumps:
                self.mode, self.steps, self.follower = "local", self.local_steps, None
                self.frontier.replan()
        if self.mode == "local":
            cmd = self.frontier._command(pose, here, bumped)
            self.steps -= 1
            if self.steps <= 0:
                self.mode, self.target = "travel", None
        self.last_cmd = clip(cmd)
        self.frontier.last_cmd = self.last_cmd
        return self.last_cmd


MAP_DRIVERS: dict[str, dict[str, float | int | str]] = {
    "erf-map": {},
    "erf-tour": {"travel_seconds": 45.0, "local_seconds": 10.0, "distance_weight": -0.05, "travel_bumps": 5},
    "erf-thin": {"travel_seconds": 45.0, "local_seconds": 10.0, "distance_weight": -0.05, "travel_bumps": 5,
                 "aim": "thin"},
    "erf-route": {"travel_seconds": 60.0, "local_seconds": 2.0, "distance_weight": -0.2, "travel_bumps": 5},
    "erf-doors": {"travel_seconds": 30.0, "local_seconds": 2.0, "distance_weight": 0.05, "travel_bumps": 5,
                  "aim": "doors"},
}
"""The drivers a graph policy's map carries (:class:`MapFrontierDriver`), and their settings. ``erf-map``
explores 40 s at each place it travels to. ``erf-tour`` mostly travels: 10 s at a place, up to 45 s
(or 5 blocked steps) to the next, the far places preferred (0.05 per metre of path to them): its runs
cross the building's doors as an operator's goal runs do, which is what the learned policy's success
was measured to need (README, *Exploration*). ``erf-thin`` is ``erf-tour`` scored by how thin the
recording is near a place instead of the map's edge: −log(1 + the map's frames within :data:`VISIT_M`
+ this call's steps there), its visits kept across the call's runs. ``erf-route`` drives the map's
routes end to end: 2 s at a place, up to 60 s to the next, the farthest places strongly preferred
(0.2 per metre). ``erf-doors`` goes from door to door: its targets are the map's bottlenecks
(:func:`through_share`, :data:`DOOR_WEIGHT`), the least passed first (−log(1 + passes), its visits kept across
the call's runs), the near ones preferred (0.05 per metre), 2 s at each. ``erf-steer`` is ``erf-doors``
driven along the map's paths by a steering controller on the tracker's pose instead of the policy's
actor (``carry="map"``). ``erf-rehearse`` is ``erf-doors`` through each door and, having arrived, back
and forth along its own odometry track twice (``rehearse``). ``erf-reach`` is ``erf-doors`` with a
memory of the travels that did not arrive: 1.5 off a place's score for each (``give_up``; the busiest
door is left after two or three), where more than half of ``erf-doors``' travels were measured to
set out again for the place a failed travel had. Measured on hard (README, *Exploration, 2026-12-24
evening*): the learned policy fails where its route crosses a door the recording seldom drove
through; ``erf-doors`` drives through doors the most of these and trains the
best policies, within the spread of ``erf-tour``'s; ``erf-thin`` and ``erf-route`` train worse ones,
and so do ``erf-steer`` and ``erf-rehearse`` (README, *Exploration, 2026-12-25*), and ``erf-reach``,
within the spread (*2026-12-25 morning*)."""
MAP_DRIVERS["erf-steer"] = {**MAP_DRIVERS["erf-doors"], "carry": "map"}
MAP_DRIVERS["erf-rehearse"] = {**MAP_DRIVERS["erf-doors"], "rehearse": 2}
MAP_DRIVERS["erf-reach"] = {**MAP_DRIVERS["erf-doors"], "give_up": 1.5}


ERF_DRIVERS = ("erf", *MAP_DRIVERS)
"""The drivers LSPE's ERF steers (they need a checkpoint)."""


def map_driver(name: str, policy, frontier: FrontierDriver, dt: float = 0.1) -> MapFrontierDriver:
    """The :data:`MAP_DRIVERS` driver ``name`` over ``policy``'s map, exploring with ``frontier``."""
    return MapFrontierDriver(policy, frontier, dt, name=name, **MAP_DRIVERS[name])


class RandomWalkDriver:
    """The operator's wander without a map: walk segments of 2–6 s, back off 0.5–1.2 s after a bump."""

    name = "random"

    def __init__(self, dt: float = 0.1):
        self.dt = dt
        self.start_run(0)

    def start_run(self, seed: int, keep_grid: bool = False, keep_places: bool = False) -> None:
        """A new run (the random walk remembers nothing, so there is nothing to keep)."""
        self.rng = np.random.default_rng(seed)
        self.steps = 0
        self.cmd = np.zeros(2)
        self.backoff = _Backoff()

    def see(self, frame: np.ndarray, odom_pose: np.ndarray, twist) -> None:
        pass

    def command(self, pose: np.ndarray, bumped: bool) -> np.ndarray:
        rng = self.rng
        if bumped and self.backoff.steps <= 0:
            self.backoff.start(rng, int(rng.integers(5, 12)))
            self.steps = 0
        cmd = self.backoff.next()
        if cmd is not None:
            return cmd
        if self.steps <= 0:
            self.steps = int(rng.uniform(2.0, 6.0) / self.dt)
            self.cmd = np.array([rng.uniform(0.2, 0.6), rng.uniform(-0.5, 0.5)])
        self.steps -= 1
        # The recorder's operator's random walk: the forward stick drifts around a slow walk.
        self.cmd = self.cmd + rng.normal([0.0, 0.0], [0.08, 0.25])
        self.cmd = np.array([np.clip(self.cmd[0], 0.0, 0.8), np.clip(self.cmd[1], -1.0, 1.0)])
        return clip(self.cmd)


class NoisyGoalDriver:
    """Goal seeking with noise: NoisyNet-style weight noise on a policy's actor, or action noise.

    Goals are points 2–6 m away at any bearing, in the run's odometry frame (carried by odometry, as
    the policy's goals are), replaced when reached, after ``goal_seconds`` or after a bump. With a
    ``policy`` (a :class:`~lspe_offline.policy.inference.Policy`) every actor weight gets Gaussian
    noise of ``sigma`` times that tensor's std, drawn again with each goal (NoisyNet's noise is
    per-parameter and resampled per rollout; here a rollout is one goal). Without one the
    turn-then-drive controller of :func:`~lspe_offline.sim.behaviour.steer` drives, with
    Ornstein-Uhlenbeck noise on both commands.
    """

    name = "noisynet"

    def __init__(self, policy=None, sigma: float = 0.1, goal_seconds: float = 10.0, dt: float = 0.1):
        self.policy = policy
        self.sigma = sigma
        self.goal_seconds = goal_seconds
        self.dt = dt
        self._clean = None
        if policy is not None:
            self._clean = {k: v.clone() for k, v in policy.module.actor.state_dict().items()}
        self.start_run(0)

    def start_run(self, seed: int, keep_grid: bool = False, keep_places: bool = False) -> None:
        """A new run (goals are drawn afresh, so there is nothing to keep)."""
        self.rng = np.random.default_rng(seed)
        self.goal: np.ndarray | None = None
        self.goal_steps = 0
        self.backoff = _Backoff()
        self.hand = np.zeros(2)
        self.frame = None
        self.twist = (0.0, 0.0)
        self.last_cmd = np.zeros(2)
        if self.policy is not None:
            self.policy.reset()

    def see(self, frame: np.ndarray, odom_pose: np.ndarray, twist) -> None:
        self.frame, self.twist = frame, twist

    def _new_goal(self, pose: np.ndarray) -> None:
        bearing, reach = self.rng.uniform(-math.pi, math.pi), self.rng.uniform(2.0, 6.0)
        self.goal = pose[:2] + reach * np.array([math.cos(pose[2] + bearing), math.sin(pose[2] + bearing)])
        self.goal_steps = int(self.goal_seconds / self.dt)
        if self.policy is not None:
            import torch

            g = torch.Generator().manual_seed(int(self.rng.integers(2**31)))
            noisy = {k: v + self.sigma * (v.std() if v.numel() > 1 else v.abs()) * torch.randn(
                v.shape, generator=g, dtype=v.dtype) for k, v in self._clean.items()}
            self.policy.module.actor.load_state_dict(noisy)
            self.policy.reset()

    def command(self, pose: np.ndarray, bumped: bool) -> np.ndarray:
        if bumped and self.backoff.steps <= 0:
            self.backoff.start(self.rng, int(self.rng.integers(5, 12)))
            self.goal = None
        cmd = self.backoff.next()
        if cmd is None:
            self.goal_steps -= 1
            if self.goal is None or self.goal_steps <= 0 or math.hypot(*(self.goal - pose[:2])) < 0.5:
                self._new_goal(pose)
            cmd = self._drive(pose)
        self.last_cmd = clip(cmd)
        return self.last_cmd

    def _drive(self, pose: np.ndarray) -> np.ndarray:
        if self.policy is not None and self.frame is not None:
            d = self.goal - pose[:2]
            c, s = math.cos(pose[2]), math.sin(pose[2])
            goal = (c * d[0] + s * d[1], -s * d[0] + c * d[1])
            return np.array(self.policy.act(self.frame, goal, self.twist, self.last_cmd))
        theta, sigma = 2.0, np.array([0.15, 0.5])
        self.hand += -theta * self.hand * self.dt + sigma * math.sqrt(self.dt) * self.rng.normal(size=2)
        return steer(pose, self.goal, cruise=0.6, final=False) + self.hand

