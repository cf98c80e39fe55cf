"""``lspe-offline evaluate --policy P --level L``: closed-loop metrics, heatmap, path map and frames.

``--protocol target --layouts-of BAG`` evaluates in the building the bag was
recorded in, from new start/goal pairs (the paper's real-robot protocol);
the default ``heldout`` protocol drives in new layouts.
"""

from __future__ import annotations

import argparse

HELP = ("Drive a policy (or scripted:oracle|greedy|still|random) in closed loop on held-out layouts (or, "
        "--layouts-of BAG, those a simulated bag was recorded in; with --protocol target, from new "
        "start/goal pairs in that recorded building): success rate (also by doors between start and "
        "goal), SPL, steps to goal, collisions, coverage; writes metrics.json, heatmap.png, paths.png "
        "and frames.png.")
CONFIG = "lspe_offline.evaluation.rollout:EvaluateConfig"
REQUIRED = {"policy": "a trained policy folder (<train-policy out>/policy) or a scripted reference, "
                      "scripted:oracle|greedy|random|still"}


def output_spec(cfg=None):
    from lspe_offline.evaluation import rollout
    from lspe_offline.outputs import OutputSpec

    return OutputSpec("evaluate", marker="config.yaml", config=rollout.EvaluateConfig,
                      known=("config.yaml", rollout.METRICS_JSON, rollout.HEATMAP_PNG, rollout.PATHS_PNG,
                             rollout.FRAMES_PNG, rollout.TRAJECTORIES_NPZ))


def run(cfg, args: argparse.Namespace) -> int:
    from lspe_offline.evaluation.rollout import evaluate, metrics_table

    evaluation, paths = evaluate(cfg)
    where = cfg.env or f"LspeNav-v0 {cfg.level}"
    if cfg.protocol == "target":
        which = f"target-protocol episodes (new start/goal pairs in the building of {cfg.layouts_of})"
    else:
        which = f"episodes in the layouts of {cfg.layouts_of}" if cfg.layouts_of else "held-out episodes"
    print(metrics_table(evaluation, f"{cfg.policy} on {where}, {len(evaluation.episodes)} {which}"))
    for name, path in paths.items():
        print(f"{name:<12}  {path}")
    return 0
