"""Compare exploration-benchmark folders row by row (issue #24): per seed, each row's success and its
map's ATE, and per folder the mean ± std over seeds and the paired differences against the long
operator recording. Reads each row's ``lspe/evaluate/metrics.json`` and ``lspe/train/map.json``.

    python bench/explore_compare.py --roots runs/bench-explore-tracker runs/bench-explore-chain \\
        --rows operator-short operator-long explore-erf-tour explore-erf-map
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def row_numbers(root: Path, level: str, seed: int, row: str) -> dict | None:
    folder = root / level / f"seed-{seed}" / row / "lspe"
    metrics, map_json = folder / "evaluate" / "metrics.json", folder / "train" / "map.json"
    if not (folder / "evaluate" / "done.json").is_file():
        return None
    out = {"success": 100 * json.loads(metrics.read_text())["summary"]["success_rate"]}
    if map_json.is_file():
        m = json.loads(map_json.read_text())
        out.update(ate=m.get("ate_rmse_m"), continued=m.get("runs_continued", 0), runs=m.get("runs"))
    return out


def stat(values: list[float]) -> str:
    if not values:
        return "—"
    std = float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
    return f"{np.mean(values):.1f} ± {std:.1f} ({len(values)})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--roots", nargs="+", type=Path, required=True)
    ap.add_argument("--rows", nargs="+", default=["operator-short", "operator-long", "explore-erf-tour",
                                                   "explore-erf-map"])
    ap.add_argument("--level", default="hard")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    args = ap.parse_args()
    for root in args.roots:
        print(f"## {root}")
        print("| row | " + " | ".join(f"seed {s}" for s in args.seeds) + " | mean ± std | − long, paired |")
        print("|---|" + "---|" * (len(args.seeds) + 2))
        nums = {(r, s): row_numbers(root, args.level, s, r) for r in args.rows for s in args.seeds}
        for row in args.rows:
            cells, vals, diffs = [], [], []
            for s in args.seeds:
                n = nums[(row, s)]
                if n is None:
                    cells.append("—")
                    continue
                vals.append(n["success"])
                ate = f" ({n['ate']:.2f} m)" if n.get("ate") is not None else ""
                cells.append(f"{n['success']:.0f}{ate}")
                long = nums.get(("operator-long", s))
                if long is not None and row != "operator-long":
                    diffs.append(n["success"] - long["success"])
            print(f"| {row} | " + " | ".join(cells) + f" | {stat(vals)} | {stat(diffs) if diffs else ''} |")
        print()
    if len(args.roots) == 2:
        a, b = args.roots
        print(f"## paired: {b.name} − {a.name}")
        for row in args.rows:
            both = [(row_numbers(a, args.level, s, row), row_numbers(b, args.level, s, row)) for s in args.seeds]
            d = [nb["success"] - na["success"] for na, nb in both if na and nb]
            print(f"{row}: {stat(d)}  {[round(v) for v in d]}")


if __name__ == "__main__":
    main()
