"""Diagnostic (issue #24): does a graph policy's map join places that a wall parts?

For each exploration-benchmark row asked for: every bank frame (its map pose and its true pose) goes
to the nearest map cell; a cell's true place is the median of its frames' true positions, and it is
*mixed* when a quarter of its frames lie more than 1 m from that. An edge of the cell graph (two cells
under ``--edge`` m apart whose graph distance is their straight distance) is *false* when the true
places' shortest path through the layout's doors is more than ``--detour`` m longer than the straight
line between them: the planner would send the robot into a wall there.

    python bench/false_edges.py --bench runs/bench-explore-tracker --rows operator-long explore-erf-tour
"""

from __future__ import annotations

import numpy as np
from oracle_localisation import bank_frames, building_args, buildings, emit


def main() -> None:
    from lspe_offline.data.sources import open_dataset
    from lspe_offline.evaluation.pairs import recorded_runs
    from lspe_offline.policy.inference import Policy
    from lspe_offline.sim.layout import generate_layout

    ap = building_args(__doc__.splitlines()[0])
    ap.add_argument("--rows", nargs="+", default=["operator-long", "explore-erf-tour"])
    ap.add_argument("--edge", type=float, default=0.8)
    ap.add_argument("--detour", type=float, default=1.0)
    args = ap.parse_args()
    for row in args.rows:
        args.row = row
        for level, seed, root, train, policy_dir, cfg in buildings(args):
            planner = Policy.load(policy_dir).module.planner
            data = open_dataset(cfg.data, None, cfg.cache_dir)
            truth = np.asarray(data.truth_pose, np.float64)[bank_frames(train, data, len(planner.bank))][:, :2]
            bank = planner.bank_pose.numpy().astype(np.float64)[:, :2]
            cells = planner.cell_xy.numpy().astype(np.float64)
            of = np.argmin(np.linalg.norm(bank[:, None] - cells[None], axis=2), axis=1)
            place = np.full((len(cells), 2), np.nan)
            mixed = 0
            for c in range(len(cells)):
                mine = truth[of == c]
                if len(mine):
                    place[c] = np.median(mine, axis=0)
                    mixed += int(np.mean(np.linalg.norm(mine - place[c], axis=1) > 1.0) > 0.25)
            layout = generate_layout(level, recorded_runs(root.parent / "operator-long" / "sim" / "bags",
                                                          level)[0]["layout_seed"])
            dist = planner.dist.numpy().astype(np.float64)
            straight = np.linalg.norm(cells[:, None] - cells[None], axis=2)
            i, j = np.nonzero(np.triu((straight < args.edge) & (np.abs(dist - straight) < 1e-3), 1))
            false = 0
            for a, b in zip(i, j):
                pa, pb = place[a], place[b]
                if np.isnan(pa).any() or np.isnan(pb).any():
                    continue
                if layout.room_at(*pa) is None or layout.room_at(*pb) is None:
                    continue
                false += int(layout.shortest_path_length(pa, pb) > np.linalg.norm(pa - pb) + args.detour)
            emit({"level": level, "seed": seed, "row": row, "cells": len(cells), "mixed_cells": mixed,
                  "edges": len(i), "false_edges": false}, args.out)


if __name__ == "__main__":
    main()
