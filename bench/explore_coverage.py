"""Benchmark: how much of a building each exploration driver covers, against minutes of robot time.

Per driver and seed, ``explore`` (issue #24) records ``--minutes`` in the building, and the true
poses of its runs (ground truth, never shown to the driver) are laid on the building's free floor
cells (``lspe_offline.evaluation.rollout.layout_grid``, ``--cell`` m): coverage is the share of
those cells visited so far, read every ``--step-minutes``. The ERF driver needs a pretrained
checkpoint: ``--checkpoint`` takes one; without it this script records a small operator bag in one
easy layout (``--operator-runs`` runs of 20 s at 32x32, seed 3), pretrains a small LSPE model on it
(``--pretrain-steps``) and explores that bag's building, as ``explore --building`` would.

    python bench/explore_coverage.py [--drivers erf,rnd,icm,random,noisynet] [--seeds 0,1,2]
        [--minutes 4] [--run-seconds 60] [--checkpoint C --building BAG --level L] [--out runs/bench_explore]

The full-size measurement, coverage on the target protocol's buildings with every driver beside the
success it buys, is ``bench/explore_success.py`` (:mod:`lspe_offline.explore_benchmark`).

Writes ``coverage.png`` (mean ± std over seeds per driver) and ``coverage.json`` in ``--out``; prints
a table (coverage at each mark, mean ± std over seeds, and operator-help events) and
``RESULT explore_coverage_<driver> value=<final mean coverage> target=none ok`` per driver, and
``RESULT erf_minus_random_coverage value=<difference> target=0 ok|short`` when both ran.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

MODEL = dict(image_size=32, conv_channels=16, conv_layers=3, trunk_dim=24, latent_dim=16,
             fusion_hidden=64, dspn_hidden=96, dspn_layers=2, inverse_hidden=64, batch_size=32,
             augment_pad=2)


def pretrained(out: Path, runs: int, steps: int, threads: int) -> tuple[Path, Path]:
    """(a bag an operator recorded in one easy building, an LSPE checkpoint pretrained on it)."""
    from lspe_offline.model.pretrain import PretrainConfig, pretrain
    from lspe_offline.sim import SimConfig, simulate

    bag = out / "operator.mcap"
    simulate(SimConfig(level="easy", runs=runs, seed=3, out=bag, max_run_seconds=20.0, layouts=1,
                       starts="anywhere", image_width=32, image_height=32), progress=False)
    pretrain(PretrainConfig(data=str(bag), cache_dir=str(out / "cache"), out=str(out / "pre"), steps=steps,
                            lr=1e-3, seed=0, diagnostics=False, progress=False, device="cpu",
                            threads=threads, **MODEL))
    return bag, out / "pre"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drivers", default="erf,rnd,icm,random,noisynet")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--minutes", type=float, default=4.0, help="robot minutes per driver and seed")
    parser.add_argument("--run-seconds", type=float, default=60.0)
    parser.add_argument("--step-minutes", type=float, default=0.5, help="where coverage is read")
    parser.add_argument("--cell", type=float, default=0.5, help="coverage cell (m)")
    parser.add_argument("--checkpoint", type=Path, default=None)
    parser.add_argument("--building", type=Path, default=None, help="the bag whose building to explore")
    parser.add_argument("--level", default="easy", choices=("easy", "medium", "hard"), help="--building's level")
    parser.add_argument("--operator-runs", type=int, default=8)
    parser.add_argument("--pretrain-steps", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("runs/bench_explore"))
    args = parser.parse_args()

    import torch

    from lspe_offline.evaluation.rollout import layout_grid
    from lspe_offline.explore_benchmark import coverage_curve
    from lspe_offline.explore.session import ExploreConfig, building_seed, explore
    from lspe_offline.sim.layout import generate_layout

    torch.set_num_threads(args.threads)
    shutil.rmtree(args.out, ignore_errors=True)
    args.out.mkdir(parents=True)
    started = time.perf_counter()
    bag, checkpoint = args.building, args.checkpoint
    if checkpoint is None:
        bag, checkpoint = pretrained(args.out, args.operator_runs, args.pretrain_steps, args.threads)
    if bag is None:
        raise SystemExit("--checkpoint needs --building BAG (the building to explore)")
    drivers = [d for d in args.drivers.split(",") if d]
    seeds = [int(s) for s in args.seeds.split(",") if s]
    base = ExploreConfig(checkpoint=checkpoint, building=bag, level=args.level if args.building else "easy",
                         minutes=args.minutes, run_seconds=args.run_seconds,
                         progress=False, threads=args.threads, device="cpu")
    layout = generate_layout(base.level, building_seed(base))
    grid = layout_grid(layout, args.cell)
    marks = np.arange(args.step_minutes, args.minutes + 1e-9, args.step_minutes)
    curves: dict[str, list[list[float]]] = {}
    helps: dict[str, list[int]] = {}
    for driver in drivers:
        for seed in seeds:
            t = time.perf_counter()
            cfg = ExploreConfig(**{**vars(base), "driver": driver, "seed": seed,
                                   "out": args.out / driver / f"seed{seed}"})
            result = explore(cfg)
            curve = coverage_curve(result.runs, grid, marks * 60.0, 0.1)
            curves.setdefault(driver, []).append(curve.tolist())
            helps.setdefault(driver, []).append(result.operator_help)
            print(f"{driver} seed {seed}: coverage {curve[-1]:.3f} after {result.robot_seconds / 60:.1f} min, "
                  f"{result.operator_help} operator help, {time.perf_counter() - t:.0f} s")

    header = f"{'driver':<10}" + "".join(f"{m:>14.1f}" for m in marks) + f"{'help':>8}"
    print(f"\ncoverage of the free floor ({args.cell:g} m cells) by robot minutes, mean ± std over seeds {seeds}")
    print(header)
    for driver, rows in curves.items():
        a = np.array(rows)
        cells = "".join(f"{m:>8.3f}±{s:<5.3f}" for m, s in zip(a.mean(0), a.std(0)))
        print(f"{driver:<10}{cells}{np.mean(helps[driver]):>8.1f}")
    plot(curves, marks, args.out / "coverage.png")
    (args.out / "coverage.json").write_text(json.dumps(
        {"minutes": marks.tolist(), "curves": curves, "operator_help": helps, "cell": args.cell,
         "layout_seed": int(layout.seed), "seconds": time.perf_counter() - started}, indent=2))
    for driver, rows in curves.items():
        print(f"RESULT explore_coverage_{driver} value={np.mean([r[-1] for r in rows]):.3f} target=none ok")
    if "erf" in curves and "random" in curves:
        gap = np.mean([r[-1] for r in curves["erf"]]) - np.mean([r[-1] for r in curves["random"]])
        print(f"RESULT erf_minus_random_coverage value={gap:.3f} target=0 {'ok' if gap > 0 else 'short'}")


def plot(curves: dict[str, list[list[float]]], marks: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for driver, rows in curves.items():
        a = np.array(rows)
        mean, std = a.mean(0), a.std(0)
        ax.plot(marks, mean, marker="o", label=driver)
        ax.fill_between(marks, mean - std, mean + std, alpha=0.2)
    ax.set_xlabel("robot minutes explored")
    ax.set_ylabel("coverage (share of free floor cells)")
    ax.set_title("Exploration coverage, mean ± std over seeds")
    ax.set_ylim(0, 1)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
