"""``lspe-offline simulate``: record Go2-style MCAP bags in the bundled simulator.

``--starts anywhere --layouts 1`` records one building all over (runs set down
in any room, each with its own goal), the recording ``evaluate --protocol
target`` evaluates in.
"""

from __future__ import annotations

import argparse

from lspe_offline_cli.common import add_verb, resolve

from lspe_offline.sim.recorder import SimConfig, simulate


def register(subparsers) -> None:
    p = add_verb(subparsers, "simulate",
                 "record runs of a simulated Go2 in a procedural indoor layout as a ROS 2 MCAP bag "
                 "(--starts anywhere: runs start in any room, each with its own goal)",
                 SimConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    result = simulate(resolve(SimConfig, args))
    cfg = result.config
    print(f"wrote {result.path}: {len(result.runs)} {cfg.level} runs, {result.successes} reached the goal, "
          f"{result.steps} control steps ({result.steps / cfg.cmd_hz:.0f} s of robot time) "
          f"in {result.seconds:.1f} s; config {result.config_path}")
    return 0
