"""Benchmark: replay of a 1,000-frame simulated run with an LSPE checkpoint (target < 30 s on a CPU).

The run is recorded by the bundled simulator and converted once into the data
stage's cache (neither is timed: both are one-off costs that every stage
shares). What is timed is ``replay`` from the bag, as ``lspe-offline replay
--data run.mcap --checkpoint C --out run.rrd`` runs it: reading the bag, recovering the
bag clock of the dataset rows, the batched model pass (M = 8 samples,
10 DDIM steps, relabel's own ERF function), the PCA and writing the .rrd.
The checkpoint has the default architecture (untrained weights cost the same).

    python bench/replay.py [--frames 1000] [--work DIR]

Prints the seconds of each part and ``RESULT replay_1000_frames_s value=<s> target=30 ok|short``.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from pathlib import Path

TARGET_S = 30.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1000, help="dataset frames (10 fps) in the run")
    parser.add_argument("--work", type=Path, default=Path("runs/bench_replay"), help="scratch folder")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    args.work.mkdir(parents=True, exist_ok=True)
    cache = args.work / "cache"

    from lspe_offline.data.sources import open_training_data
    from lspe_offline.model.lspe import LSPEModel, ModelConfig
    from lspe_offline.replay.replay import ReplayConfig, replay
    from lspe_offline.sim import SimConfig, simulate

    bag = args.work / f"run_{args.frames}.mcap"
    runs = 4
    if not bag.exists():
        t0 = time.perf_counter()
        # Runs of frames/runs control steps at 10 Hz; success_share 0 keeps every run full length.
        simulate(SimConfig(runs=runs, seed=0, out=bag, max_run_seconds=args.frames / runs / 10.0,
                           success_share=0.0, layouts=2))
        print(f"simulate: {time.perf_counter() - t0:.1f} s (not timed)")
    t0 = time.perf_counter()
    dataset = open_training_data(bag, cache_dir=cache)
    print(f"convert (cached after the first time): {time.perf_counter() - t0:.1f} s (not timed); "
          f"{len(dataset)} frames, {dataset.num_episodes} episodes")
    checkpoint = args.work / "checkpoint"
    if not checkpoint.exists():
        LSPEModel(ModelConfig(image_size=int(dataset.images.shape[1])), seed=0).save(checkpoint)

    cfg = ReplayConfig(data=bag, checkpoint=checkpoint, out=args.work / "run.rrd", cache_dir=cache,
                       device=args.device)
    t0, cpu0 = time.perf_counter(), time.process_time()
    replay(cfg)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    size_mb = cfg.out.stat().st_size / 1e6
    # CPU seconds over all threads tell, on a shared machine, what the wall time would be alone.
    load = os.getloadavg()[0]
    print(f"replay of {len(dataset)} frames with a checkpoint: {seconds:.1f} s wall, {cpu:.1f} s CPU "
          f"on {os.cpu_count()} cores (load average {load:.1f}), {size_mb:.1f} MB .rrd")
    scaled = seconds * 1000.0 / max(1, len(dataset))
    status = "ok" if scaled < TARGET_S else "short"
    print(f"RESULT replay_1000_frames_s value={scaled:.2f} target={TARGET_S:g} {status}")


if __name__ == "__main__":
    main()
