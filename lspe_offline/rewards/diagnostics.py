"""What a relabelled bonus tracks: visit rarity of the place it leads to, and the motion it rewards.

An exploration bonus is meant to be high where the data is thin. With poses
in the dataset (every converted bag and the simulator have them) that can be
measured instead of assumed: each transition t → t+1 is placed by the visit
count of the grid cell its s_{t+1} lies in (frames of the whole dataset in
that cell), and :func:`bonus_diagnostics` reports

- ``rare_common_ratio``: mean bonus over the quarter of transitions into the
  least visited cells, divided by the mean over the quarter into the most
  visited (> 1: higher where the robot rarely went; the start room, where
  every run begins, is the most visited);
- ``spearman_visits``: rank correlation of bonus and visit count (< 0: higher
  where rarer);
- ``spearman_speed`` / ``spearman_turn``: rank correlation of bonus with the
  commanded |forward speed| and |yaw rate|, the confounds a latent-motion
  bonus is prone to (an encoder whose latent encodes the action rewards
  turning, wherever it happens);
- ``rare_common_ratio_low_turn``: the rare/common ratio among transitions whose
  |yaw rate| is at most the median, the same places with the turning confound
  held down.

``relabel`` stores the result in ``relabel.json`` under ``diagnostics``;
episode ends (no successor, no bonus) are left out.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def rank(values: np.ndarray) -> np.ndarray:
    """Ranks 1..n with ties given their average rank (what Spearman's ρ needs)."""
    values = np.asarray(values, dtype=np.float64)
    order = np.argsort(values, kind="mergesort")
    ranks = np.empty(len(values), dtype=np.float64)
    ranks[order] = np.arange(1, len(values) + 1)
    _, inverse, counts = np.unique(values, return_inverse=True, return_counts=True)
    sums = np.bincount(inverse, weights=ranks)
    return (sums / counts)[inverse]


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation (NaN when either side is constant)."""
    ra, rb = rank(a), rank(b)
    if ra.std() == 0 or rb.std() == 0:
        return float("nan")
    return float(np.corrcoef(ra, rb)[0, 1])


def cell_visits(xy: np.ndarray, cell: float) -> np.ndarray:
    """Frames of the dataset in each frame's ``cell``-metre grid cell, per frame."""
    keys = np.floor(np.asarray(xy, dtype=np.float64) / cell).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    return counts[inverse.reshape(-1)]


def _ratio(bonus: np.ndarray, rare: np.ndarray, common: np.ndarray) -> float:
    if not rare.any() or not common.any() or bonus[common].mean() <= 0:
        return float("nan")
    return float(bonus[rare].mean() / bonus[common].mean())


def bonus_diagnostics(bonus: np.ndarray, successor: np.ndarray, pose: np.ndarray | None,
                      action: np.ndarray | None = None, cell: float = 1.0) -> dict[str, Any] | None:
    """The measures of the module docstring, or None without usable poses (NaN or missing).

    A measure that is undefined (a constant bonus has no ranks, a zero one no ratio) is None.
    """
    if pose is None or len(pose) == 0 or np.asarray(pose).shape[-1] < 2:
        return None
    xy = np.asarray(pose, dtype=np.float64)[:, :2]
    ok = successor >= 0
    if not np.isfinite(xy).all() or ok.sum() < 8:
        return None
    visits = cell_visits(xy, cell)[successor[ok]]
    b = np.asarray(bonus, dtype=np.float64)[ok]
    rare, common = visits <= np.quantile(visits, 0.25), visits >= np.quantile(visits, 0.75)
    out: dict[str, Any] = {
        "cell_m": cell,
        "cells": int(len(np.unique(np.floor(xy / cell), axis=0))),
        "rare_common_ratio": _ratio(b, rare, common),
        "spearman_visits": spearman(b, visits),
    }
    if action is not None and np.asarray(action).shape[-1] >= 2:
        act = np.abs(np.asarray(action, dtype=np.float64)[ok])
        out["spearman_speed"] = spearman(b, act[:, 0])
        out["spearman_turn"] = spearman(b, act[:, 1])
        calm = act[:, 1] <= np.median(act[:, 1])
        out["rare_common_ratio_low_turn"] = _ratio(b, rare & calm, common & calm)
    # NaN (a constant bonus has no ranks) is not JSON: it is written as null.
    return {k: None if isinstance(v, float) and not np.isfinite(v) else v for k, v in out.items()}
