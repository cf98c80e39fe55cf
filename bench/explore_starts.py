"""Diagnostic (issue #24): are the evaluation's start poses seen in a row's dataset, and does that
decide success?

A graph policy localises from the frame it starts with (``lspe_offline.policy.planner``), and a wrong
start estimate is the largest share of failures (README, issue #22). The operator sets the robot down
like an evaluation start (a uniform point of a uniform room, a uniform heading); an explorer drives
along routes, seeing each place in the headings it drove. Per row of an exploration benchmark folder,
for each evaluation episode: whether the dataset holds a frame within ``--radius`` m and
``--degrees`` of the start pose (true poses on both sides), and the success of the episodes whose
start was seen and of those whose start was not.

    python bench/explore_starts.py --root runs/bench-explore-tracker --levels hard --seeds 0 1
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np


def truth_poses(bags: Path) -> np.ndarray:
    """(N, 3) true (x, y, yaw) of every control step in simulated ``bags``."""
    from lspe_offline.bags.reader import BagReader
    from lspe_offline.bags.topics import TRUTH
    from lspe_offline.data.bag_inputs import expand_inputs

    out = []
    for bag in expand_inputs([bags]):
        for msg in BagReader(bag).messages([TRUTH]):
            p = msg.decode().pose.pose
            q = p.orientation
            out.append((p.position.x, p.position.y,
                        math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))))
    return np.asarray(out, dtype=float).reshape(-1, 3)


def seen(starts: np.ndarray, poses: np.ndarray, radius: float, degrees: float) -> np.ndarray:
    """Whether each of ``starts`` [E, 3] has a pose of ``poses`` [N, 3] within ``radius`` and ``degrees``."""
    d = np.linalg.norm(starts[:, None, :2] - poses[None, :, :2], axis=2)
    turn = np.abs(np.angle(np.exp(1j * (starts[:, None, 2] - poses[None, :, 2]))))
    return ((d < radius) & (turn < math.radians(degrees))).any(1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, required=True)
    ap.add_argument("--levels", nargs="+", default=["hard"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--radius", type=float, default=0.5)
    ap.add_argument("--degrees", type=float, default=30.0)
    ap.add_argument("--method", default="lspe")
    args = ap.parse_args()
    totals: dict[str, np.ndarray] = {}
    for level in args.levels:
        for seed in args.seeds:
            base = args.root / level / f"seed-{seed}"
            for row in sorted(p.name for p in base.iterdir() if p.is_dir()) if base.is_dir() else []:
                folder = base / row / args.method / "evaluate"
                if not (folder / "done.json").is_file():
                    continue
                episodes = json.loads((folder / "metrics.json").read_text())["episodes"]
                paths = np.load(folder / "trajectories.npz")
                starts = np.stack([paths[f"episode_{e['episode']}"][0] for e in episodes])
                ok = np.array([e["success"] for e in episodes], dtype=bool)
                hit = seen(starts, truth_poses(base / row / "sim" / "bags"), args.radius, args.degrees)
                counts = np.array([hit.sum(), (ok & hit).sum(), (~hit).sum(), (ok & ~hit).sum()])
                totals[row] = totals.get(row, 0) + counts
                print(json.dumps({"level": level, "seed": seed, "row": row, "episodes": len(ok),
                                  "start_seen": int(hit.sum()), "success_seen": int((ok & hit).sum()),
                                  "success_unseen": int((ok & ~hit).sum())}))
    for row, (n_seen, ok_seen, n_unseen, ok_unseen) in totals.items():
        print(f"RESULT {row}: start seen in {n_seen} of {n_seen + n_unseen} episodes; success "
              f"{ok_seen}/{n_seen} seen, {ok_unseen}/{n_unseen} not seen "
              f"(within {args.radius:g} m and {args.degrees:g} deg)")


if __name__ == "__main__":
    main()
