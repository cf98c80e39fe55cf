"""``lspe-offline benchmark --config bench/configs/smoke.yaml``: every method × level × seed."""

from __future__ import annotations

import argparse
import shlex
import sys

from lspe_offline_cli.common import add_verb, resolve

from lspe_offline.evaluation.benchmark import BenchmarkConfig, run_benchmark


def register(subparsers) -> None:
    p = add_verb(subparsers, "benchmark",
                 "Reproduce the paper's comparison (LSPE, LSPE w/o ERF, LSPE w MSD, RND, ICM, no "
                 "bonus) on simulated data: results.json, results.md (Table 1 form), bars.png, "
                 "learning_curve.png. Finished steps under --out are reused.", BenchmarkConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = resolve(BenchmarkConfig, args)
    command = "lspe-offline " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    result = run_benchmark(cfg, command=command)
    print(result["paths"]["markdown"].read_text())
    for name, path in result["paths"].items():
        print(f"{name:<15} {path}")
    return 0
