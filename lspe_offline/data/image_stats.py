"""Exact per-channel statistics of uint8 images from 256-bin counts, for LeRobot's streaming encoder.

LeRobot's streaming video encoder (``_CameraEncoderThread``) feeds every
frame's pixels, as ``(H*W, C)`` uint8 rows, to ``RunningQuantileStats.update``,
which runs ``np.histogram`` over 5,000 float bins per channel per frame: 0.78 ms
a 64x64 frame here, the largest cost of a conversion that is not part of the
raw limit (``bench/convert.py``). A uint8 channel has only 256 values, so its
exact histogram is one ``np.bincount``, and min, max, mean, std and every
quantile follow from the counts, exactly instead of from binned floats.

:func:`uint8_stats_class` returns a subclass of LeRobot's own class that
takes this path for 2-d uint8 batches and defers to LeRobot for anything else
(float state vectors, depth), so the statistics LeRobot writes keep their
keys, shapes and meaning; ``tests/data/test_convert.py`` checks them against
LeRobot's own class on the same frames.
"""

from __future__ import annotations

from typing import Any

import numpy as np

LEVELS = 256


def counts_of(batch: np.ndarray) -> np.ndarray:
    """``(C, 256)`` counts of each channel's values in a ``(N, C)`` uint8 batch."""
    channels = batch.shape[1]
    offsets = np.arange(channels, dtype=np.int32) * LEVELS
    flat = (batch.astype(np.int32) + offsets).ravel()
    return np.bincount(flat, minlength=channels * LEVELS).reshape(channels, LEVELS)


def stats_from_counts(counts: np.ndarray, quantiles: list[float]) -> dict[str, np.ndarray]:
    """min, max, mean, std, count and ``q{NN}`` per channel of ``(C, 256)`` counts.

    A quantile is the smallest value whose cumulative count reaches ``q * count``,
    which is what LeRobot's histogram interpolation converges to on integer data.
    """
    values = np.arange(LEVELS, dtype=np.float64)
    total = counts.sum(axis=1)
    n = float(total[0])
    present = counts > 0
    mean = counts @ values / n
    var = np.maximum(counts @ values**2 / n - mean**2, 0.0)
    cum = np.cumsum(counts, axis=1)
    stats: dict[str, np.ndarray] = {
        "min": np.argmax(present, axis=1).astype(np.float32),
        "max": (LEVELS - 1 - np.argmax(present[:, ::-1], axis=1)).astype(np.float32),
        "mean": mean.astype(np.float32),
        "std": np.sqrt(var).astype(np.float32),
        "count": np.array([int(n)]),
    }
    for q in quantiles:
        idx = [int(np.searchsorted(row, q * n)) for row in cum]
        stats[f"q{int(q * 100):02d}"] = np.minimum(idx, LEVELS - 1).astype(np.float64)
    return stats


def uint8_stats_class(base: type) -> type:
    """A subclass of LeRobot's ``RunningQuantileStats`` with the exact uint8 path."""

    class Uint8ChannelStats(base):  # type: ignore[misc, valid-type]
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self._counts: np.ndarray | None = None

        def update(self, batch: np.ndarray) -> None:
            exact = batch.dtype == np.uint8 and batch.ndim == 2 and self._count == 0
            if self._counts is not None or exact:
                if batch.dtype != np.uint8 or batch.ndim != 2:
                    raise ValueError("a uint8 statistics stream got a non-uint8 batch")
                counts = counts_of(batch)
                self._counts = counts if self._counts is None else self._counts + counts
                return
            super().update(batch)

        def get_statistics(self) -> dict[str, np.ndarray]:
            if self._counts is None:
                return super().get_statistics()
            if self._counts[0].sum() < 2:
                raise ValueError("Cannot compute statistics for less than 2 vectors.")
            return stats_from_counts(self._counts, list(self._quantile_list))

    Uint8ChannelStats.__qualname__ = f"Uint8ChannelStats({base.__name__})"
    return Uint8ChannelStats
