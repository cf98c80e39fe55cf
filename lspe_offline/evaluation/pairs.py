"""Evaluation start/goal pairs in a recorded building: the target-domain protocol.

The paper's Go2 experiment records runs in one building and evaluates the
trained policy in that same building, from start/goal pairs that are new.
:func:`target_pairs` draws such pairs for a simulator layout (one layout is one
building), and :func:`recorded_runs` reads which pairs the recording already
holds, so that none is repeated:

- **Seeded apart.** The generator is seeded by ``SeedSequence([seed,
  layout.seed, PAIRS_TAG])``; no recorder stream uses ``PAIRS_TAG``
  (the recorder's ``starts="anywhere"`` draws use
  :data:`lspe_offline.sim.recorder.PLACEMENT_TAG`), so the pairs are drawn
  independently of the recorded runs, and a rejection test (below) drops any
  that happens to come close to one.
- **Placed like a recording.** A start is a uniform point (at least the
  layout's ``inset`` from the walls, :meth:`Layout.random_point`) of a uniform
  room, with a uniform heading, as an operator would set the robot down; a
  goal is, with probability ``cross_room_share``, a uniform point of another
  room, else of the same room, at least ``min_distance`` from the start (a
  draw that is closer is redrawn, which happens more often within a room, so
  the share of pairs that cross doors is at least ``cross_room_share``).
- **Distinct and new.** No two pairs have starts within
  :data:`DISTINCT_M` *and* goals within :data:`DISTINCT_M` of each other, and
  no pair has its start within :data:`RECORDED_M` of a recorded run's start
  *and* its goal within :data:`RECORDED_M` of that run's goal.
- **A step limit from the shortest path.** :func:`step_limit` allows twice the
  time the shortest path takes at the recorder's cruising speed, plus
  :data:`SLACK_S` for turning on the spot and slowing at the goal: the
  shortest-path oracle needs well under it (``tests/evaluation/test_pairs.py``), a
  driver that wanders does not make it.

Pairs are drawn one after another from one generator, so the first ``n`` of
``count`` pairs are the ``n`` pairs of a smaller ``count``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lspe_offline.errors import LspeError

PAIRS_TAG = 0xE7A1
"""SeedSequence tag of the evaluation pairs' generator (no recorder stream uses it)."""
DISTINCT_M = 0.5
"""Two pairs are the same when both their starts and their goals are within this (m)."""
RECORDED_M = 1.0
"""A pair repeats a recorded run when its start and its goal are both within this (m) of the run's."""
SLACK_S = 15.0
"""Seconds :func:`step_limit` adds for turning on the spot, slowing at the goal and doors."""
PATH_FACTOR = 2.0
"""The step limit allows this many times the shortest path's time at cruising speed."""
ATTEMPTS_PER_PAIR = 1000
"""Draws tried per pair before :func:`target_pairs` gives up (the building is too small for count)."""


@dataclass(frozen=True)
class Pair:
    """One evaluation episode of the target protocol: where the robot starts and where it must go."""

    layout_seed: int
    start: tuple[float, float, float]
    """Start pose (x, y, yaw) in the layout's world frame."""
    goal: tuple[float, float]
    """Goal position (x, y)."""
    start_room: int
    goal_room: int
    doors: int
    """Doors between the two rooms on the door graph (:meth:`Layout.room_hops`); 0 in one room."""
    shortest: float
    """Shortest path length (m) from start to goal (:meth:`Layout.shortest_path_length`)."""
    max_steps: int
    """Control steps allowed (:func:`step_limit` of ``shortest``)."""


def step_limit(shortest_m: float, dt: float = 0.1) -> int:
    """Control steps allowed for a goal ``shortest_m`` metres away along the shortest path.

    ``ceil((PATH_FACTOR · shortest / CRUISE_SPEED + SLACK_S) / dt)``: twice the
    time the path takes at the recorder's cruising speed (0.8 m/s; the Go2
    tops out at 1.0), plus 15 s. The shortest-path oracle, which turns on the
    spot at every waypoint and slows for the last one, takes about 1.1 times
    the cruising time plus a few seconds; a random walk or a policy that
    wanders through every room runs out.
    """
    from lspe_offline.sim.behaviour import CRUISE_SPEED

    if dt <= 0:
        raise LspeError(f"dt: must be positive, got {dt}")
    seconds = PATH_FACTOR * max(0.0, float(shortest_m)) / CRUISE_SPEED + SLACK_S
    return math.ceil(round(seconds / dt, 6))  # round first: 15 s / 0.1 s is 150 steps, not 151


def _near(a: Sequence[float], b: Sequence[float], radius: float) -> bool:
    return math.hypot(float(a[0]) - float(b[0]), float(a[1]) - float(b[1])) < radius


