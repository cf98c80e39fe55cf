"""Diagnostic (issue #22): how do a benchmark's failed episodes end? Stuck in one place, or wandering?

Reads each finished evaluation of a ``lspe-offline benchmark`` folder (``metrics.json`` and the
driven paths in ``trajectories.npz``) and counts, per (level, seed, row), the failed episodes in
which the robot stayed within ``--radius`` m of one point for ``--seconds`` s or longer at some
time (*stuck*: pushing a wall, a box or a person, backing off and pushing again).

    python bench/stuck_failures.py --bench runs/bench-target-days --levels hard medium easy \\
        --rows lspe lspe_changed
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lspe_offline.sim.env import CONTROL_DT


def stuck(path: np.ndarray, steps: int, radius: float) -> bool:
    """Whether some ``steps`` consecutive poses of ``path`` [T, ≥2] lie within ``radius`` of their mean."""
    xy = np.asarray(path, dtype=np.float64)[:, :2]
    for start in range(0, len(xy) - steps + 1, 10):
        window = xy[start:start + steps]
        if np.max(np.linalg.norm(window - window.mean(0), axis=1)) < radius:
            return True
    return False


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--levels", nargs="+", default=["hard"])
    ap.add_argument("--rows", nargs="+", default=["lspe", "lspe_changed"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--radius", type=float, default=0.75)
    args = ap.parse_args()
    steps = round(args.seconds / CONTROL_DT)
    totals: dict[tuple[str, str], list[int]] = {}
    for level in args.levels:
        for seed in args.seeds:
            for row in args.rows:
                folder = args.bench / level / f"seed-{seed}" / row / "evaluate"
                if not (folder / "done.json").is_file():
                    continue
                episodes = json.loads((folder / "metrics.json").read_text())["episodes"]
                paths = np.load(folder / "trajectories.npz")
                failed = [e for e in episodes if not e["success"]]
                n_stuck = sum(stuck(paths[f"episode_{e['episode']}"], steps, args.radius) for e in failed)
                print(json.dumps({"level": level, "seed": seed, "row": row, "episodes": len(episodes),
                                  "failed": len(failed), "stuck": n_stuck}))
                total = totals.setdefault((level, row), [0, 0])
                total[0] += len(failed)
                total[1] += n_stuck
    for (level, row), (failed, n_stuck) in totals.items():
        print(f"RESULT {level} {row}: {n_stuck} of {failed} failed episodes stuck "
              f"≥ {args.seconds:g} s within {args.radius:g} m")


if __name__ == "__main__":
    main()
