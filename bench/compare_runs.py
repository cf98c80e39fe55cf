"""Benchmark runs side by side: each (level, seed, row)'s success in every run, and each run's mean and
paired difference from the first run, over the (level, seed) pairs that all of them finished.

Reads ``<run>/<level>/seed-<s>/<row>/evaluate/metrics.json`` of ``lspe-offline benchmark`` folders, so
it also reads a run stopped short (its finished rows). Issue #22's tracker variants are compared with it:

    python bench/compare_runs.py track=runs/bench-target-days window=runs/bench-target-days-window \\
        --rows lspe lspe_changed --levels medium hard
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def success(run: Path, level: str, seed: int, row: str) -> float | None:
    """The row's success rate in % (None: not evaluated in that run)."""
    path = run / level / f"seed-{seed}" / row / "evaluate" / "metrics.json"
    if not path.is_file():
        return None
    return 100.0 * float(json.loads(path.read_text())["summary"]["success_rate"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="NAME=FOLDER, the first is the reference")
    ap.add_argument("--rows", nargs="+", default=["lspe", "lspe_changed"])
    ap.add_argument("--levels", nargs="+", default=["easy", "medium", "hard"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--json", type=Path, default=None, help="also write the table here")
    args = ap.parse_args()
    runs = dict(item.split("=", 1) for item in args.runs)
    if len(runs) != len(args.runs):
        raise SystemExit("compare_runs: two runs share a name")
    names = list(runs)
    table = []
    print("level seed row " + " ".join(names))
    for level in args.levels:
        for seed in args.seeds:
            for row in args.rows:
                got = {name: success(Path(folder), level, seed, row) for name, folder in runs.items()}
                if all(v is not None for v in got.values()):
                    table.append({"level": level, "seed": seed, "row": row, **got})
                    print(level, seed, row, " ".join(f"{got[n]:.0f}" for n in names))
    if not table:
        raise SystemExit("compare_runs: no (level, seed, row) was evaluated in every run")
    summary = []
    groups = [(lv, r) for lv in args.levels for r in args.rows] + [("all", "all")]
    for level, row in groups:
        cells = [t for t in table
                 if level in ("all", t["level"]) and row in ("all", t["row"])]
        if not cells:
            continue
        line = {"level": level, "row": row, "n": len(cells)}
        for name in names:
            values = np.asarray([c[name] for c in cells])
            line[name] = round(float(values.mean()), 1)
            if name != names[0]:
                diff = values - np.asarray([c[names[0]] for c in cells])
                se = diff.std(ddof=1) / np.sqrt(len(diff)) if len(diff) > 1 else float("nan")
                line[f"{name}_minus_{names[0]}"] = round(float(diff.mean()), 1)
                line[f"{name}_se"] = round(float(se), 1)
        summary.append(line)
        print(json.dumps(line))
    if args.json:
        args.json.write_text(json.dumps({"runs": runs, "table": table, "summary": summary}, indent=1) + "\n")


if __name__ == "__main__":
    main()
