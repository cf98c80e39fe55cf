"""Place recognition: which recorded frames show the same place (loop-closure candidates).

A frame's *sequence descriptor* is its own descriptor and those of its ``window``
neighbours on either side along its run (places, ``stride`` frames apart),
concatenated and scaled so that the dot product of two of them is the cosine
similarity averaged along the two aligned sequences (SeqSLAM's diagonal): one
look-alike frame does not make a match, a stretch of look-alike frames does.
A pair of places (i, j) is a candidate when j is the most similar place of its
run to i, i the most similar place of its own run to j (mutual nearest
neighbours, up to one place either way), their similarity is at least
``min_similarity``, and they lie in different runs or ``min_gap`` frames apart
in one; each place keeps its ``per_place`` most similar candidates.
"""

from __future__ import annotations

import numpy as np
import torch


def sequence_descriptors(descriptors: np.ndarray, run_of: np.ndarray, window: int) -> np.ndarray:
    """[n, (2w+1)·D] from places [n, D] in run order: neighbours clamped at a run's ends, / √(2w+1)."""
    idx = np.arange(len(descriptors))
    bounds = np.searchsorted(run_of, np.arange(int(run_of.max()) + 2))
    first, last = bounds[run_of], bounds[run_of + 1] - 1
    parts = [descriptors[np.clip(idx + k, first, last)] for k in range(-window, window + 1)]
    return np.concatenate(parts, axis=1) / np.sqrt(2 * window + 1)


def best_per_run(seq: np.ndarray, run_of: np.ndarray, frame_of: np.ndarray, min_gap: int,
                 chunk: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """(index [n, R], similarity [n, R]): each place's most similar place in every run (its own run:
    ``min_gap`` frames away at least; −inf where there is none). Runs are contiguous in ``run_of``."""
    x = torch.from_numpy(np.ascontiguousarray(seq, dtype=np.float32))
    runs = int(run_of.max()) + 1
    bounds = np.searchsorted(run_of, np.arange(runs + 1))
    run_t, frame_t = torch.from_numpy(run_of), torch.from_numpy(frame_of)
    index = np.zeros((len(seq), runs), dtype=np.int64)
    similarity = np.full((len(seq), runs), -np.inf, dtype=np.float32)
    for lo in range(0, len(seq), chunk):
        hi = min(lo + chunk, len(seq))
        s = x[lo:hi] @ x.T
        near = (run_t[lo:hi, None] == run_t[None, :]) & ((frame_t[lo:hi, None] - frame_t[None, :]).abs() < min_gap)
        s[near] = -torch.inf
        for r in range(runs):
            a, b = bounds[r], bounds[r + 1]
            if a == b:
                continue
            best = s[:, a:b].max(dim=1)
            index[lo:hi, r] = best.indices.numpy() + a
            similarity[lo:hi, r] = best.values.numpy()
    return index, similarity


def propose_closures(descriptors: np.ndarray, run_of: np.ndarray, frame_of: np.ndarray, window: int,
                     min_similarity: float, min_gap: int, per_place: int) -> tuple[np.ndarray, np.ndarray]:
    """(pairs [K, 2] of place indices, i < j, similarity [K]): the candidates of the module docstring."""
    seq = sequence_descriptors(descriptors, run_of, window)
    index, similarity = best_per_run(seq, run_of, frame_of, min_gap)
    n, runs = index.shape
    query = np.repeat(np.arange(n), runs)
    match, sim = index.reshape(-1), similarity.reshape(-1)
    back = index[match, run_of[query]]
    mutual = (np.abs(back - query) <= 1) & (run_of[back] == run_of[query])
    ok = mutual & (sim >= min_similarity) & np.isfinite(sim)
    query, match, sim = query[ok], match[ok], sim[ok]
    # Each place's per_place most similar candidates: sort by (place, −similarity), rank within a place.
    order = np.lexsort((-sim, query))
    query, match, sim = query[order], match[order], sim[order]
    first = np.searchsorted(query, query)
    keep = (np.arange(len(query)) - first) < per_place
    pairs = np.sort(np.stack([query[keep], match[keep]], 1), axis=1)
    pairs, where = np.unique(pairs, axis=0, return_index=True)
    return pairs.reshape(-1, 2).astype(np.int64), sim[keep][where].astype(np.float32)