def target_pairs(layout: Any, seed: int, count: int,
                 recorded: Sequence[tuple[Sequence[float], Sequence[float]]] = (),
                 cross_room_share: float = 0.8, min_distance: float = 1.5,
                 dt: float = 0.1) -> list[Pair]:
    """``count`` new, distinct start/goal pairs in ``layout`` (see the module docstring).

    ``recorded`` holds the (start (x, y, yaw), goal (x, y)) of the runs recorded
    in this layout; no pair repeats one of them. The same arguments always give
    the same pairs. Raises :class:`LspeError` when the layout has no room for
    ``count`` such pairs.
    """
    if count < 0:
        raise LspeError(f"count: must not be negative, got {count}")
    if not 0.0 <= cross_room_share <= 1.0:
        raise LspeError(f"cross_room_share: must be in [0, 1], got {cross_room_share}")
    if min_distance < 0:
        raise LspeError(f"min_distance: must not be negative, got {min_distance}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(layout.seed), PAIRS_TAG]))
    rooms = len(layout.rooms)
    recorded = [(tuple(s), tuple(g)) for s, g in recorded]
    pairs: list[Pair] = []
    attempts = 0
    while len(pairs) < count:
        attempts += 1
        if attempts > ATTEMPTS_PER_PAIR * max(1, count):
            raise LspeError(f"count: layout {layout.level}/{layout.seed} has no room for {count} distinct "
                            f"new start/goal pairs (found {len(pairs)})")
        start_room = int(rng.integers(rooms))
        sx, sy = layout.random_point(rng, start_room)
        start = (sx, sy, float(rng.uniform(-math.pi, math.pi)))
        if rooms > 1 and rng.random() < cross_room_share:
            others = [i for i in range(rooms) if i != start_room]
            goal_room = others[int(rng.integers(len(others)))]
        else:
            goal_room = start_room
        goal = layout.random_point(rng, goal_room)
        if math.dist(start[:2], goal) < min_distance:
            continue
        if any(_near(start, p.start, DISTINCT_M) and _near(goal, p.goal, DISTINCT_M) for p in pairs):
            continue
        if any(_near(start, s, RECORDED_M) and _near(goal, g, RECORDED_M) for s, g in recorded):
            continue
        shortest = layout.shortest_path_length(start[:2], goal)
        pairs.append(Pair(layout_seed=int(layout.seed), start=start, goal=goal, start_room=start_room,
                          goal_room=goal_room, doors=int(layout.room_hops(start_room)[goal_room]),
                          shortest=shortest, max_steps=step_limit(shortest, dt)))
    return pairs


def recorded_runs(bags: str | Path, level: str) -> list[dict[str, Any]]:
    """The runs a simulated bag (or folder of bags) holds: ``layout_seed``, ``start`` (x, y, yaw) and
    ``goal`` (x, y) of each, in recording order.

    Read from the runs' ``/lspe/episode`` start markers, which ``lspe-offline
    simulate`` writes with ``layout_seed``, ``level``, ``start`` and ``goal``
    (``start`` / ``goal`` are None where a marker lacks them). A bag of another
    level, or one with no such markers (a real robot's), is an error that says so.
    """
    from lspe_offline.bags.reader import BagReader
    from lspe_offline.bags.topics import EPISODE
    from lspe_offline.data.bag_inputs import expand_inputs
    from lspe_offline.data.episodes import parse_marker

    runs: list[dict[str, Any]] = []
    for bag in expand_inputs([bags]):
        for msg in BagReader(bag).messages([EPISODE]):
            marker = parse_marker(msg, bag) or {}
            if marker.get("event") != "start" or "layout_seed" not in marker:
                continue
            if marker.get("level", level) != level:
                raise LspeError(f"{bag}: its runs are {marker['level']} layouts; pass --level "
                                f"{marker['level']} to evaluate in them")
            # The simulator's true start and goal (world frame); bags from before it wrote them have
            # only the odometry frame's, which was then the world frame.
            truth = marker.get("truth") if isinstance(marker.get("truth"), dict) else marker
            start, goal = truth.get("start"), truth.get("goal")
            runs.append({"layout_seed": int(marker["layout_seed"]),
                         "start": tuple(float(v) for v in start[:3]) if start and len(start) >= 3 else None,
                         "goal": tuple(float(v) for v in goal[:2]) if goal and len(goal) >= 2 else None})
    if not runs:
        raise LspeError(f"{bags}: no simulator layout seeds in its {EPISODE} markers "
                        f"(--layouts-of needs a bag recorded by lspe-offline simulate)")
    return runs
