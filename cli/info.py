"""``lspe-offline info BAG``: topics, rates, gaps and episodes of an MCAP bag."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lspe_offline.bags.info import bag_info


def register(subparsers) -> None:
    p = subparsers.add_parser("info", help="summarise an MCAP file or ROS 2 bag directory",
                              description="Each topic with its type, count, mean rate and largest "
                                          "gap; the time span; the episodes the bag can see.")
    p.add_argument("bag", type=Path, help="an .mcap file or a ROS 2 bag directory")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--gap", type=float, default=2.0, help="seconds of silence that split episodes")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    info = bag_info(args.bag, gap_threshold_s=args.gap)
    print(json.dumps(info.to_dict(), indent=2) if args.json else info.format())
    return 0
