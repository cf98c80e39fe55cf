"""``lspe-offline info PATH``: a bag's topics, rates, gaps and episodes, or a LeRobot dataset's contents."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "summarise an MCAP file, a ROS 2 bag directory or a LeRobot dataset"
DESCRIPTION = ("A bag: each topic with its type, count, mean rate and largest gap; the time span; the "
               "episodes the bag can see. A LeRobot dataset: episodes, frames, features, camera, reward, "
               "and what pretrain / relabel / train-policy can do with it.")
CONFIG = "lspe_offline.bags.info:InfoConfig"
JSON = "print JSON instead of a table"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=Path, help="an .mcap file, a ROS 2 bag directory or a LeRobot dataset root")


def run(cfg, args: argparse.Namespace) -> int:
    from lspe_offline.data.sources import is_lerobot_root

    if is_lerobot_root(args.bag):
        from lspe_offline.data.dataset_info import dataset_info

        info = dataset_info(args.bag)
    else:
        from lspe_offline.bags.info import bag_info

        info = bag_info(args.bag, gap_threshold_s=cfg.gap)
    print(json.dumps(info.to_dict(), indent=2) if args.json else info.format())
    return 0
