"""``lspe-offline export``: a trained policy folder → a TorchScript, torch.export or ONNX file."""

from __future__ import annotations

import argparse
import json

HELP = "export a policy folder (or the ERF exploration driver) to TorchScript, torch.export or ONNX"
DESCRIPTION = ("Write <train-policy out>/policy as one TorchScript file (torch.export for an --out ending "
               "in .pt2, ONNX for .onnx): (image uint8 [B,H,W,3], goal [B,2], state [B,2], command [B,2], "
               "memory [B,7]) -> (actions [B,2], next memory [B,7]), checked against Policy.act. With "
               "--checkpoint instead of --policy: the ERF exploration driver's network, (image, memory) -> "
               "(bonus [B], next memory), checked against explore's; its frontier planner runs beside it "
               "(lspe_offline.explore.export.load_driver). The resolved config goes beside the file "
               "(<out>.config.yaml).")
CONFIG = "lspe_offline.policy.export:ExportConfig"
REQUIRED = {"out": "the file to write: policy.pt, policy.pt2 or policy.onnx"}
#: How each format's file starts (TorchScript and torch.export write zip archives; ONNX a protobuf
#: whose first field is ir_version): the suffixes export writes.
MAGIC = {".pt": b"PK", ".pt2": b"PK", ".onnx": b"\x08"}


def output_spec(cfg):
    from lspe_offline.errors import LspeError
    from lspe_offline.outputs import OutputSpec

    if (cfg.policy is None) == (cfg.checkpoint is None):
        raise LspeError("export: give --policy (a policy folder, <train-policy out>/policy) or --checkpoint "
                        "(a pretrained checkpoint, for the ERF exploration driver), one of them")

    return OutputSpec("export", magic=MAGIC.get(cfg.out.suffix.lower(), b"PK"), suffixes=tuple(MAGIC))


def run(cfg, args: argparse.Namespace) -> int:
    from lspe_offline.config import save_config_beside
    from lspe_offline.policy.export import export_policy, parse_camera

    if cfg.checkpoint is not None:
        from lspe_offline.explore.export import export_driver

        info = export_driver(cfg.checkpoint, cfg.out, parse_camera(cfg.camera), cfg.camera_fit, cfg.num_samples,
                             cfg.ddim_steps, cfg.feature_seed)
    else:
        info = export_policy(cfg.policy, cfg.out, camera=parse_camera(cfg.camera), tracker=cfg.tracker)
    print(json.dumps(info, indent=2))
    save_config_beside(cfg, cfg.out)
    return 0
