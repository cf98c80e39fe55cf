"""The scripted reference agents a rollout can drive instead of a trained policy (``scripted:<name>``).

They answer the same calls as every agent (:class:`~lspe_offline.evaluation.agents.Agent`), and
may look at ``info`` and the environment, which is why they exist: they give reference rows of
known outcome.

- ``scripted:oracle`` follows the layout's shortest path (the simulator's
  :func:`~lspe_offline.sim.behaviour.follow_path`): the upper bound, SPL ≈ 1.
- ``scripted:still`` never moves: the lower bound, success 0, coverage ≈ 0.
- ``scripted:random`` draws each command uniformly in the robot's limits from
  a seeded generator: what no learning at all looks like.
- ``scripted:greedy`` steers straight at the goal from the goal vector alone
  (what the policy sees too, minus the image), backing off after a bump: what
  the goal feature buys without any knowledge of walls and doors.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lspe_offline.errors import LspeError
from lspe_offline.robot import VX_LIMITS, WZ_LIMITS

SCRIPTED_PREFIX = "scripted:"


class StillAgent:
    """Commands zero velocity forever."""

    name = "scripted:still"

    def __init__(self, seed: int = 0):
        del seed  # nothing random

    def begin(self, slot: int, env: Any, info: dict[str, Any]) -> None:
        return None

    def act(self, slots, images, goals, states, infos) -> np.ndarray:
        return np.zeros((len(slots), 2), dtype=np.float32)


class RandomAgent:
    """Uniform random commands within the robot's limits, from one seeded generator."""

    name = "scripted:random"

    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)

    def begin(self, slot: int, env: Any, info: dict[str, Any]) -> None:
        return None

    def act(self, slots, images, goals, states, infos) -> np.ndarray:
        low = np.array([VX_LIMITS[0], WZ_LIMITS[0]])
        high = np.array([VX_LIMITS[1], WZ_LIMITS[1]])
        return self.rng.uniform(low, high, size=(len(slots), 2)).astype(np.float32)


class GreedyAgent:
    """Turn toward the goal (robot frame) and drive; after a collision, back off and turn away.

    Uses the goal vector a trained policy sees, plus the bump flag of ``info``
    (a robot feels a bump): a floor for "does the policy learn more than the
    goal direction".
    """

    name = "scripted:greedy"

    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)
        self.backoff: dict[int, tuple[int, float]] = {}

    def begin(self, slot: int, env: Any, info: dict[str, Any]) -> None:
        self.backoff[slot] = (0, 0.0)

    def act(self, slots, images, goals, states, infos) -> np.ndarray:
        from lspe_offline.sim.behaviour import steer

        out = np.zeros((len(slots), 2), dtype=np.float32)
        for k, (slot, goal, info) in enumerate(zip(slots, goals, infos)):
            left, turn = self.backoff.get(slot, (0, 0.0))
            if info.get("collision") and left == 0:
                left, turn = int(self.rng.integers(5, 12)), float(self.rng.choice([-1.0, 1.0]))
            if left > 0:
                out[k] = (-0.3, turn)
                self.backoff[slot] = (left - 1, turn)
                continue
            out[k] = steer(np.zeros(3), np.asarray(goal[:2], dtype=np.float64))
        return out


class OracleAgent:
    """Drives the layout's shortest path from the episode's start to its goal.

    Needs the simulator's layout (``env.unwrapped.layout``), so it works on
    ``LspeNav-v0`` and on any environment that exposes one with a
    ``shortest_path(a, b)`` method.
    """

    name = "scripted:oracle"

    def __init__(self, seed: int = 0) -> None:
        del seed  # nothing random
        self.followers: dict[int, Any] = {}

    def begin(self, slot: int, env: Any, info: dict[str, Any]) -> None:
        from lspe_offline.sim.behaviour import PathFollower

        layout = getattr(env.unwrapped, "layout", None)
        if layout is None or not hasattr(layout, "shortest_path"):
            raise LspeError("policy scripted:oracle: the environment has no layout with "
                            "shortest_path (env.unwrapped.layout); use it on LspeNav-v0")
        pose = np.asarray(info["pose"], dtype=np.float64)
        goal = np.asarray(info["goal"], dtype=np.float64)
        self.followers[slot] = PathFollower(layout.shortest_path(pose[:2], goal[:2]))

    def act(self, slots, images, goals, states, infos) -> np.ndarray:
        out = np.zeros((len(slots), 2), dtype=np.float32)
        for k, (slot, info) in enumerate(zip(slots, infos)):
            out[k] = self.followers[slot].command(np.asarray(info["pose"], dtype=np.float64))
        return out


SCRIPTED = {"oracle": OracleAgent, "still": StillAgent, "random": RandomAgent, "greedy": GreedyAgent}
