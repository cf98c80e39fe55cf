"""``lspe-offline train-policy``: IQL on frozen LSPE features and relabelled rewards."""

from __future__ import annotations

import argparse
import json

HELP = ("Train an IQL policy offline on [u ; goal ; state] features; writes a deployable policy to "
        "<out>/policy")
CONFIG = "lspe_offline.policy.train:PolicyTrainConfig"
REQUIRED = {"data": "the MCAP bag, bag directory or LeRobot dataset to train on"}
JSON = "print the summary as JSON"
SUMMARY_KEYS = ("start_value_first", "start_value_last", "transitions", "updates_per_second")


def output_spec(cfg=None):
    from lspe_offline.outputs import OutputSpec
    from lspe_offline.policy.train import PolicyTrainConfig

    return OutputSpec("train-policy", marker="config.yaml", config=PolicyTrainConfig,
                      known=("config.yaml", "checkpoint", "policy", "tb", "metrics.json", "map.json", "map.png"))


def run(cfg, args: argparse.Namespace) -> int:
    from lspe_offline.policy.train import train_policy

    result = train_policy(cfg)
    if args.json:
        print(json.dumps({k: result[k] for k in SUMMARY_KEYS}, indent=2))
        return 0
    rate = result.get("updates_per_second")
    speed = f" ({rate:.0f} updates/s)" if rate else ""
    print(f"trained a policy ({cfg.learner} learner) for {cfg.steps} updates on {result['transitions']} "
          f"transitions{speed}; start-state value {result['start_value_first']:.3f} -> "
          f"{result['start_value_last']:.3f}")
    if result.get("map"):
        from lspe_offline.policy.place_map import MAP_PNG, describe

        print(describe(result["map"]))
        if (cfg.out / MAP_PNG).is_file():
            print(f"map         {cfg.out / MAP_PNG}")
    print(f"policy      {cfg.out / 'policy'}  (evaluate --policy {cfg.out / 'policy'})")
    print(f"metrics     {cfg.out / 'metrics.json'}")
    return 0
