"""Diagnostic (issue #24): how a map driver's travels ended, per seed of an exploration benchmark row.

A map driver (``erf-map``, ``erf-doors``, ...) travels to a place of its policy's map, carried by that
policy; a travel arrives, is blocked (``travel_bumps`` blocked steps) or times out, and "again" counts
the travels that set out for the place a failed travel had. The session's ledger (``explore.json``)
holds these counts per run. A folder recorded before the ledger held them is explored again, with
the same settings (its ``config.yaml``; ``--driver`` swaps the driver), into ``--rerun``'s folder,
which is what the folder's bags would have said: the session is deterministic given its seed.

    python bench/explore_travels.py --root runs/bench-explore-doors --row explore-erf-doors --seeds 0 2 4 \\
        --rerun runs/travels
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def explore_again(config: Path, out: Path, driver: str | None) -> dict:
    """Run the session ``config`` describes again into ``out`` (``driver`` swapped in), its ledger back."""
    from lspe_offline.config import from_dict, load_yaml
    from lspe_offline.explore.session import ExploreConfig, explore

    raw = load_yaml(config) | {"out": str(out), "progress": False}
    explore(from_dict(ExploreConfig, raw | ({"driver": driver} if driver else {}), source=str(config)))
    return json.loads((out / "explore.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, required=True, help="an explore_success.py output folder")
    ap.add_argument("--row", required=True, help="the row's folder name, e.g. explore-erf-doors")
    ap.add_argument("--level", default="hard")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--rerun", type=Path, help="where to explore again a folder whose ledger has no travels")
    ap.add_argument("--driver", help="explore again with this driver instead of the folder's")
    args = ap.parse_args()
    from lspe_offline.explore.drivers import TRAVEL_ENDS
    from lspe_offline.explore.session import ledger_travels

    table = []
    for seed in args.seeds:
        bags = args.root / args.level / f"seed-{seed}" / args.row / "explore" / "bags"
        ledger = json.loads((bags / "explore.json").read_text())
        counts = None if args.driver else ledger_travels(ledger)
        if counts is None:
            if args.rerun is None:
                raise SystemExit(f"{bags / 'explore.json'}: no travels in its ledger; pass --rerun FOLDER")
            out = args.rerun / f"{args.row}-{args.driver or 'same'}-seed-{seed}"
            if out.exists():
                raise SystemExit(f"{out}: exists; remove it or pick another --rerun folder")
            counts = ledger_travels(explore_again(bags / "config.yaml", out, args.driver))
            if counts is None:
                raise SystemExit(f"{bags}: driver {ledger['runs'][0]['driver']} is not a map driver")
        table.append((seed, counts))
    print("| seed | travels | " + " | ".join(TRAVEL_ENDS) + " | arrived share |")
    print("|---|---|" + "---|" * len(TRAVEL_ENDS) + "---|")
    for seed, counts in table:
        n = counts["arrived"] + counts["blocked"] + counts["timed out"]
        print(f"| {seed} | {n} | " + " | ".join(str(counts[k]) for k in TRAVEL_ENDS)
              + f" | {counts['arrived'] / max(n, 1):.2f} |")


if __name__ == "__main__":
    main()
