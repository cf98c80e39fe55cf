"""``lspe-offline simulate``: record Go2-style MCAP bags in the bundled simulator.

``--starts anywhere --layouts 1`` records one building all over (runs set down
in any room, each with its own goal), the recording ``evaluate --protocol
target`` evaluates in.
"""

from __future__ import annotations

import argparse

HELP = ("record runs of a simulated Go2 in a procedural indoor layout as a ROS 2 MCAP bag (--starts "
        "anywhere: runs start in any room, each with its own goal)")
CONFIG = "lspe_offline.sim.recorder:SimConfig"
#: How an MCAP file starts.
MCAP_MAGIC = b"\x89MCAP"


def output_spec(cfg):
    """A .mcap file, or a ros2 bag directory (metadata.yaml, <name>_0.mcap, config.yaml)."""
    from lspe_offline.outputs import OutputSpec
    from lspe_offline.sim.recorder import SimConfig

    if cfg.out.suffix == ".mcap":
        return OutputSpec("simulate", magic=MCAP_MAGIC, suffixes=(".mcap",))
    return OutputSpec("simulate", marker="config.yaml", config=SimConfig, atomic=True,
                      known=("metadata.yaml", "*.mcap", "config.yaml"))


def run(cfg, args: argparse.Namespace) -> int:
    from lspe_offline.sim.recorder import simulate

    result = simulate(cfg)
    cfg = result.config
    print(f"wrote {result.path}: {len(result.runs)} {cfg.level} runs, {result.successes} reached the goal, "
          f"{result.steps} control steps ({result.steps / cfg.cmd_hz:.0f} s of robot time) "
          f"in {result.seconds:.1f} s; config {result.config_path}")
    return 0
