"""``LspeNav-v0``: the simulator as a Gymnasium environment, for closed-loop evaluation.

Observation: the front camera's RGB uint8 (H, W, 3) image. Action: body
velocity ``(vx m/s, wz rad/s)`` in the Go2's limits, held for one control step
(``dt`` = 0.1 s). Reward: the paper's sparse navigation reward, 1 when the
robot comes within ``success_radius`` of the goal (the episode terminates
there), else 0. ``info`` carries the ground truth a policy does not see:
``pose`` (x, y, yaw), ``goal`` (x, y), ``success``, ``collision`` (this step),
``collisions`` (so far), ``layout_seed`` and ``level``. The layout itself is
``env.unwrapped.layout`` (shortest paths for SPL, the floor plan for heatmaps).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from lspe_offline.errors import LspeError
from lspe_offline.robot import VX_LIMITS, WZ_LIMITS
from lspe_offline.sim.appearance import Camera, step_aside
from lspe_offline.sim.layout import Layout, check_level, generate_layout

ENV_ID = "LspeNav-v0"
CONTROL_DT = 0.1
"""Default control step (s): the recorder's 10 Hz command rate."""


class NavEnv(gym.Env):
    """Goal navigation in a procedurally generated MiniWorld layout with Go2-like kinematics."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, level: str = "easy", layout_seed: int = 0, width: int = 64, height: int = 64,
                 dt: float = CONTROL_DT, max_episode_steps: int = 600, success_radius: float = 0.5,
                 render_mode: str | None = None):
        self.level = check_level(level)
        self.layout_seed = int(layout_seed)
        if not (16 <= width <= 640 and 16 <= height <= 480):
            raise LspeError(f"width/height: camera resolution {width}x{height} is outside 16x16..640x480")
        self.width, self.height = int(width), int(height)
        self.dt = float(dt)
        self.max_episode_steps = int(max_episode_steps)
        self.success_radius = float(success_radius)
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Box(0, 255, (self.height, self.width, 3), np.uint8)
        self.action_space = gym.spaces.Box(np.array([VX_LIMITS[0], WZ_LIMITS[0]], np.float32),
                                           np.array([VX_LIMITS[1], WZ_LIMITS[1]], np.float32))
        self.layout: Layout | None = None
        self.world = None
        self.pose = np.zeros(3)
        self.goal = np.zeros(2)
        self.steps = 0
        self.collisions = 0
        self._obs: np.ndarray | None = None
        self.day = None
        self.camera = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``options`` may name ``level``, ``layout_seed``, override ``start`` /
        ``goal``, and give the ``day`` (a :class:`~lspe_offline.sim.appearance.Day`; None or absent: the
        layout as generated, the default light, nobody about)."""
        super().reset(seed=seed)
        options = dict(options or {})
        level = check_level(options.get("level", self.level), "options['level']")
        layout_seed = int(options.get("layout_seed", self.layout_seed))
        if self.layout is None or (self.layout.level, self.layout.seed) != (level, layout_seed):
            self.layout = generate_layout(level, layout_seed)
            self._load_world()
        self.level, self.layout_seed = level, layout_seed
        self.pose = np.array(options.get("start", self.layout.start), dtype=np.float64)
        self.goal = np.array(options.get("goal", self.layout.goal), dtype=np.float64)
        if self.pose.shape != (3,) or self.goal.shape != (2,):
            raise LspeError("options: 'start' must be (x, y, yaw) and 'goal' (x, y)")
        self.steps = 0
        self.collisions = 0
        self.day = options.get("day")
        self.world.set_day(self.day)
        self.camera = Camera(self.day) if self.day is not None else None
        self._obs = self._render(0.0)
        return self._obs, self._info(False, False)

    def step(self, action: Any):
        if self.world is None:
            raise LspeError(f"{ENV_ID}: step() before reset()")
        if self.day is not None and self.day.people and self.day.solid_people:
            # People walk on (waiting while their next step would touch the robot), then the robot moves.
            for w in self.day.people:
                w.advance(self.dt, self.pose)
            self.world.place_people([w.position for w in self.day.people],
                                    [w.heading() for w in self.day.people])
        move = self.world.drive(self.pose, np.asarray(action, dtype=np.float64).reshape(2), self.dt)
        self.pose = move.end
        self.steps += 1
        self.collisions += int(move.collided)
        success = self.goal_distance() < self.success_radius
        truncated = not success and self.steps >= self.max_episode_steps
        self._obs = self._render(float(move.cmd[1]))
        return self._obs, 1.0 if success else 0.0, success, truncated, self._info(success, move.collided)

    def _render(self, yaw_rate: float) -> np.ndarray:
        if self.day is not None and self.day.people and not self.day.solid_people:
            # A recorded-like day's people make way for the robot, as they did for the operator's.
            self.world.place_people([step_aside(w.at_time(self.steps * self.dt), self.pose)
                                     for w in self.day.people], [w.heading() for w in self.day.people])
        rgb = self.world.render_at(self.pose)
        return rgb if self.camera is None else self.camera(rgb, yaw_rate)

    def render(self) -> np.ndarray | None:
        return self._obs if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        if self.world is not None:
            self.world.close()

    def goal_distance(self) -> float:
        return math.hypot(self.pose[0] - self.goal[0], self.pose[1] - self.goal[1])

    def _load_world(self) -> None:
        if self.world is None:
            from lspe_offline.sim.world import LayoutWorld  # opens a GL context; only when needed

            self.world = LayoutWorld(self.layout, self.width, self.height)
        else:
            self.world.load(self.layout)

    def _info(self, success: bool, collision: bool) -> dict[str, Any]:
        return {
            "pose": self.pose.astype(np.float32),
            "goal": self.goal.astype(np.float32),
            "success": bool(success),
            "collision": bool(collision),
            "collisions": self.collisions,
            "layout_seed": self.layout_seed,
            "level": self.level,
        }


def register() -> None:
    """Make ``gymnasium.make("LspeNav-v0", level=..., layout_seed=...)`` work (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="lspe_offline.sim.env:NavEnv")
