"""``lspe-offline relabel``: add an exploration bonus to a dataset's rewards (r' = r + β·F̃)."""

from __future__ import annotations

import argparse
import json

from lspe_offline_cli.common import add_verb, resolve
from lspe_offline.rewards.relabel import RelabelConfig, relabel


def register(subparsers) -> None:
    p = add_verb(subparsers, "relabel",
                 "Score every transition with an exploration bonus (LSPE's ERF, RND, ICM or none) "
                 "and write rewards.parquet / rewards.npz / relabel.json", RelabelConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    result = relabel(resolve(RelabelConfig, args))
    summary = {k: result.meta[k] for k in ("bonus", "beta", "normaliser", "direction", "rows",
                                           "bonus_normalised_mean", "seconds", "diagnostics")}
    print(json.dumps(summary, indent=2))
    return 0
