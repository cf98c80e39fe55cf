"""Diagnostic (issue #24): how a row's recording is spread over the building's rooms and doors, and
whether the policy fails where its start's or goal's room holds few frames, or where its route crosses
a door the recording seldom crossed.

Per row of an exploration benchmark folder (``operator-short``, ``operator-long``, ``explore-<driver>``):
the dataset's frames in each room (true poses of the row's bags, one frame per control step), the
share in its three fullest rooms, the rooms under ``--thin`` frames, and how often the recording
drove through each door (a set-down is no crossing). Then, over every seed, the success of the
evaluation's pairs binned by the fewer frames of the start's and the goal's rooms, and binned by the
crossings of the least-crossed door on the pair's shortest route (``Layout.shortest_path``; a pair
within one room has no door). Last, the doors binned by how often the short recording crossed them:
per row, how many of them the runs it added to the short ones (an explorer's, or the long
recording's later runs) never crossed, and how often they crossed them on average.

    python bench/explore_rooms.py --root runs/bench-explore-thin --levels hard
"""

from __future__ import annotations

import argparse
import itertools
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

BINS = (0, 200, 500, 1000, 2000, 10**9)
"""Edges of the frame-count bins a pair falls in (the fewer of its two rooms' frames)."""
DOOR_BINS = (0, 5, 10, 20, 10**9)
"""Edges of the crossing-count bins a pair falls in (its route's least-crossed door)."""
SHORT_BINS = (0, 1, 2, 3, 5, 10**9)
"""Edges of the bins a door falls in by the short recording's crossings of it."""


def pair_rooms(layout, metrics: dict) -> tuple[np.ndarray, np.ndarray]:
    """(start room, goal room) of each evaluated pair, in episode order (-1: none)."""
    def room(p) -> int:
        r = layout.room_at(float(p[0]), float(p[1]))
        return -1 if r is None else r

    return (np.array([room(p["start"]) for p in metrics["pairs"]]),
            np.array([room(p["goal"]) for p in metrics["pairs"]]))


def door_passes(layout, paths: list[np.ndarray]) -> dict[tuple[int, int], int]:
    """How often the driven ``paths`` (each [T, 2]) went through each door (keyed by its two rooms; a
    set-down between two paths is no pass)."""
    from explore_paths import rooms_along

    counts = {tuple(sorted(d.rooms)): 0 for d in layout.doors}
    for xy in paths:
        for a, b in itertools.pairwise(rooms_along(layout, xy)):
            if a != b and tuple(sorted((a, b))) in counts:
                counts[tuple(sorted((a, b)))] += 1
    return counts


def least_crossed(layout, crossings: dict[tuple[int, int], int], start, goal) -> int | None:
    """Crossings of the least-crossed door on the shortest route from ``start`` to ``goal`` (None: both
    in one room)."""
    rooms = [layout.room_at(float(x), float(y)) for x, y in layout.shortest_path(start[:2], goal[:2])]
    doors = [tuple(sorted((a, b))) for a, b in itertools.pairwise(r for r in rooms if r is not None)
             if a != b]
    return min((crossings.get(d, 0) for d in doors), default=None)


def added_crossings(short: dict[tuple[int, int], int], crossings: dict[tuple[int, int], int]) -> np.ndarray:
    """The doors binned by the short recording's crossings of them (:data:`SHORT_BINS`), [3, bins]:
    how many, how many the runs a dataset added to the short ones never crossed (``crossings``: the
    dataset's, short runs included), and those runs' crossings of them."""
    out = np.zeros((3, len(SHORT_BINS) - 1), np.int64)
    for door, n in short.items():
        col, own = int(np.digitize(n, SHORT_BINS[1:-1])), crossings[door] - n
        out[:, col] += (1, int(own == 0), own)
    return out


def _table(title: str, labels: list[str], binned: dict[str, np.ndarray]) -> None:
    """A markdown table of success per bin (``binned[row]``: [pairs per bin, successes per bin])."""
    print("\n| row | " + " | ".join(labels) + " |")
    print("|---|" + "---|" * len(labels))
    for row, (n, ok) in sorted(binned.items()):
        print(f"| {row} | " + " | ".join(f"{k / m:.2f} ({m})" if m else "–" for k, m in zip(ok, n)) + " |")
    print(f"\n{title}")


