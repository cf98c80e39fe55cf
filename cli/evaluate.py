"""``lspe-offline evaluate --policy P --level L``: closed-loop metrics, heatmap and frames."""

from __future__ import annotations

import argparse

from lspe_offline_cli.common import add_verb, resolve

from lspe_offline.evaluation.rollout import EvaluateConfig, evaluate, metrics_table


def register(subparsers) -> None:
    p = add_verb(subparsers, "evaluate",
                 "Drive a policy (or scripted:oracle|greedy|still|random) in closed loop on held-out "
                 "layouts (or, --layouts-of BAG, those a simulated bag was recorded in): success "
                 "rate, SPL, steps to goal, collisions, coverage; writes "
                 "metrics.json, heatmap.png and frames.png.", EvaluateConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = resolve(EvaluateConfig, args)
    evaluation, paths = evaluate(cfg)
    where = cfg.env or f"LspeNav-v0 {cfg.level}"
    which = f"in the layouts of {cfg.layouts_of}" if cfg.layouts_of else "held-out"
    print(metrics_table(evaluation, f"{cfg.policy} on {where}, {len(evaluation.episodes)} {which} episodes"))
    for name, path in paths.items():
        print(f"{name:<12}  {path}")
    return 0
