"""``lspe-offline probe --checkpoint C --data D``: is a trained representation alive, and does it know
the pose?"""

from __future__ import annotations

import argparse
import json

from lspe_offline_cli.common import add_verb, resolve

HELP = ("effective rank, latent std and a held-out linear (x, y) pose probe of an LSPE checkpoint on a "
        "dataset, beside the same architecture untrained")


def register(subparsers) -> None:
    from lspe_offline.model.diagnostics import ProbeConfig

    p = add_verb(subparsers, "probe", HELP, ProbeConfig,
                 required={"checkpoint": "an LSPE checkpoint folder (<pretrain out>/checkpoint)",
                           "data": "an MCAP file, a bag folder or a LeRobot dataset to probe on"})
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lspe_offline.model.diagnostics import ProbeConfig, format_report, run_probe

    report, path = run_probe(resolve(ProbeConfig, args))
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    print(f"wrote {path}")
    return 0
