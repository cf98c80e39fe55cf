"""Scratch (issue #22): the scripted shortest-path follower on hard's changed and same days, on each
building's benchmark pairs: how much do the changed day's people cost a driver that ignores them?

    PYTHONPATH=. python bench/results/people-oracle-2026-12-24/shortest_path_days.py <benchmark folder>
"""

import dataclasses
import json
import sys
from pathlib import Path

from lspe_offline.benchmark import BenchmarkConfig
from lspe_offline.config import from_dict, load_yaml
from lspe_offline.evaluation.agents import load_agent
from lspe_offline.evaluation.rollout import rollout
from lspe_offline.pipeline import evaluate_config

bench = Path(sys.argv[1])
cfg = from_dict(BenchmarkConfig, load_yaml(bench / "config.yaml"), "config.yaml")
for seed in [0, 1, 2, 3, 4]:
    root = bench / "hard" / f"seed-{seed}"
    for day in ["changed", "same"]:
        ecfg = dataclasses.replace(evaluate_config(cfg, root, "hard", seed), policy="scripted:oracle",
                                   deploy_day=day, progress=False, image_size=64)
        s = rollout(ecfg, load_agent("scripted:oracle", seed)).summary
        print(json.dumps({"seed": seed, "day": day, "success": s["success_rate"],
                          "collision_rate": s["collision_rate"]}), flush=True)
