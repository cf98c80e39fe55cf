"""Benchmark: how fast the command line answers (``lspe-offline --help`` target < 0.5 s).

Each command runs in a fresh interpreter, as a user's shell starts it
(``python -m lspe_offline_cli.main``, the entry point's module), and the best
of ``--repeat`` wall-clock times counts (the others are the machine's noise).
``info`` runs on a small simulated MCAP bag, recorded once into ``--work``
(not timed). Neither command should import torch; the script says if one did.

    python bench/cli.py [--repeat 5] [--work DIR]

Prints ``RESULT help_seconds value=<s> target=0.5 ok|short`` and
``RESULT info_bag_seconds value=<s> target=1 ok|short``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HELP_TARGET_S = 0.5
INFO_TARGET_S = 1.0
#: Runs the command line in-process, then says whether torch got imported (on stderr, last line).
PROBE = ("import sys\nfrom lspe_offline_cli.main import main\n"
         "try:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
         "print('torch imported' if 'torch' in sys.modules else 'no torch', file=sys.stderr)")


def best_seconds(argv: list[str], repeat: int) -> tuple[float, bool]:
    """Best wall time of ``python -m lspe_offline_cli.main ARGV`` and whether a probe run imported torch."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "lspe_offline_cli.main", *argv], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - t0)
    probe = subprocess.run([sys.executable, "-c", PROBE, *argv], check=False, capture_output=True, text=True)
    return min(times), probe.stderr.strip().splitlines()[-1] == "torch imported"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs of each command; the best counts")
    parser.add_argument("--work", type=Path, default=Path("runs/bench_cli"), help="scratch folder")
    args = parser.parse_args()
    bag = args.work / "small.mcap"
    if not bag.exists():
        from lspe_offline.sim import SimConfig, simulate

        simulate(SimConfig(runs=2, seed=0, out=bag, max_run_seconds=5.0, layouts=1), progress=False)

    for name, argv, target in (("help_seconds", ["--help"], HELP_TARGET_S),
                               ("info_bag_seconds", ["info", str(bag)], INFO_TARGET_S)):
        seconds, torch_imported = best_seconds(argv, args.repeat)
        note = " (imported torch)" if torch_imported else ""
        print(f"lspe-offline {' '.join(argv)}: {seconds:.3f} s, best of {args.repeat}{note}")
        ok = seconds < target and not torch_imported
        print(f"RESULT {name} value={seconds:.3f} target={target:g} {'ok' if ok else 'short'}")


if __name__ == "__main__":
    main()
