"""``lspe-offline replay --data D [--checkpoint C] [--policy P] (--out run.rrd | --spawn)``."""

from __future__ import annotations

import argparse

from lspe_offline_cli.common import add_verb, resolve

from lspe_offline.replay.replay import ReplayConfig, replay


def register(subparsers) -> None:
    p = add_verb(subparsers, "replay",
                 "replay a bag or dataset in Rerun, with the model's latent views, uncertainty, "
                 "exploration reward and the policy's actions", ReplayConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = replay(resolve(ReplayConfig, args))
    if out is not None:
        print(out)
    return 0
