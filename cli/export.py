"""``lspe-offline export``: a trained policy folder → a TorchScript, torch.export or ONNX file."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lspe_offline_cli.common import add_overwrite_flag, claim_output

HELP = "export a policy folder to TorchScript, torch.export or ONNX"
#: How each format's file starts (TorchScript and torch.export write zip archives; ONNX a protobuf
#: whose first field is ir_version).
MAGIC = {".onnx": b"\x08", ".pt2": b"PK"}


def register(subparsers) -> None:
    p = subparsers.add_parser("export", help=HELP,
                              description="Write <train-policy out>/policy as one TorchScript file "
                                          "(torch.export for an --out ending in .pt2, ONNX for .onnx): "
                                          "(image uint8 [B,H,W,3], goal [B,2], state [B,2], "
                                          "command [B,2], memory [B,5]) -> (actions [B,2], next memory "
                                          "[B,5]), checked against Policy.act.")
    p.add_argument("--policy", type=Path, required=True,
                   help="policy folder (<train-policy out>/policy, or the train-policy out itself)")
    p.add_argument("--out", "-o", type=Path, required=True,
                   help="output file: policy.pt (TorchScript), policy.pt2 (torch.export) or policy.onnx")
    p.add_argument("--camera", default="",
                   help="WIDTHxHEIGHT (e.g. 640x480): the file takes this camera's RGB frames as they come "
                        "and crops (or pads) and resizes them inside as convert did; default: frames of "
                        "the policy's own square size")
    add_overwrite_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lspe_offline.outputs import OutputSpec
    from lspe_offline.policy.export import export_policy, parse_camera

    claim_output(args.out, OutputSpec("export", magic=MAGIC.get(args.out.suffix.lower(), b"PK")), args)
    print(json.dumps(export_policy(args.policy, args.out, camera=parse_camera(args.camera)), indent=2))
    return 0
