"""``lspe-offline replay --data D [--checkpoint C] [--policy P] (--out run.rrd | --spawn)``."""

from __future__ import annotations

import argparse
import shlex

HELP = ("replay a bag or dataset in Rerun, with the model's latent views, uncertainty, exploration reward "
        "and the policy's actions")
CONFIG = "lspe_offline.replay.replay:ReplayConfig"
#: How a Rerun recording file starts.
RRD_MAGIC = b"RRF"


def output_spec(cfg):
    """A Rerun recording file; nothing to claim for --spawn."""
    from lspe_offline.outputs import OutputSpec

    return OutputSpec("replay", magic=RRD_MAGIC, suffixes=(".rrd",)) if cfg.out is not None else None


def run(cfg, args: argparse.Namespace) -> int:
    from lspe_offline.replay.replay import replay

    out = replay(cfg)
    if out is not None:  # replay has logged what it wrote
        print(out)
        print(f"open it with: rerun {shlex.quote(str(out))}")
    return 0
