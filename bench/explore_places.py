"""Diagnostic (issues #22 and #24): the exploration benchmark's recordings, trained again with another
place descriptor. Does a better map move the gap between the operator's long recording and the short
one plus what a driver recorded?

For every (level, seed) and row of a finished ``bench/explore_success.py`` folder, the row's LSPE
policy is trained again on the same dataset, checkpoint and rewards with ``--place-descriptor``
changed (its ``train/config.yaml`` otherwise as it was) and evaluated on the same 50 pairs (its
``evaluate/config.yaml``). The explorers themselves are not run again: they drove with the short
recording's policy as it was, so this measures the data they recorded, not a new exploration. Each
finished (level, seed, row) is a line of ``--out``'s ``results.jsonl`` and is reused by a rerun.

    python bench/explore_places.py --root runs/bench-explore --levels hard --seeds 0 1 2 3 4 \\
        --rows operator-short operator-long explore-erf-tour --descriptor learned --out DIR
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np


def one(root: Path, level: str, seed: int, row: str, descriptor: str, out: Path) -> dict:
    from lspe_offline.config import from_dict, load_yaml
    from lspe_offline.evaluation.rollout import EvaluateConfig, evaluate
    from lspe_offline.policy.train import PolicyTrainConfig, train_policy

    base = root / level / f"seed-{seed}" / row / "lspe"
    folder = out / level / f"seed-{seed}" / row
    train_cfg = from_dict(PolicyTrainConfig, load_yaml(base / "train" / "config.yaml"), "train config.yaml")
    train_cfg = dataclasses.replace(train_cfg, place_descriptor=descriptor, out=folder / "train",
                                    progress=False, resume=False, save_every=train_cfg.steps)
    if not (folder / "train" / "policy" / "config.json").is_file():
        train_policy(train_cfg)
    map_report = json.loads((folder / "train" / "map.json").read_text())
    eval_cfg = from_dict(EvaluateConfig, load_yaml(base / "evaluate" / "config.yaml"), "evaluate config.yaml")
    eval_cfg = dataclasses.replace(eval_cfg, policy=str(folder / "train" / "policy"), out=folder / "evaluate",
                                   progress=False)
    summary = evaluate(eval_cfg)[0].summary
    before = json.loads((base / "evaluate" / "done.json").read_text())
    was = before.get("summary", before).get("success_rate")
    return {"level": level, "seed": seed, "row": row, "descriptor": descriptor,
            "success": summary["success_rate"], "success_before": was,
            "ate_rmse_m": map_report.get("ate_rmse_m"), "runs_joined": map_report.get("runs_joined")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, required=True)
    ap.add_argument("--levels", nargs="+", default=["hard"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--rows", nargs="+", default=["operator-short", "operator-long", "explore-erf-tour"])
    ap.add_argument("--descriptor", default="learned")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    results = args.out / "results.jsonl"
    done = [json.loads(line) for line in results.read_text().splitlines()] if results.is_file() else []
    for level in args.levels:
        for seed in args.seeds:
            for row in args.rows:
                if any((d["level"], d["seed"], d["row"], d["descriptor"]) == (level, seed, row, args.descriptor)
                       for d in done):
                    continue
                line = one(args.root, level, seed, row, args.descriptor, args.out)
                print(json.dumps(line), flush=True)
                with open(results, "a") as f:
                    f.write(json.dumps(line) + "\n")
                done.append(line)
    for level in args.levels:
        for row in args.rows:
            got = [d for d in done if d["level"] == level and d["row"] == row and d["descriptor"] == args.descriptor]
            if got:
                now = 100 * np.array([d["success"] for d in got])
                was = 100 * np.array([d["success_before"] for d in got])
                print(f"RESULT explore_places_{level}_{row} success={now.mean():.1f}±{now.std(ddof=1) if len(now) > 1 else 0:.1f} "
                      f"before={was.mean():.1f} seeds={len(got)}")


if __name__ == "__main__":
    main()
