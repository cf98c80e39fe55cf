"""Recording speed of the simulator: control steps recorded per second at 64x64, and where the time goes.

A "recorded step" is one 10 Hz control step with everything the bag gets for
it: 5 odometry messages, 1 velocity command and 1.5 camera frames (rendered,
JPEG-encoded). Target: at least 300 recorded steps/s on a 2-core machine.

    .venv/bin/python bench/simulate.py [--runs 4] [--level hard]
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

from lspe_offline.sim import SimConfig, simulate

TARGET_STEPS_PER_S = 300.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=4)
    parser.add_argument("--level", default="hard")
    parser.add_argument("--max-run-seconds", type=float, default=40.0)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    with tempfile.TemporaryDirectory() as tmp:
        # Warm-up: the first world in a process creates the GL context and loads textures.
        simulate(SimConfig(level=args.level, runs=1, max_run_seconds=2.0, out=Path(tmp) / "warm.mcap"),
                 progress=False)
        cfg = SimConfig(level=args.level, runs=args.runs, max_run_seconds=args.max_run_seconds,
                        out=Path(tmp) / "bench.mcap", image_width=64, image_height=64)
        cpu0 = time.process_time()
        result = simulate(cfg, progress=False)
        cpu = time.process_time() - cpu0
        size_mb = result.path.stat().st_size / 1e6
    steps = result.steps
    rate = steps / result.seconds
    print(f"level {args.level}, {args.runs} runs, {steps} control steps "
          f"({steps / cfg.cmd_hz:.0f} s of robot time), bag {size_mb:.1f} MB")
    print(f"wall {result.seconds:.2f} s -> {rate:.0f} recorded steps/s; "
          f"process CPU {cpu:.2f} s -> {steps / cpu:.0f} steps per CPU-second")
    total = sum(result.timings.values())
    for name in ("setup", "render", "encode", "write", "simulate"):
        t = result.timings[name]
        print(f"  {name:9s} {t:6.2f} s  {100 * t / total:5.1f} %  ({1e3 * t / steps:.2f} ms/step)")
    print(f"RESULT sim_recorded_steps_per_s value={rate:.0f} target={TARGET_STEPS_PER_S:.0f} "
          f"{'ok' if rate >= TARGET_STEPS_PER_S else 'short'}")


if __name__ == "__main__":
    main()
