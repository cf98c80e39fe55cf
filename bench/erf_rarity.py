"""Benchmark: does the ERF pay more where the robot rarely went? The rare/common ratio on simulated runs.

The set-up of ``tests/policy/test_policy.py``'s ``simulated`` fixture: ten runs of at most 25 s through one
easy layout at 32x32 (seed 3), an LSPE model pretrained on them for 200 steps (seed 0), then
``relabel`` with the ERF (``--direction expected``) and with RND (200 steps). The ratio is relabel's
own diagnostic (``lspe_offline.rewards.diagnostics``): the mean bonus of transitions into the
rarely visited 1 m cells over that of transitions into the busy ones; ``_low_turn`` is the same
among the calmer half of transitions by yaw rate (the turning confound held down).

This was an ``xfail(strict=False)`` test (a target of a clear margin, 1.25, as RND shows): measured,
not yet true, it could neither fail nor be noticed passing, so the number is recorded here instead.
What the test's reason recorded: the ERF's ratio 0.54 after 200 pretraining steps with the fixed-noise
ERF and the Eq. 5 episode-end mask (0.85 before either), earlier 0.83-1.12, 0.32 after 600 steps
(Spearman with visits -0.02 to +0.16); among the calmer half by yaw rate 0.81-1.21 (200-1,500
steps). Neither factor is rarity-aware (||Δ||² 0.88 / 0.44, tr Σ 0.93 / 0.85), and the
disagreement of a 4-head bootstrapped D-SPN ensemble was no better (0.88-0.92): the start room,
where runs turn and diverge, has the widest latent motion and futures. RND: 1.5 (2.1 among calm).
This script at 22dd09a (CPU, 1 thread, 65 s): ERF 0.541, short of 1.25 (1.920 among calm
transitions); RND 1.534 (2.061 among calm).

    python bench/erf_rarity.py [--steps 200] [--out runs/bench_erf_rarity]

Prints ``RESULT erf_rare_common_ratio value=<x> target=1.25 ok|short``, and for reference
``RESULT erf_rare_common_ratio_low_turn``, ``RESULT rnd_rare_common_ratio`` and
``RESULT rnd_rare_common_ratio_low_turn`` (target none).
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

TARGET = 1.25
MODEL = dict(image_size=32, conv_channels=16, conv_layers=3, trunk_dim=24, latent_dim=16,
             fusion_hidden=64, dspn_hidden=96, dspn_layers=2, inverse_hidden=64, batch_size=32,
             augment_pad=2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200, help="pretraining steps")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--out", type=Path, default=Path("runs/bench_erf_rarity"))
    args = parser.parse_args()

    import torch

    from lspe_offline.data.convert import ConvertConfig
    from lspe_offline.data.sources import open_training_data
    from lspe_offline.model.pretrain import PretrainConfig, pretrain
    from lspe_offline.rewards.relabel import RelabelConfig, relabel
    from lspe_offline.sim import SimConfig, simulate

    torch.set_num_threads(args.threads)
    shutil.rmtree(args.out, ignore_errors=True)
    bag = args.out / "runs.mcap"
    simulate(SimConfig(level="easy", runs=10, seed=3, out=bag, max_run_seconds=25.0, layouts=1,
                       image_width=32, image_height=32), progress=False)
    cache = args.out / "cache"
    pretrain(PretrainConfig(data=str(bag), cache_dir=str(cache), out=str(args.out / "pre"), steps=args.steps,
                            lr=1e-3, seed=0, diagnostics=False, progress=False, device="cpu", **MODEL))
    dataset = open_training_data(bag, cache_dir=cache, convert_cfg=ConvertConfig(image_size=32))
    for bonus, name in (("lspe", "erf"), ("rnd", "rnd")):
        cfg = RelabelConfig(data=bag, checkpoint=args.out / "pre", bonus=bonus, direction="expected",
                            steps=200, out=args.out / f"rel_{bonus}", progress=False, device="cpu")
        diagnostics = relabel(cfg, dataset=dataset).meta["diagnostics"]
        print(f"{name}: {diagnostics}")
        ratio = diagnostics["rare_common_ratio"]
        verdict = f"target={TARGET} {'ok' if ratio > TARGET else 'short'}" if name == "erf" else "target=none ok"
        print(f"RESULT {name}_rare_common_ratio value={ratio:.3f} {verdict}")
        print(f"RESULT {name}_rare_common_ratio_low_turn value={diagnostics['rare_common_ratio_low_turn']:.3f} "
              "target=none ok")

if __name__ == "__main__":
    main()
