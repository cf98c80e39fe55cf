"""``lspe-offline map --data BAG --checkpoint C``: the map a graph policy would be built on, alone."""

from __future__ import annotations

import argparse
import json

HELP = ("build the map of a bag or dataset from its drifting odometry and loop closures found by the "
        "checkpoint's latent (a GTSAM pose graph); writes map.png and map.json")
CONFIG = "lspe_offline.policy.place_map:MapBuildConfig"
REQUIRED = {"data": "the MCAP bag, bag directory or LeRobot dataset to map",
            "checkpoint": "an LSPE checkpoint folder (<pretrain out>/checkpoint): place recognition compares "
                          "its latent"}
JSON = "print the map's report as JSON"


def output_spec(cfg=None):
    from lspe_offline.outputs import OutputSpec
    from lspe_offline.policy.place_map import MAP_JSON, MAP_PNG, MapBuildConfig

    return OutputSpec("map", marker="config.yaml", config=MapBuildConfig,
                      known=("config.yaml", MAP_JSON, MAP_PNG))


def run(cfg, args: argparse.Namespace) -> int:
    from lspe_offline.policy.place_map import describe, map_recording

    built, paths = map_recording(cfg)
    if args.json:
        print(json.dumps(built.report, indent=2))
        return 0
    print(describe(built.report))
    for name, path in paths.items():
        print(f"{name:<11} {path}")
    return 0
