"""One building, one seed, a varied recording: LSPE on a same and on a changed deployment day, per encoder input.

The quick cut's sizes (``lspe-offline run``'s defaults: 30 runs of up to 60 s, 600 pretraining and
2000 policy steps, 50 new pairs) with ``appearance="varied"``, the rows ``lspe`` and ``lspe_changed``
(the same policy on a changed day), and the encoder input named on the command line. Prints both
success rates as JSON. The README's "Seeing through a change of light" table is two runs of it:

    python bench/day_ab.py base none 0 easy         # plain input
    python bench/day_ab.py robust per_image 0.3 easy  # per-image standardisation + colour jitter 0.3

    python bench/day_ab.py NAME IMAGE_NORM AUGMENT_COLOR LEVEL [--root runs/day-ab] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("name")
    ap.add_argument("image_norm", choices=["none", "per_image"])
    ap.add_argument("augment_color", type=float)
    ap.add_argument("level", choices=["easy", "medium", "hard"])
    ap.add_argument("--root", type=Path, default=Path("runs/day-ab"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    from lspe_offline.pipeline import PipelineConfig, run_methods

    cfg = PipelineConfig(out=args.root / f"{args.name}-{args.level}", level=args.level, seed=args.seed,
                         appearance="varied", image_norm=args.image_norm, augment_color=args.augment_color,
                         eval_max_steps=900, progress=False)
    result = run_methods(cfg, ["lspe", "lspe_changed"])
    print(json.dumps({m: {k: v["summary"][k] for k in ("success_rate", "collision_rate", "spl")}
                      for m, v in result["methods"].items()}))
    print("seconds", round(result["seconds"], 1))


if __name__ == "__main__":
    main()
