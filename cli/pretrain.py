"""``lspe-offline pretrain --data PATH``: train the LSPE encoder and D-SPN on recorded runs."""

from __future__ import annotations

import argparse

HELP = ("train the LSPE encoder (temporal-aware bisimulation, Eq. 7) and the D-SPN (Eq. 5) on an MCAP "
        "file, a bag folder or a LeRobot dataset")
DESCRIPTION = (HELP + ". Time: the default 5,000 steps take about 11 min on an idle 2-core CPU at "
               "64x64, and much longer on a shared machine, where --threads 1 helps (5.5 against 2.8 "
               "steps/s measured); --steps 500 is a quick look. An existing --out is never replaced "
               "silently: pass --resume to continue it or --overwrite to start again.")


CONFIG = "lspe_offline.model.pretrain:PretrainConfig"
REQUIRED = {"data": "an MCAP file, a bag folder or a LeRobot dataset to train on"}


def output_spec(cfg=None):
    from lspe_offline.model.pretrain import CHECKPOINT_DIR, DIAGNOSTICS_JSON, PretrainConfig
    from lspe_offline.outputs import OutputSpec

    return OutputSpec("pretrain", marker="config.yaml", config=PretrainConfig,
                      known=("config.yaml", CHECKPOINT_DIR, "tensorboard", DIAGNOSTICS_JSON))


def run(cfg, args: argparse.Namespace) -> int:
    from lspe_offline.model.diagnostics import format_report
    from lspe_offline.model.pretrain import pretrain

    result = pretrain(cfg)
    for name, (start, end) in result.loss_summary().items():
        print(f"{name:28s} {start:10.4f} -> {end:10.4f}")
    if result.diagnostics:
        print(format_report(result.diagnostics))
    print(f"checkpoint: {result.checkpoint} ({result.steps} steps, "
          f"{result.steps_per_second:.2f} steps/s)")
    return 0
