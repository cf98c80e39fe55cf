"""``lspe-offline train-policy``: IQL on frozen LSPE features and relabelled rewards."""

from __future__ import annotations

import argparse
import json

from lspe_offline_cli.common import add_verb, resolve
from lspe_offline.policy.train import PolicyTrainConfig, train_policy


def register(subparsers) -> None:
    p = add_verb(subparsers, "train-policy",
                 "Train an IQL policy offline on [u ; goal ; state] features; writes a deployable "
                 "policy to <out>/policy", PolicyTrainConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    result = train_policy(resolve(PolicyTrainConfig, args))
    print(json.dumps({k: result[k] for k in ("start_value_first", "start_value_last",
                                             "transitions", "updates_per_second")}, indent=2))
    return 0
