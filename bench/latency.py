"""Benchmark: ``Policy.act`` latency, p50 / p99, as a robot's control loop calls it.

One call per control step, batch 1: a 64x64 frame (the encoder's own size) and a
640x480 camera frame (fitted inside the policy), with torch's intra-op threads
at 1 (``Policy.load``'s default) and at torch's default (one per core), on an
idle machine and beside a process that keeps one core busy (a robot's other
software). The first calls are warm-up and not counted.

    python bench/latency.py [--policy runs/demo/policy] [--calls 300]

Without ``--policy`` it trains one with ``lspe-offline run --out runs/bench_latency`` first (the
README's demo, about 2 minutes; not timed). Prints one line per case and
``RESULT act_p99_ms_busy value=<ms> target=20 ok|short`` (1 thread, a busy core beside it: a 10 Hz
loop needs the answer well inside its 100 ms), and ``RESULT act_p99_busy_default_over_one``, the
ratio of p99 with torch's default threads to p99 with one, measured in the same run.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

TARGET_MS = 20.0


def _burn(stop) -> None:
    while not stop.is_set():
        sum(i * i for i in range(10_000))


def measure(policy, frame: np.ndarray, calls: int, warmup: int = 20) -> tuple[float, float]:
    """(p50, p99) of one ``act`` call in milliseconds."""
    goal, state = np.array([2.0, 0.5], np.float32), np.zeros(2, np.float32)
    times = []
    policy.reset()
    command = (0.0, 0.0)
    for i in range(warmup + calls):
        t0 = time.perf_counter()
        command = policy.act(frame, goal, state, command=command)
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    ms = 1e3 * np.asarray(times)
    return float(np.percentile(ms, 50)), float(np.percentile(ms, 99))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", type=Path, default=None, help="a policy folder (train-policy out)")
    parser.add_argument("--calls", type=int, default=300)
    args = parser.parse_args()
    policy_dir = args.policy
    if policy_dir is None:
        policy_dir = Path("runs/bench_latency/lspe/train/policy")
        if not (policy_dir / "config.json").is_file():  # run resumes from its finished steps
            subprocess.run([sys.executable, "-m", "lspe_offline_cli.main", "run", "--out", "runs/bench_latency"],
                           check=True)
    import torch

    from lspe_offline.policy.inference import Policy

    default_threads = torch.get_num_threads()
    rng = np.random.default_rng(0)
    results: dict[tuple[str, str, int], tuple[float, float]] = {}
    stop = mp.Event()
    for load in ("idle", "busy"):
        burner = None
        if load == "busy":
            burner = mp.Process(target=_burn, args=(stop,), daemon=True)
            burner.start()
            time.sleep(0.5)
        try:
            for threads in (1, default_threads):
                policy = Policy.load(policy_dir, threads=threads)
                size = policy.image_size
                for name, shape in (("square", (size, size, 3)), ("640x480", (480, 640, 3))):
                    frame = rng.integers(0, 256, shape, dtype=np.uint8)
                    p50, p99 = measure(policy, frame, args.calls)
                    results[(load, name, threads)] = (p50, p99)
                    print(f"{load:4s} {name:8s} threads={threads}: p50 {p50:6.2f} ms  p99 {p99:6.2f} ms",
                          flush=True)
        finally:
            if burner is not None:
                stop.set()
                burner.join(timeout=5)
    busy = results[("busy", "640x480", 1)][1]
    print(f"RESULT act_p99_ms_busy value={busy:.2f} target={TARGET_MS:.0f} "
          f"{'ok' if busy <= TARGET_MS else 'short'}")
    ratio = results[("busy", "640x480", default_threads)][1] / busy
    print(f"RESULT act_p99_busy_default_over_one value={ratio:.2f} (torch default {default_threads} threads "
          f"vs 1, same run)")


if __name__ == "__main__":
    main()
