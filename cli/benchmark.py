"""``lspe-offline benchmark --config bench/configs/smoke.yaml``: every method × level × seed."""

from __future__ import annotations

import argparse
import shlex
import sys

HELP = ("Reproduce the paper's comparison (LSPE, LSPE w/o ERF, LSPE w MSD, RND, ICM, no bonus) on "
        "simulated data: results.json and results.md (Table 1 form; both name the commit, versions and "
        "machine that made them), bars.png, learning_curve.png. "
        "Finished steps under --out are reused.")
CONFIG = "lspe_offline.benchmark:BenchmarkConfig"


def output_spec(cfg=None):
    """A benchmark folder: its own config.yaml, results, pictures and one folder per level."""
    from lspe_offline.benchmark import LEVEL_NAMES, BenchmarkConfig
    from lspe_offline.outputs import OutputSpec

    return OutputSpec("benchmark", marker="config.yaml", config=BenchmarkConfig, resumable=True,
                      known=("config.yaml", "results.json", "results.md", "*.png", *LEVEL_NAMES))


def run(cfg, args: argparse.Namespace) -> int:
    from lspe_offline.benchmark import run_benchmark

    command = "lspe-offline " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    result = run_benchmark(cfg, command=command)
    print(result["paths"]["markdown"].read_text())
    for name, path in result["paths"].items():
        print(f"{name:<15} {path}")
    return 0
