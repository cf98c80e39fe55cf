"""Closed-loop navigation metrics: success, SPL, steps to goal, collisions, coverage.

One :class:`EpisodeResult` per episode, reduced by :func:`summarize` to the
numbers the paper reports (success rate, Table 1 / Fig. 7) plus the usual
embodied-navigation ones:

- **SPL** (Anderson et al. 2018, "On Evaluation of Embodied Navigation Agents"):
  ``S · ℓ / max(p, ℓ)`` with ``S`` success, ``ℓ`` the shortest-path length from
  start to goal and ``p`` the length of the path the robot drove.
- **Coverage**: the share of the floor's free cells the robot's position passed
  through (the quantity the paper's Fig. 1b calls "explored rate" and Fig. 2 draws).
- **Success by doors**: the success rate of the episodes whose start and goal
  are 0, 1, 2 and 3 or more doors apart on the layout's door graph; a policy that
  only reaches goals in sight of its start shows it there.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

#: Side of a coverage cell on environments that bring no floor grid of their own.
DEFAULT_CELL_M = 0.5


def spl(success: bool, shortest: float, path: float) -> float:
    """Success weighted by path length: ``S · ℓ / max(p, ℓ)``.

    A start already at the goal (``ℓ = 0``) scores its success alone, which is
    also the limit of the formula as ``ℓ → 0`` with ``p ≤ ℓ``.
    """
    if not success:
        return 0.0
    if not math.isfinite(shortest) or shortest <= 0.0:
        return 1.0
    return float(shortest / max(path, shortest))


def path_length(xy: np.ndarray) -> float:
    """Length of the polyline through the positions ``xy`` [T, 2], in metres."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(xy) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())


def densify(xy: np.ndarray, spacing: float) -> np.ndarray:
    """Points along the polyline ``xy`` no further apart than ``spacing``.

    A robot can cross a whole cell in one control step; sampling the segment
    between two poses keeps such a cell counted as visited.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(xy) < 2:
        return xy
    points = [xy[:1]]
    for a, b in itertools.pairwise(xy):
        n = max(1, math.ceil(np.linalg.norm(b - a) / spacing))
        t = np.arange(1, n + 1, dtype=np.float64)[:, None] / n
        points.append(a + t * (b - a))
    return np.concatenate(points, axis=0)


@dataclasses.dataclass
class CoverageGrid:
    """A grid over the floor in world coordinates, with the cells a robot can stand in.

    ``cell (i, j)`` spans ``x ∈ [x0 + j·c, x0 + (j+1)·c)`` and
    ``y ∈ [y0 + i·c, y0 + (i+1)·c)``: rows go along y, columns along x.
    """

    origin: tuple[float, float]
    """World (x, y) of the corner of cell (0, 0)."""
    cell: float
    """Side of a cell in metres."""
    free: np.ndarray
    """Boolean [rows, cols]: True where the floor is free (counted in the denominator)."""

    def cells(self, xy: np.ndarray) -> np.ndarray:
        """Integer (row, col) of each position ``xy`` [T, 2]; may fall outside the grid."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        col = np.floor((xy[:, 0] - self.origin[0]) / self.cell).astype(np.int64)
        row = np.floor((xy[:, 1] - self.origin[1]) / self.cell).astype(np.int64)
        return np.stack([row, col], axis=1)

    def visits(self, xy: np.ndarray) -> np.ndarray:
        """Visit counts [rows, cols] of a trajectory, sampled densely along its segments."""
        counts = np.zeros(self.free.shape, dtype=np.int64)
        rc = self.cells(densify(xy, self.cell / 2.0))
        inside = (rc[:, 0] >= 0) & (rc[:, 0] < counts.shape[0]) & (rc[:, 1] >= 0) & (
            rc[:, 1] < counts.shape[1])
        np.add.at(counts, (rc[inside, 0], rc[inside, 1]), 1)
        return counts

    def coverage(self, xy: np.ndarray) -> float:
        """Share of the free cells that the trajectory ``xy`` passed through."""
        total = int(self.free.sum())
        if total == 0:
            return 0.0
        visited = (self.visits(xy) > 0) & self.free
        return float(visited.sum() / total)

    @classmethod
    def around(cls, trajectories: Sequence[np.ndarray], cell: float = DEFAULT_CELL_M) -> CoverageGrid:
        """A pose grid for environments without a floor plan.

        The free floor is unknown there, so the cells any of the evaluated
        trajectories reached stand in for it: coverage is then a share of the
        floor the evaluation as a whole found, comparable between episodes of
        one evaluation but not across environments.
        """
        pts = [np.asarray(t, dtype=np.float64).reshape(-1, 2) for t in trajectories if len(t)]
        if not pts:
            return cls(origin=(0.0, 0.0), cell=cell, free=np.zeros((1, 1), dtype=bool))
        allxy = np.concatenate(pts, axis=0)
        lo = np.floor(allxy.min(axis=0) / cell) * cell
        hi = allxy.max(axis=0)
        cols = int(np.floor((hi[0] - lo[0]) / cell)) + 1
        rows = int(np.floor((hi[1] - lo[1]) / cell)) + 1
        grid = cls(origin=(float(lo[0]), float(lo[1])), cell=cell,
                   free=np.zeros((rows, cols), dtype=bool))
        for t in pts:
            grid.free |= grid.visits(t) > 0
        return grid

    @classmethod
    def from_mask(cls, free: np.ndarray, origin: tuple[float, float], cell: float) -> CoverageGrid:
        return cls(origin=(float(origin[0]), float(origin[1])), cell=float(cell),
                   free=np.asarray(free, dtype=bool))

    @classmethod
    def from_predicate(cls, is_free: Callable[[float, float], bool],
                       bounds: tuple[float, float, float, float], cell: float) -> CoverageGrid:
        """Rasterise ``is_free(x, y)`` at cell centres over ``bounds = (xmin, ymin, xmax, ymax)``."""
        xmin, ymin, xmax, ymax = bounds
        cols = max(1, math.ceil((xmax - xmin) / cell))
        rows = max(1, math.ceil((ymax - ymin) / cell))
        free = np.zeros((rows, cols), dtype=bool)
        for i in range(rows):
            for j in range(cols):
                free[i, j] = bool(is_free(xmin + (j + 0.5) * cell, ymin + (i + 0.5) * cell))
        return cls(origin=(xmin, ymin), cell=cell, free=free)


