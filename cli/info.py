"""``lspe-offline info PATH``: a bag's topics, rates, gaps and episodes, or a LeRobot dataset's contents."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "summarise an MCAP file, a ROS 2 bag directory or a LeRobot dataset"


def register(subparsers) -> None:
    p = subparsers.add_parser("info", help=HELP,
                              description="A bag: each topic with its type, count, mean rate and largest "
                                          "gap; the time span; the episodes the bag can see. A LeRobot "
                                          "dataset: episodes, frames, features, camera, reward, and what "
                                          "pretrain / relabel / train-policy can do with it.")
    p.add_argument("bag", type=Path, help="an .mcap file, a ROS 2 bag directory or a LeRobot dataset root")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--gap", type=float, default=2.0, help="seconds of silence that split episodes")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lspe_offline.data.sources import is_lerobot_root

    if is_lerobot_root(args.bag):
        from lspe_offline.data.dataset_info import dataset_info

        info = dataset_info(args.bag)
    else:
        from lspe_offline.bags.info import bag_info

        info = bag_info(args.bag, gap_threshold_s=args.gap)
    print(json.dumps(info.to_dict(), indent=2) if args.json else info.format())
    return 0
