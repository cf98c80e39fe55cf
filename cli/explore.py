"""``lspe-offline explore``: the simulated robot records its own building, exploring with the ERF."""

from __future__ import annotations

import argparse

HELP = ("let the simulated Go2 record a building by itself, for --minutes of robot time in runs of "
        "--run-seconds, driven by the ERF (or RND, ICM, a random walk, noisy goal seeking); --out is a "
        "folder of bags a second call continues")
CONFIG = "lspe_offline.explore.session:ExploreConfig"


def output_spec(cfg=None):
    """A folder of run_NNNN.mcap bags, explore.json and config.yaml, continued by the next call."""
    from lspe_offline.explore.session import LEDGER, ExploreConfig
    from lspe_offline.outputs import OutputSpec

    return OutputSpec("explore", marker="config.yaml", config=ExploreConfig, resumable=True,
                      known=("config.yaml", LEDGER, "run_*.mcap"))


def run(cfg, args: argparse.Namespace) -> int:
    from lspe_offline.explore.session import describe, explore

    result = explore(cfg)
    print(describe(result))
    return 130 if result.interrupted else 0
