"""Place recognition (lspe_offline/mapping/places.py)."""

from __future__ import annotations

import numpy as np

from lspe_offline.mapping.places import propose_closures, sequence_descriptors


def unit(x):
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def test_sequence_similarity_is_the_mean_cosine_along_the_two_sequences():
    rng = np.random.default_rng(0)
    d = unit(rng.normal(size=(20, 8)))
    run = np.repeat([0, 1], 10)
    seq = sequence_descriptors(d, run, window=2)
    i, j = 4, 13
    assert np.isclose(seq[i] @ seq[j], np.mean([d[i + k] @ d[j + k] for k in range(-2, 3)]))
    # at a run's ends the neighbours stop at the run's own first / last place
    assert np.isclose(seq[0] @ seq[10], np.mean([d[max(k, 0)] @ d[10 + max(k, 0)] for k in range(-2, 3)]))
    assert np.allclose(np.linalg.norm(sequence_descriptors(d, run, 0), axis=1), 1.0)


def test_a_look_alike_stretch_makes_a_closure_and_a_lone_look_alike_frame_does_not():
    rng = np.random.default_rng(1)
    d = unit(rng.normal(size=(60, 16)))
    run = np.repeat([0, 1, 2], 20)
    frame = np.tile(np.arange(20) * 5, 3)
    d[25:30] = d[5:10]  # run 1 sees five places of run 0 again
    d[50] = d[15]  # one frame of run 2 looks like one of run 0
    pairs, sim = propose_closures(d, run, frame, window=1, min_similarity=0.45, min_gap=150, per_place=3)
    got = {tuple(p) for p in pairs}
    assert {(6, 26), (7, 27), (8, 28)} <= got
    assert (15, 50) not in got
    assert all(run[a] != run[b] for a, b in pairs) and (sim >= 0.45).all()


def test_within_a_run_only_places_min_gap_frames_apart_close():
    rng = np.random.default_rng(2)
    d = unit(rng.normal(size=(40, 16)))
    d[30:35] = d[2:7]  # 140 frames later (5 frames a place)...
    d[12:17] = d[2:7] + 0.01  # ...and 50 frames later
    run, frame = np.zeros(40, dtype=np.int64), np.arange(40) * 5
    pairs, _ = propose_closures(d, run, frame, window=1, min_similarity=0.45, min_gap=100, per_place=3)
    assert len(pairs) and all(frame[b] - frame[a] >= 100 for a, b in pairs)
    assert (4, 32) in {tuple(p) for p in pairs}
