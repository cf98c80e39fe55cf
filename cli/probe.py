"""``lspe-offline probe --checkpoint C --data D``: is a trained representation alive, and does it know
the pose?"""

from __future__ import annotations

import argparse
import json

HELP = ("effective rank, latent std and a held-out linear (x, y) pose probe of an LSPE checkpoint on a "
        "dataset, beside the same architecture untrained")


CONFIG = "lspe_offline.model.diagnostics:ProbeConfig"
REQUIRED = {"checkpoint": "an LSPE checkpoint folder (<pretrain out>/checkpoint)",
            "data": "an MCAP file, a bag folder or a LeRobot dataset to probe on"}
JSON = "print the report as JSON"


def run(cfg, args: argparse.Namespace) -> int:
    from lspe_offline.model.diagnostics import format_report, run_probe

    report, path = run_probe(cfg)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    print(f"wrote {path}")
    return 0
