"""``lspe-offline replay --data D [--checkpoint C] [--policy P] (--out run.rrd | --spawn)``."""

from __future__ import annotations

import argparse
import shlex

from lspe_offline_cli.common import add_verb, claim_output, resolve

HELP = ("replay a bag or dataset in Rerun, with the model's latent views, uncertainty, exploration reward "
        "and the policy's actions")
#: How a Rerun recording file starts.
RRD_MAGIC = b"RRF"


def register(subparsers) -> None:
    from lspe_offline.replay.replay import ReplayConfig

    p = add_verb(subparsers, "replay", HELP, ReplayConfig, overwrite=True)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lspe_offline.outputs import OutputSpec
    from lspe_offline.replay.replay import ReplayConfig, replay

    cfg = resolve(ReplayConfig, args)
    if cfg.out is not None and cfg.out.suffix == ".rrd":  # the other mistakes are replay's to name
        claim_output(cfg.out, OutputSpec("replay", magic=RRD_MAGIC), args)
    out = replay(cfg)
    if out is not None:  # replay has logged what it wrote
        print(out)
        print(f"open it with: rerun {shlex.quote(str(out))}")
    return 0
