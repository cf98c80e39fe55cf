"""Diagnostic (issue #24): how a row's recording is spread over the building's rooms, and whether the
policy fails where its start's or goal's room holds few frames.

Per row of an exploration benchmark folder (``operator-short``, ``operator-long``, ``explore-<driver>``):
the dataset's frames in each room (true poses of the row's bags, one frame per control step), the
share in its three fullest rooms, the rooms under ``--thin`` frames; then, over every seed, the
success of the evaluation's pairs binned by the fewer frames of the start's and the goal's rooms.

    python bench/explore_rooms.py --root runs/bench-explore-thin --levels hard
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

BINS = (0, 200, 500, 1000, 2000, 10**9)
"""Edges of the frame-count bins a pair falls in (the fewer of its two rooms' frames)."""


def room_frames(layout, xy: np.ndarray) -> np.ndarray:
    """Frames of the positions ``xy`` [N, 2] in each of ``layout``'s rooms (a doorway counts to the
    nearest room; outside every room, nowhere)."""
    rooms = [layout.room_at(float(x), float(y)) for x, y in xy]
    return np.bincount([r for r in rooms if r is not None and r >= 0], minlength=len(layout.rooms))


def pair_rooms(layout, metrics: dict) -> tuple[np.ndarray, np.ndarray]:
    """(start room, goal room) of each evaluated pair, in episode order (-1: none)."""
    def room(p) -> int:
        r = layout.room_at(float(p[0]), float(p[1]))
        return -1 if r is None else r

    return (np.array([room(p["start"]) for p in metrics["pairs"]]),
            np.array([room(p["goal"]) for p in metrics["pairs"]]))


def main() -> None:
    from explore_starts import truth_poses

    from lspe_offline.checkpoint import read_json
    from lspe_offline.evaluation.pairs import recorded_runs
    from lspe_offline.sim.layout import generate_layout

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, required=True)
    ap.add_argument("--levels", nargs="+", default=["hard"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--thin", type=int, default=200, help="a room under this many frames counts as thin")
    ap.add_argument("--method", default="lspe")
    args = ap.parse_args()
    binned: dict[str, np.ndarray] = defaultdict(lambda: np.zeros((2, len(BINS) - 1), np.int64))
    for level in args.levels:
        for seed in args.seeds:
            base = args.root / level / f"seed-{seed}"
            long_bags = base / "operator-long" / "sim" / "bags"
            if not long_bags.is_dir():
                continue
            layout = generate_layout(level, recorded_runs(long_bags, level)[0]["layout_seed"])
            for row in sorted(p.name for p in base.iterdir() if p.is_dir()):
                folder = base / row / args.method / "evaluate"
                if not (folder / "done.json").is_file():
                    continue
                frames = room_frames(layout, truth_poses(base / row / "sim" / "bags")[:, :2])
                metrics = read_json(folder / "metrics.json")
                start, goal = pair_rooms(layout, metrics)
                ok = np.array([bool(e["success"]) for e in metrics["episodes"]])
                fewer = np.minimum(np.where(start >= 0, frames[start], 0),
                                   np.where(goal >= 0, frames[goal], 0))
                b = np.digitize(fewer, BINS[1:-1])
                np.add.at(binned[row][0], b, 1)
                np.add.at(binned[row][1], b, ok.astype(np.int64))
                top = np.sort(frames)[::-1]
                top3 = float(top[:3].sum() / max(1, top.sum()))
                print(json.dumps({"level": level, "seed": seed, "row": row, "frames": int(frames.sum()),
                                  "room_frames": frames.tolist(), "top3_share": round(top3, 3),
                                  "thin_rooms": int((frames < args.thin).sum()), "rooms": len(frames),
                                  "success": round(float(ok.mean()), 3)}))
    labels = [f"{lo}-{hi}" if hi < 10**9 else f"{lo}+" for lo, hi in zip(BINS[:-1], BINS[1:])]
    print("\n| row | " + " | ".join(f"{lab} frames" for lab in labels) + " |")
    print("|---|" + "---|" * len(labels))
    for row, (n, ok) in sorted(binned.items()):
        cells = [f"{k / m:.2f} ({m})" if m else "–" for k, m in zip(ok, n)]
        print(f"| {row} | " + " | ".join(cells) + " |")
    print("\nSuccess (pairs) binned by the fewer frames of the start's and the goal's rooms, over the seeds.")


if __name__ == "__main__":
    main()
