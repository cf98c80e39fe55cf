"""``lspe-offline export``: a trained policy folder → a TorchScript, torch.export or ONNX file."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lspe_offline.policy.export import export_policy


def register(subparsers) -> None:
    p = subparsers.add_parser("export", help="export a policy folder to TorchScript, torch.export or ONNX",
                              description="Write <train-policy out>/policy as one TorchScript file "
                                          "(torch.export for an --out ending in .pt2, ONNX for .onnx): "
                                          "(image uint8 "
                                          "[B,H,W,3], goal [B,2], state [B,2], command [B,2]) -> "
                                          "actions [B,2], checked against Policy.act.")
    p.add_argument("--policy", type=Path, required=True,
                   help="policy folder (<train-policy out>/policy, or the train-policy out itself)")
    p.add_argument("--out", "-o", type=Path, required=True,
                   help="output file: policy.pt (TorchScript), policy.pt2 (torch.export) or policy.onnx")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    print(json.dumps(export_policy(args.policy, args.out), indent=2))
    return 0
