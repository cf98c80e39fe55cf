"""Benchmark (issue #24): LSPE trained on an operator's recording, on a short one, and on the short one
plus what each exploration driver recorded by itself; coverage while exploring.

    python bench/explore_success.py --config bench/configs/explore.yaml [--out DIR] [--levels hard]
        [--seeds 0,1] [--drivers erf,random] [--workers 2]

See :mod:`lspe_offline.explore_benchmark` for the protocol. Writes ``results.md``, ``results.json`` and
``coverage-<level>.png`` in ``out`` after every job; a rerun reuses every finished step. Prints
``RESULT`` lines: per level, the mean success of each row and the ERF driver's paired differences.
"""

from __future__ import annotations

import argparse
import logging
import sys

import numpy as np


def main() -> None:
    from lspe_offline.config import from_dict, load_yaml
    from lspe_offline.explore_benchmark import (
        ExploreBenchConfig,
        coverage_gaps,
        run_explore_benchmark,
        success_gaps,
    )
    from lspe_offline.explore.drivers import ERF_DRIVERS

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True)
    parser.add_argument("--out")
    parser.add_argument("--levels")
    parser.add_argument("--seeds")
    parser.add_argument("--drivers")
    parser.add_argument("--workers", type=int)
    args = parser.parse_args()
    data = load_yaml(args.config)
    for name in ("levels", "seeds", "drivers"):
        if getattr(args, name):
            data[name] = [int(v) if name == "seeds" else v for v in getattr(args, name).split(",")]
    if args.out:
        data["out"] = args.out
    if args.workers is not None:
        data["workers"] = args.workers
    cfg = from_dict(ExploreBenchConfig, data, source=args.config)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    result = run_explore_benchmark(cfg, " ".join(["python", *sys.argv]))
    rows = result["rows"]
    for level in cfg.levels:
        mine = [r for r in rows if r["level"] == level]
        for name in sorted({r["row"] for r in mine}):
            vals = [100 * r["summary"]["success_rate"] for r in mine if r["row"] == name]
            print(f"RESULT explore_success_{level}_{name.replace(':', '_')} value={np.mean(vals):.1f} "
                  f"target=none ok")
        for g in success_gaps(rows, level, [d for d in ERF_DRIVERS if d in cfg.drivers]):
            for base, target in (("operator-long", 0.0), ("operator-short", 20.0)):
                value = g[base.removeprefix("operator-")]
                print(f"RESULT explore_{g['driver']}_minus_{base}_{level} value={value:.1f} target={target:g} "
                      f"{'ok' if value >= target else 'short'}  # {g['seeds']} seeds, paired")
        for g in [g for ref in ERF_DRIVERS if ref in cfg.drivers
                  for g in ({**g, "ref": ref} for g in coverage_gaps(rows, level, cfg.drivers, ref))]:
            print(f"RESULT explore_coverage_{g['ref']}_minus_{g['driver']}_{level} value={g['gap']:.1f} "
                  f"target={g['spread']:.1f} {'ok' if g['ahead'] else 'short'}  # at {g['minutes']:.3g} min, "
                  f"{g['seeds']} seeds, target: the larger std over seeds")
    print(f"results: {result['paths']['markdown']}")


if __name__ == "__main__":
    main()