@dataclasses.dataclass
class EpisodeResult:
    """What one closed-loop episode measured."""

    episode: int
    """Index of the episode within the evaluation."""
    layout_seed: int | None
    """The layout the episode ran on (None on environments without layout seeds)."""
    success: bool
    """Reached the goal before the step limit."""
    steps: int
    """Control steps taken (to the goal when successful, else to the limit or the end)."""
    path_length: float
    """Metres driven."""
    shortest_path_length: float
    """Metres of the shortest collision-free path from start to goal (straight line if unknown)."""
    collisions: int
    """Control steps on which the robot was blocked by a wall or obstacle."""
    coverage: float
    """Share of the free floor cells visited."""
    spl: float
    """Success weighted by path length."""
    return_: float = 0.0
    """Sum of the environment's rewards."""
    doors: int | None = None
    """Doors between the start's room and the goal's on the door graph (None without a layout)."""
    max_steps: int | None = None
    """The episode's step limit."""

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["return"] = data.pop("return_")
        return data


def episode_result(episode: int, layout_seed: int | None, success: bool, xy: np.ndarray,
                   shortest: float, collisions: int, grid: CoverageGrid, steps: int,
                   return_: float = 0.0, doors: int | None = None,
                   max_steps: int | None = None) -> EpisodeResult:
    """Measure one episode from its position trace ``xy`` [T, 2] (start pose included)."""
    driven = path_length(xy)
    return EpisodeResult(
        episode=episode, layout_seed=layout_seed, success=bool(success), steps=int(steps),
        path_length=driven, shortest_path_length=float(shortest), collisions=int(collisions),
        coverage=grid.coverage(xy), spl=spl(bool(success), float(shortest), driven),
        return_=float(return_), doors=None if doors is None else int(doors),
        max_steps=None if max_steps is None else int(max_steps),
    )


def _mean(values: Iterable[float]) -> float | None:
    values = list(values)
    return float(np.mean(values)) if values else None


def doors_bucket(doors: int) -> str:
    """The ``success_by_doors`` key of an episode ``doors`` apart: "0", "1", "2" or "3+"."""
    return str(doors) if doors < 3 else "3+"


def success_by_doors(episodes: Sequence[EpisodeResult]) -> dict[str, dict[str, Any]]:
    """``{"0": {"episodes": n, "success_rate": r}, "1": ..., "2": ..., "3+": ...}`` over the episodes
    that know their doors; only the keys that occur, in that order."""
    buckets: dict[str, list[bool]] = {}
    for e in sorted((e for e in episodes if e.doors is not None), key=lambda e: min(e.doors, 3)):
        buckets.setdefault(doors_bucket(e.doors), []).append(e.success)
    return {k: {"episodes": len(v), "success_rate": float(sum(v) / len(v))} for k, v in buckets.items()}


def summarize(episodes: Sequence[EpisodeResult]) -> dict[str, Any]:
    """The evaluation's headline numbers.

    ``steps_to_goal`` averages over successful episodes only (None when none
    succeeded): a failed episode has no steps to the goal, and mixing in the
    step limit would hide how fast the successful ones were.
    ``success_by_doors`` is :func:`success_by_doors` (empty where no episode
    knows its doors).
    """
    if not episodes:
        return {"episodes": 0, "success_rate": None, "spl": None, "steps_to_goal": None,
                "collisions": None, "collision_rate": None, "coverage": None, "path_length": None,
                "success_by_doors": {}}
    successes = [e for e in episodes if e.success]
    total_steps = sum(e.steps for e in episodes)
    return {
        "episodes": len(episodes),
        "success_rate": float(len(successes) / len(episodes)),
        "spl": _mean(e.spl for e in episodes),
        "steps_to_goal": _mean(e.steps for e in successes),
        "collisions": _mean(e.collisions for e in episodes),
        "collision_rate": float(sum(e.collisions for e in episodes) / max(1, total_steps)),
        "coverage": _mean(e.coverage for e in episodes),
        "path_length": _mean(e.path_length for e in episodes),
        "success_by_doors": success_by_doors(episodes),
    }


def format_table(summary: dict[str, Any], title: str | None = None) -> str:
    """The summary as an aligned two-column text table (success by doors last, with their episode counts)."""
    rows = [(k, summary[k]) for k in ("episodes", "success_rate", "spl", "steps_to_goal",
                                     "collisions", "collision_rate", "coverage", "path_length")
            if k in summary]
    by_doors = summary.get("success_by_doors") or {}
    width = max([len(k) for k, _ in rows] + [len(f"success {k} doors") for k in by_doors])
    lines = [title] if title else []
    for key, value in rows:
        text = "n/a" if value is None else (f"{value:.3f}" if isinstance(value, float) else str(value))
        lines.append(f"{key:<{width}}  {text}")
    for key, row in by_doors.items():
        n = row["episodes"]
        lines.append(f"{f'success {key} doors':<{width}}  {row['success_rate']:.3f}  "
                     f"({n} episode{'' if n == 1 else 's'})")
    return "\n".join(lines)
