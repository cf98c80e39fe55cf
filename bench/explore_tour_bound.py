"""A bound for #24: ``erf-tour`` whose travel is steered by the long recording's policy, not the short one's.

    python bench/explore_tour_bound.py --config bench/configs/explore.yaml --out DIR --seeds 0,2,4 [--level hard]

The exploration benchmark's ``erf-tour`` row (:mod:`lspe_offline.explore_benchmark`), except that the
policy carrying the robot between the map's places is the one trained on the operator's 30 runs
(about 83 % on hard) instead of the 8 runs' (about 34 %); the ERF checkpoint and the dataset trained
on (the 8 operator runs plus what the robot recorded) are the row's own. Not a driver a user could
run (that policy needs the 16 operator minutes exploring is meant to save): it bounds what an explorer
that retrained its policy as it went could gain. ``DIR`` should hold the benchmark's operator rows
(hard links of ``explore_success.py``'s ``<level>/seed-N/operator-*`` folders: their steps are
reused). Prints ``RESULT <seed> <success> <coverage while exploring> <dataset coverage>``.
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path


def main() -> None:
    from lspe_offline import explore_benchmark as B
    from lspe_offline.config import from_dict, load_yaml

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--seeds", default="0,1,2,3,4")
    parser.add_argument("--level", default="hard")
    args = parser.parse_args()
    cfg = from_dict(B.ExploreBenchConfig, {**load_yaml(args.config), "out": args.out}, source=args.config)
    for seed in (int(s) for s in args.seeds.split(",")):
        long, short, _ = B.operator_rows(cfg, args.level, seed)
        steered = copy.deepcopy(short)
        for key in ("policy", "train_fingerprint"):
            steered["methods"][cfg.method][key] = long["methods"][cfg.method][key]
        pairs_of = Path(cfg.out) / args.level / f"seed-{seed}" / "operator-long" / "sim" / "bags"
        row = B.explore_row(cfg, args.level, seed, "erf-tour", steered, long["driving_minutes"], pairs_of)
        print("RESULT", seed, row["summary"]["success_rate"], row["coverage_curve"]["share"][-1],
              row["dataset_coverage"], flush=True)


if __name__ == "__main__":
    main()