def _labels(edges: tuple[int, ...], unit: str) -> list[str]:
    return [f"{lo}-{hi} {unit}" if hi < 10**9 else f"{lo}+ {unit}" for lo, hi in itertools.pairwise(edges)]


def main() -> None:
    from explore_paths import room_steps, run_paths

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
    by_room: dict[str, np.ndarray] = defaultdict(lambda: np.zeros((2, len(BINS) - 1), np.int64))
    # the door bins and a last column for pairs within one room
    by_door: dict[str, np.ndarray] = defaultdict(lambda: np.zeros((2, len(DOOR_BINS)), np.int64))
    # per short-crossing bin: [doors, doors the added runs never crossed, the added runs' crossings]
    added: dict[str, np.ndarray] = defaultdict(lambda: np.zeros((3, len(SHORT_BINS) - 1), np.int64))
    for level in args.levels:
        for seed in args.seeds:
            base = args.root / level / f"seed-{seed}"
            long_bags = base / "operator-long" / "sim" / "bags"
            if not long_bags.is_dir():
                continue
            layout = generate_layout(level, recorded_runs(long_bags, level)[0]["layout_seed"])
            short_bags = sorted((base / "operator-short" / "sim" / "bags").rglob("*.mcap"))
            short = door_passes(layout, run_paths(short_bags))
            for row in sorted(p.name for p in base.iterdir() if p.is_dir()):
                folder = base / row / args.method / "evaluate"
                if not (folder / "done.json").is_file():
                    continue
                bags = base / row / "sim" / "bags"
                paths = run_paths(sorted(bags.rglob("*.mcap")))  # every control step's true position, once
                frames = room_steps(layout, np.concatenate(paths))
                crossings = door_passes(layout, paths)
                if row != "operator-short":
                    added[row] += added_crossings(short, crossings)
                metrics = read_json(folder / "metrics.json")
                start, goal = pair_rooms(layout, metrics)
                ok = np.array([bool(e["success"]) for e in metrics["episodes"]])
                fewer = np.minimum(np.where(start >= 0, frames[start], 0),
                                   np.where(goal >= 0, frames[goal], 0))
                b = np.digitize(fewer, BINS[1:-1])
                np.add.at(by_room[row][0], b, 1)
                np.add.at(by_room[row][1], b, ok.astype(np.int64))
                for pair, success in zip(metrics["pairs"], ok):
                    least = least_crossed(layout, crossings, pair["start"], pair["goal"])
                    col = len(DOOR_BINS) - 1 if least is None else int(np.digitize(least, DOOR_BINS[1:-1]))
                    by_door[row][:, col] += (1, int(success))
                top = np.sort(frames)[::-1]
                print(json.dumps({"level": level, "seed": seed, "row": row, "frames": int(frames.sum()),
                                  "room_frames": frames.tolist(),
                                  "top3_share": round(float(top[:3].sum() / max(1, top.sum())), 3),
                                  "thin_rooms": int((frames < args.thin).sum()), "rooms": len(frames),
                                  "door_crossings": sorted(crossings.values()),
                                  "success": round(float(ok.mean()), 3)}))
    _table("Success (pairs) binned by the fewer frames of the start's and the goal's rooms, over the seeds.",
           _labels(BINS, "frames"), by_room)
    _table("Success (pairs) binned by the crossings of the least-crossed door on the pair's shortest route "
           "(start and goal in one room: no door), over the seeds.",
           [*_labels(DOOR_BINS, "crossings"), "no door"], by_door)
    labels = [f"{lo}" if hi == lo + 1 else f"{lo}-{hi - 1}" if hi < 10**9 else f"{lo}+"
              for lo, hi in itertools.pairwise(SHORT_BINS)]
    print("\n| row | " + " | ".join(f"short crossed {b}" for b in labels) + " |")
    print("|---|" + "---|" * len(labels))
    for row, (doors, never, own) in sorted(added.items()):
        print(f"| {row} | " + " | ".join(f"{k}/{n} never, {c / n:.1f}" if n else "–"
                                           for n, k, c in zip(doors, never, own)) + " |")
    print("\nThe doors by how often the short recording crossed them, over the seeds: how many of them "
          "the runs a row added to the short ones never crossed, of how many, and their mean crossings.")


if __name__ == "__main__":
    main()
