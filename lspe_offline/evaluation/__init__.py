"""Closed-loop evaluation in the simulator (or any Gymnasium env with pose and goal in ``info``).

- :mod:`~lspe_offline.evaluation.rollout`: ``evaluate(EvaluateConfig)`` drives a policy through
  held-out layouts, or (``protocol="target"``) from new start/goal pairs in a recorded building, and
  writes metrics.json, heatmap.png, paths.png and frames.png.
- :mod:`~lspe_offline.evaluation.pairs`: the target protocol's start/goal pairs and step limits.
- :mod:`~lspe_offline.evaluation.metrics`: success (also by doors), SPL, steps to goal, collisions,
  coverage.
- :mod:`~lspe_offline.evaluation.agents`: what a rollout drives: a trained policy (``PolicyAgent``), or
  one of :mod:`~lspe_offline.evaluation.scripted`, the oracle, greedy, still and random references.
- :mod:`~lspe_offline.evaluation.plots`: coverage heatmaps (Fig. 2), frame strips, bars, curves.

The paper's comparison over methods × levels × seeds, which runs whole pipelines, lives above them
in :mod:`lspe_offline.benchmark`. Importing this package loads no simulator and opens no GL context.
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
