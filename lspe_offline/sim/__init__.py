"""The bundled simulator: procedural layouts, a MiniWorld world with Go2-like kinematics, and a bag recorder.

``simulate(SimConfig(...))`` records Go2-style ROS 2 MCAP bags and returns the
ground truth of every run; ``gymnasium.make("LspeNav-v0", level=..., layout_seed=...)``
is the same world as an environment for closed-loop evaluation. Importing this
package opens no GL context: the renderer starts when a world is first made.
"""

from lspe_offline.sim.env import ENV_ID, NavEnv, register
from lspe_offline.sim.layout import LEVELS, Layout, generate_layout
from lspe_offline.sim.recorder import RunTruth, SimConfig, SimResult, simulate

register()

__all__ = ["ENV_ID", "LEVELS", "Layout", "NavEnv", "RunTruth", "SimConfig", "SimResult",
           "generate_layout", "simulate"]
