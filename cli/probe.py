"""``lspe-offline probe --checkpoint C --data D``: is a trained representation alive, and does it know
the pose?"""

from __future__ import annotations

import argparse
import json

from lspe_offline_cli.common import add_verb, resolve

from lspe_offline.model.diagnostics import ProbeConfig, format_report, run_probe


def register(subparsers) -> None:
    p = add_verb(subparsers, "probe",
                 "effective rank, latent std and a held-out linear (x, y) pose probe of an LSPE "
                 "checkpoint on a dataset, beside the same architecture untrained", ProbeConfig)
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    report, path = run_probe(resolve(ProbeConfig, args))
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    print(f"wrote {path}")
    return 0
