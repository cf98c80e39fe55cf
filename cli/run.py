"""``lspe-offline run``: one method end to end on the bundled simulator (default LSPE, a few minutes)."""

from __future__ import annotations

import argparse

HELP = ("Simulate bags, convert, pretrain, relabel, train the policy and evaluate it in closed loop, for "
        "one method, beside a scripted reference (greedy) on the same pairs; finished steps under --out "
        "are reused.")


CONFIG = "lspe_offline.pipeline:PipelineConfig"


def output_spec(cfg=None):
    """A run folder: its own config.yaml and run.json, the shared steps and one folder per method."""
    from lspe_offline.outputs import OutputSpec
    from lspe_offline.pipeline import METHODS, PipelineConfig

    return OutputSpec("run", marker="config.yaml", config=PipelineConfig, resumable=True,
                      known=("config.yaml", "run.json", "sim", "convert", "cache", "pretrain-*", "reference",
                             *METHODS))


def run(cfg, args: argparse.Namespace) -> int:
    from lspe_offline.evaluation.metrics import format_table
    from lspe_offline.pipeline import REFERENCES, run_pipeline

    result = run_pipeline(cfg)
    row = result["methods"][cfg.method]
    where = ("new start/goal pairs in the recorded building" if cfg.protocol == "target"
             else "held-out layouts")
    print(format_table(row["summary"], f"{row['label']} ({row['learner']} learner) on {cfg.level} "
                                       f"(seed {cfg.seed}), {where}, {result['seconds']:.0f} s"))
    for point in row["curve"]:
        print(f"  after {point['step']:>6} policy updates: success {point['success_rate']:.2f}")
    for name, summary in result["references"].items():
        print(f"  {REFERENCES[name]} on the same {summary['episodes']} pairs: success "
              f"{summary['success_rate']:.2f}, collisions on {100 * summary['collision_rate']:.1f} % of "
              f"steps ({row['label']}: {row['summary']['success_rate']:.2f}, "
              f"{100 * row['summary']['collision_rate']:.1f} %)")
    if row.get("train_layouts"):
        print(f"  in its {cfg.train_layout_episodes} training-layout episodes (sanity row): success "
              f"{row['train_layouts']['success_rate']:.2f}")
    print(f"policy      {row['policy']}")
    print(f"evaluation  {row['evaluation']}")
    if cfg.eval_episodes < 50:
        print(f"({cfg.eval_episodes} episodes of one seed: a smoke test, not a measurement; "
              f"`lspe-offline benchmark --config bench/configs/quick.yaml` (about 10 min) or target.yaml "
              f"runs the comparison over seeds with scripted references; README, 'Results')")
    return 0
