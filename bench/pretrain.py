"""Bench of ``pretrain``: is the data path the bottleneck?

In one run, on one recording: the training steps/s of the real ``pretrain``
loop (sampler from the decoded cache, augmentation, logging, checkpoint at the
end) and of the bare update (``train_step`` forward/backward/Adam/EMA) on one
pre-made batch held in memory, same model and batch size, and their ratio.
Target: ratio >= 0.8 (the data path costs under 20%).

Usage: ``python bench/pretrain.py [--data BAG_OR_DATASET] [--steps 60] [--batch-size 64]
[--image-size 64] [--threads 2] [--device cpu]``. Without ``--data`` it records a
small simulator bag first.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

TARGET_RATIO = 0.8


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=None)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    import torch

    from lspe_offline.config import resolve_device
    from lspe_offline.data.convert import ConvertConfig
    from lspe_offline.data.sources import open_training_data
    from lspe_offline.data.windows import WindowSampler
    from lspe_offline.model.lspe import LSPEModel
    from lspe_offline.model.pretrain import PretrainConfig, pretrain, train_step

    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    work = Path(tempfile.mkdtemp(prefix="bench_pretrain_"))
    data = args.data
    if data is None:
        from lspe_offline.sim import SimConfig, simulate

        data = work / "runs.mcap"
        simulate(SimConfig(level="easy", runs=4, seed=0, out=data, max_run_seconds=20.0, layouts=1,
                           image_width=args.image_size, image_height=args.image_size), progress=False)
    cfg = PretrainConfig(data=str(data), cache_dir=str(work / "cache"), out=str(work / "run"),
                         device=device, steps=args.steps, batch_size=args.batch_size,
                         image_size=args.image_size, diagnostics=False, progress=False,
                         save_every=10 ** 9)
    # Converting the bag is a one-time cost, outside both timings.
    dataset = open_training_data(cfg.data, cfg.cache_dir, ConvertConfig(image_size=cfg.image_size))

    result = pretrain(cfg)
    loop_rate = result.steps_per_second

    model = LSPEModel(cfg.model_config(image_size=dataset.images.shape[1]), seed=0).to(device)
    optimizer = torch.optim.Adam(model.online_parameters(), lr=cfg.lr)
    batch = next(iter(WindowSampler(dataset, cfg.horizon, cfg.batch_size, seed=0, device=device)))
    generator = torch.Generator().manual_seed(1)
    for _ in range(3):
        train_step(model, optimizer, batch, cfg, generator, measure=False)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(args.steps):
        train_step(model, optimizer, batch, cfg, generator, measure=False)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    bare_rate = args.steps / (time.perf_counter() - t0)

    ratio = loop_rate / bare_rate
    print(f"device={device} threads={args.threads} batch={args.batch_size} "
          f"image={dataset.images.shape[1]} steps={args.steps}")
    print(f"RESULT pretrain_steps_per_s value={loop_rate:.2f} target=- ok")
    print(f"RESULT bare_update_steps_per_s value={bare_rate:.2f} target=- ok")
    print(f"RESULT pretrain_over_bare_ratio value={ratio:.3f} target={TARGET_RATIO} "
          f"{'ok' if ratio >= TARGET_RATIO else 'short'}")


if __name__ == "__main__":
    main()
