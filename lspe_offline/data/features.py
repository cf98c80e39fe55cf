"""The names and shapes of the dataset features every stage agrees on.

A converted dataset is a LeRobot v3 dataset with these features (LeRobot's own
``next.reward`` / ``next.done`` convention for rewards). Any other LeRobot
dataset works for training if it has an image feature, ``action`` and a reward;
:mod:`lspe_offline.data.cache` maps its keys onto these.
"""

IMAGE = "observation.image"
"""RGB camera frame, uint8 (H, W, 3), stored as video."""
STATE = "observation.state"
"""Proprioception: body velocity from odometry, float32 (2,) = (vx m/s, wz rad/s)."""
GOAL = "observation.goal"
"""Goal in the robot's frame, float32 (2,) = (forward m, left m)."""
POSE = "observation.pose"
"""Odometry pose in the world/odom frame, float32 (3,) = (x m, y m, yaw rad)."""
TRUTH = "truth.pose"
"""Ground-truth pose in the world frame, float32 (3,) = (x m, y m, yaw rad): only in datasets of bags
with a ``truth`` topic (the simulator's), for measurement (a map's ATE) and the privileged diagnostics;
no policy reads it."""
ACTION = "action"
"""Velocity command held at the frame, float32 (2,) = (vx m/s, wz rad/s)."""
REWARD = "next.reward"
"""Sparse task reward of the transition t -> t+1, float32 (1,)."""
DONE = "next.done"
"""True on the last frame of an episode, bool (1,)."""
SUCCESS = "next.success"
"""True when the transition reaches the goal, bool (1,)."""

STATE_NAMES = ["vx", "wz"]
GOAL_NAMES = ["goal_forward", "goal_left"]
POSE_NAMES = ["x", "y", "yaw"]
ACTION_NAMES = ["vx", "wz"]


def state_matches_action(state_width: int, action_width: int) -> bool:
    """Whether a dataset's state can be set against its actions: the same size, a body velocity as
    :data:`STATE` is here (another robot's state may hold anything)."""
    return state_width == action_width
