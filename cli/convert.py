"""``lspe-offline convert BAG... --out DIR``: ROS 2 bags to a LeRobot v3 dataset."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lspe_offline.errors import LspeError

HELP = ("convert MCAP bags (files, ros2 bag directories, or folders of them) into a LeRobot v3 dataset, "
        "aligned at a fixed fps, split into episodes, with rewards")
DESCRIPTION = (HELP + ". Many bags: --workers N converts contiguous shards of them in N processes "
               "(datatrove) and merges them into the dataset one process would make; --executor slurm "
               "--slurm-partition P (from a login node) submits the shards as an array job and the merge "
               "as a job after it, --executor ray runs them on a Ray cluster. A failed or killed run keeps "
               "its finished shards in --staging (default .OUT.staging beside --out): the same command "
               "again converts only the rest.")
CONFIG = "lspe_offline.data.convert:ConvertConfig"
JSON = "print the conversion report as JSON"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bags", type=Path, nargs="+", metavar="BAG", help="an .mcap file, bag dir or folder")


def run(cfg, args: argparse.Namespace) -> int:
    from lspe_offline.data.convert import convert

    if cfg.out is None:
        raise LspeError("convert needs an output folder (--out DIR)")
    report = convert(args.bags, cfg.out, cfg)
    print(json.dumps(report.to_dict(), indent=2) if args.json else report.format())
    for warning in report.warnings:
        print(f"warning: {warning}")
    return 0
