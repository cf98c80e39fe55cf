"""Closed-loop evaluation in the simulator (or any Gymnasium env with pose and goal in ``info``).

- :mod:`~lspe_offline.evaluation.rollout`: ``evaluate(EvaluateConfig)`` drives a policy through
  held-out layouts and writes metrics.json, heatmap.png and frames.png.
- :mod:`~lspe_offline.evaluation.metrics`: success, SPL, steps to goal, collisions, coverage.
- :mod:`~lspe_offline.evaluation.scripted`: the oracle, greedy, still and random reference policies.
- :mod:`~lspe_offline.evaluation.plots`: coverage heatmaps (Fig. 2), frame strips, bars, curves.
- :mod:`~lspe_offline.evaluation.benchmark`: ``run_benchmark(BenchmarkConfig)``, the paper's
  comparison (Table 1 form) over methods × levels × seeds.

Importing this package loads no simulator and opens no GL context.
"""

from lspe_offline.evaluation.metrics import EpisodeResult, spl, summarize
from lspe_offline.evaluation.rollout import (
           EVAL_SEED_BASE,
           EvaluateConfig,
           evaluate,
           heldout_layout_seeds,
)

__all__ = ["EVAL_SEED_BASE", "EpisodeResult", "EvaluateConfig", "evaluate", "heldout_layout_seeds",
           "spl", "summarize"]
