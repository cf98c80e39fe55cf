"""Where each recording of the exploration benchmark went: the true paths over the building's rooms.

    python bench/explore_paths.py --out runs/bench-explore --level hard --seed 0 [--png paths.png]

One panel per dataset of a (level, seed) of ``bench/explore_success.py``'s folder: the operator's
first runs (short), all its runs (long), and for each driver the short runs (grey) under the runs
the driver recorded by itself (one colour per run). Reads the bags' ``/lspe/truth/odom`` (the true
pose, which no driver reads); prints each panel's free-floor coverage and the rooms its own runs
drove in for 5 s or more (a driver's runs; the operator's panels: theirs), the doors they crossed,
and how many of the row's evaluation pairs start and end within 1 m of where its dataset drove (and
how many of those its policy reached): whether a failure is a place the data never saw.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path


def run_paths(bags: list[Path]) -> list:
    """(N, 2) true positions of each driven path in ``bags``: a simulator bag holds several runs, each
    set down somewhere else (:func:`~lspe_offline.explore_benchmark.driven_paths`)."""
    from lspe_offline.explore_benchmark import driven_paths, truth_xy

    return [p for bag in bags for p in driven_paths(truth_xy(bag))]


def rooms_along(layout, xy) -> list[int]:
    """The room of each of the positions ``xy`` (a doorway counts to the nearest room), those outside
    every room left out."""
    return [r for r in (layout.room_at(float(x), float(y)) for x, y in xy) if r is not None and r >= 0]


def room_steps(layout, xy):
    """[rooms] how many of the positions ``xy`` (control steps) lie in each of ``layout``'s rooms."""
    import numpy as np

    return np.bincount(rooms_along(layout, xy), minlength=len(layout.rooms))


def rooms_driven(layout, xy, seconds: float = 5.0, dt: float = 0.1) -> int:
    """How many of ``layout``'s rooms hold at least ``seconds`` of the positions ``xy`` (control steps)."""
    return int((room_steps(layout, xy) * dt >= seconds).sum())


def door_crossings(layout, paths: list) -> int:
    """How often the driven ``paths`` went from one room into another (a set-down is no crossing)."""
    return sum(a != b for xy in paths for a, b in itertools.pairwise(rooms_along(layout, xy)))


def pairs_near(paths: list, metrics: Path, radius: float = 1.0) -> tuple[int, int, int]:
    """(pairs, pairs whose start and goal both lie within ``radius`` m of the driven ``paths``, successes
    among those) of the evaluation in ``metrics`` (an ``evaluate`` folder's metrics.json)."""
    import numpy as np

    from lspe_offline.checkpoint import read_json

    m = read_json(metrics)
    xy = np.concatenate(paths) if paths else np.zeros((0, 2))
    near = [all(len(xy) and np.linalg.norm(xy - np.asarray(p[k][:2]), axis=1).min() < radius
                for k in ("start", "goal")) for p in m["pairs"]]
    return len(near), sum(near), sum(bool(e["success"]) for e, n in zip(m["episodes"], near) if n)


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from lspe_offline.evaluation.pairs import recorded_runs
    from lspe_offline.explore_benchmark import building_grid, paths_coverage
    from lspe_offline.explore.session import DRIVERS
    from lspe_offline.sim.layout import generate_layout

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="the benchmark folder (explore_success.py --out)")
    parser.add_argument("--level", default="hard")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--png", help="the picture to write (default: <out>/paths-<level>-seed-<seed>.png)")
    args = parser.parse_args()
    base = Path(args.out) / args.level / f"seed-{args.seed}"
    long_bags = base / "operator-long" / "sim" / "bags"
    if not long_bags.is_dir():
        raise SystemExit(f"{long_bags}: no operator recording there (run bench/explore_success.py first)")
    layout = generate_layout(args.level, recorded_runs(long_bags, args.level)[0]["layout_seed"])
    grid = building_grid(args.level, long_bags, 0.5)
    short = run_paths(sorted((base / "operator-short" / "sim" / "bags").rglob("*.mcap")))
    panels = [("operator, short", short, [], base / "operator-short"),
              ("operator, long", run_paths(sorted(long_bags.rglob("*.mcap"))), [], base / "operator-long")]
    for driver in DRIVERS:
        bags = base / f"explore-{driver}" / "sim" / "bags"  # the row's dataset: the short runs and the driver's
        if bags.is_dir():
            panels.append((f"short + {driver}", run_paths(sorted((bags / "operator").rglob("*.mcap"))),
                           run_paths(sorted(bags.glob("run_*.mcap"))), base / f"explore-{driver}"))
    cols = min(4, len(panels))
    rows = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.4 * rows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    import numpy as np

    for ax, (title, under, over, row) in zip(axes.flat, panels):
        for r in layout.rooms:
            ax.add_patch(Rectangle((r.x0, r.y0), r.x1 - r.x0, r.y1 - r.y0, facecolor="0.93", edgecolor="0.6"))
        for xy in under:
            ax.plot(xy[:, 0], xy[:, 1], color="0.55" if over else "tab:blue", lw=0.6)
        colours = plt.cm.viridis(np.linspace(0, 1, max(1, len(over))))
        for xy, colour in zip(over, colours):
            ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=0.8)
        share = 100 * paths_coverage(grid, under + over)
        mine = over or under  # a driver's panel: the rooms its own runs reached
        rooms = rooms_driven(layout, np.concatenate(mine) if mine else np.zeros((0, 2)))
        ax.set_title(f"{title}: {share:.0f} % of the floor, {rooms} rooms", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        print(f"{title}: {share:.1f} % of the free floor; its own runs drove 5 s or more in {rooms} of "
              f"{len(layout.rooms)} rooms and crossed {door_crossings(layout, mine)} doors; with the short runs "
              f"{door_crossings(layout, under + over)} doors")
        for metrics in sorted(row.glob("*/evaluate/metrics.json")):
            n, near, reached = pairs_near(under + over, metrics)
            print(f"  {metrics.parent.parent.name}: {near} of {n} pairs start and end within 1 m of where the "
                  f"dataset drove; reached {reached} of those")
    fig.suptitle(f"Exploration benchmark, {args.level} seed {args.seed}: true paths "
                 "(grey: the operator's short runs under a driver's own, one colour per run)", fontsize=10)
    fig.tight_layout()
    path = Path(args.png) if args.png else Path(args.out) / f"paths-{args.level}-seed-{args.seed}.png"
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
