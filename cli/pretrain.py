"""``lspe-offline pretrain --data PATH``: train the LSPE encoder and D-SPN on recorded runs."""

from __future__ import annotations

import argparse

from lspe_offline_cli.common import add_verb, resolve

from lspe_offline.model.diagnostics import format_report
from lspe_offline.model.pretrain import PretrainConfig, pretrain


def register(subparsers) -> None:
    p = add_verb(subparsers, "pretrain",
                 "train the LSPE encoder (temporal-aware bisimulation, Eq. 7) and the D-SPN "
                 "(Eq. 5) on an MCAP file, a bag folder or a LeRobot dataset",
                 PretrainConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    result = pretrain(resolve(PretrainConfig, args))
    for name, (start, end) in result.loss_summary().items():
        print(f"{name:28s} {start:10.4f} -> {end:10.4f}")
    if result.diagnostics:
        print(format_report(result.diagnostics))
    print(f"checkpoint: {result.checkpoint} ({result.steps} steps, "
          f"{result.steps_per_second:.2f} steps/s)")
    return 0
