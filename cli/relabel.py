"""``lspe-offline relabel``: add an exploration bonus to a dataset's rewards (r' = r + β·F̃)."""

from __future__ import annotations

import argparse
import json

HELP = ("Score every transition with an exploration bonus (LSPE's ERF, RND, ICM or none) and write "
        "rewards.parquet / rewards.npz / relabel.json")
CONFIG = "lspe_offline.rewards.relabel:RelabelConfig"
REQUIRED = {"data": "the MCAP bag, bag directory or LeRobot dataset to relabel"}
JSON = "print the summary as JSON"
SUMMARY_KEYS = ("bonus", "beta", "normaliser", "direction", "rows", "bonus_normalised_mean", "seconds",
                "diagnostics")


def output_spec(cfg=None):
    from lspe_offline.outputs import OutputSpec
    from lspe_offline.rewards.relabel import RELABEL_JSON, REWARDS_NPZ, REWARDS_PARQUET

    return OutputSpec("relabel", marker=RELABEL_JSON, atomic=True,
                      known=(REWARDS_PARQUET, REWARDS_NPZ, RELABEL_JSON, "config.yaml"))


def run(cfg, args: argparse.Namespace) -> int:
    from lspe_offline.rewards.relabel import relabel

    meta = relabel(cfg).meta
    if args.json:
        print(json.dumps({k: meta[k] for k in SUMMARY_KEYS}, indent=2))
        return 0
    how = "no bonus (the task reward alone)" if meta["bonus"] == "none" else (
        f"the {meta['bonus']} bonus, β {meta['beta']:g} (normalised bonus mean "
        f"{meta['bonus_normalised_mean']:.3f}, max {meta['bonus_normalised_max']:.3f})")
    print(f"relabelled {meta['rows']} frames of {cfg.data} with {how} in {meta['seconds']:.1f} s")
    print(f"rewards     {cfg.out}  (train-policy --rewards {cfg.out}; diagnostics in relabel.json)")
    return 0
