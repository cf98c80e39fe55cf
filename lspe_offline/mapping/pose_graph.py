"""The map of a recording: drifting odometry and place recognition joined in one GTSAM pose graph.

Steps of :func:`build_map` (``MapConfig`` names the knobs):

1. *Frame.* ``run``: every run's odometry has its own origin (a Go2 restarts at
   (0, 0, 0) at power-up); ``session``: all runs share one odometry frame.
   ``auto`` picks ``run`` when the first run starts within 0.5 m / 20° of the
   origin and at least half the others do or *continue* the run before them
   (any other run is then a frame of its own, placed by its closures). A run
   continues the one before when it starts away from the origin but within
   :data:`CONTINUE_M` of where that one ended, in odometry (any heading): the robot stayed powered and stood there,
   or was turned about where it stood (the IMU felt the turn), as
   ``lspe-offline explore`` records. In the run frame, a chain of runs each
   continuing the one before shares one odometry frame: it is placed as one
   unit in step 4, and its runs are joined across each gap by the odometry's
   own difference (``session_link``), so a run no closure reaches stays on the
   map through its neighbours.
2. *Places.* Every ``stride``-th frame of a run (and its last) is a node of the
   graph; consecutive nodes of a run are joined by the odometry between them
   (:func:`odometry_sigmas`). In the session frame, consecutive runs are joined
   by a looser factor: the odometry's own difference across the gap.
3. *Loop closures* from place recognition (:mod:`.places`): the relative pose
   is the identity (same place, same view), with ``closure_sigma``.
4. *Consensus* (:func:`join_runs`). Each closure between runs a and b implies
   where b's odometry frame lies in a's; the alignment most distinct places
   agree on (:func:`pair_alignment`: RANSAC, refitted) makes the pair an edge
   when ``min_inliers`` closures at ``min_places`` places agree. Kruskal's
   maximum spanning tree joins groups of runs, each join re-voted by all the
   closures between the two groups, then every run is re-voted by all its
   closures (a look-alike room is one place, outvoted by the rest); session
   links join what closures cannot. Then, in the run frame, the cycle check
   (``cycle_check``, :func:`confirmed_runs`): a run whose edges to the rest of
   its group disagree with where it is placed more than they agree is left
   out. Runs outside the largest group are left out of the map, never merged
   blindly. A closure goes into the graph when the initial guess puts its two
   ends within the consensus tolerance.
5. *Optimisation.* Levenberg–Marquardt with a robust kernel (Cauchy by
   default) on the closures; a closure is *kept* when its whitened residual
   is under ``kept_residual``, and the graph is solved again with the kept
   closures only. Frames between nodes follow their node by the odometry.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Literal

import gtsam
import numpy as np

from lspe_offline.mapping.places import propose_closures
from lspe_offline.mapping.trajectory_error import trajectory_error
from lspe_offline.se2 import compose, inverse, relative, wrap

LOG = logging.getLogger(__name__)


@dataclass
class MapConfig:
    """How :func:`build_map` builds the map; bench/mapping.py measured the defaults (its docstring)."""

    frame: Literal["auto", "run", "session"] = "auto"
    """run: each run's odometry has its own origin; session: one frame for all runs (consecutive runs
    linked by a loose factor); auto: run when every run starts within 0.5 m / 20° of (0, 0, 0)."""
    odometry: Literal["drifting", "exact"] = "drifting"
    """drifting: the noise model below (a Go2's); exact: the odometry is the truth (the simulator's
    default), so the chains are held rigid (:data:`EXACT_ODOMETRY`) and closures only place runs."""
    stride: int = 5
    """Frames between the graph's nodes and the places recognised (0.5 s at 10 Hz)."""
    window: int = 1
    """Places on either side averaged into a sequence similarity (±0.5 s at stride 5, 10 Hz)."""
    min_similarity: float = 0.45
    """Least sequence-averaged cosine similarity of a closure candidate."""
    min_gap: int = 150
    """Least frames between the two ends of a closure within one run (15 s at 10 Hz)."""
    closures_per_place: int = 3
    """Candidates each place keeps, most similar first (one per other run at most)."""
    closure_sigma: tuple[float, float, float] = (0.3, 0.3, 0.15)
    """(m, m, rad) of a closure's identity pose: a best match localises to 0.14 m median (README)."""
    robust: Literal["cauchy", "huber", "none"] = "cauchy"
    """The closures' robust kernel; none: plain least squares (only to show what the kernel does)."""
    robust_constant: float = 1.0
    """The kernel's constant, in whitened units (sigmas)."""
    reject: bool = True
    """Reject closures that disagree with their runs' consensus (or the initial guess) before solving."""
    min_inliers: int = 3
    """Agreeing closures that join two runs."""
    min_places: int = 3
    """Distinct places (stretches, below) the agreeing closures of two runs must span to join them: a
    look-alike room makes closures at one place of each run only. 3, not 2: with a barely trained
    encoder 2 joined runs wrongly (bench/results/mapping-2026-12-18)."""
    stretch: int = 15
    """(frames) agreeing closures whose ends lie within one such span of a run count as one place
    when alignments compete (1.5 s at 10 Hz: a look-alike room is one place however many closures)."""
    consensus_xy: float = 1.0
    """(m) a closure agrees with an alignment when its two ends land this close..."""
    consensus_yaw: float = 0.35
    """(rad) ...and this close in heading."""
    cycle_check: bool = False
    """Run frame: leave out of the map the runs whose place the cycles through their group contradict
    (:func:`confirmed_runs`); off: every run Kruskal joined stays. On 15 varied-appearance buildings
    ATE RMSE median 0.92 → 0.49 m, worst 4.35 → 4.08 m, runs joined 434 → 405 of 450
    (bench/results/map-consistency-2026-12-22.md). Off by default until the benchmarks' success
    rates are measured with it (``train-policy --map-cycle-check`` turns it on)."""
    cycle_slack: float = 2.0
    """An edge agrees with its runs' placement within this many times the consensus tolerance (two
    alignments' errors add up along a cycle)."""
    drift_per_metre: float = 0.05
    """Within a run, the agreement tolerance grows by this share of the path between the two ends."""
    kept_residual: float = 3.0
    """A closure is kept when its whitened residual (in sigmas, 3 dof) is under this after solving."""
    odom_step: tuple[float, float] = (0.002, 0.002)
    """(m, rad) odometry noise per step."""
    odom_per_metre: float = 0.03
    """Odometry translation error per metre driven (a Go2's few % of scale error)."""
    odom_per_radian: float = 0.03
    """Odometry heading error per radian turned."""
    gyro_bias: float = math.radians(2.0) / 60.0
    """(rad/s) heading creep allowed for: the issue's Go2, 2° a minute."""
    fps: float = 10.0
    """Frames per second of the input (the dataset's 10 Hz)."""
    session_link: tuple[float, float, float] = (0.1, 0.1, 0.02)
    """(m, m, rad) sigma of the factor across the gap between consecutive runs (session frame): 0.5 m
    let closures move whole runs, and six 10-run synthetic sessions came out worse than their raw
    odometry in three; with 0.1 m better in all six (ATE 0.06–0.12 m against raw 0.10–0.22 m)."""
    max_iterations: int = 100
    seed: int = 0
    """RANSAC's sampling of hypotheses (pairs with more than 64 closures)."""


EXACT_ODOMETRY = {"odom_step": (1e-4, 1e-4), "odom_per_metre": 0.0, "odom_per_radian": 0.0, "gyro_bias": 0.0,
                  "session_link": (1e-3, 1e-3, 1e-4)}
"""The noise model of ``odometry="exact"``: with the drifting one, closures (identity poses between
frames 0.1–0.3 m apart) bend an exact chain by 0.26–0.46 m at most (three synthetic 10-run sessions)."""


@dataclass
class RecordingMap:
    pose: np.ndarray
    """[N, 3] float64 optimised (x, y, yaw) per input frame in the map frame; NaN rows for left-out runs."""
    in_map: np.ndarray
    """[N] bool."""
    closures: np.ndarray
    """[K, 2] int64 input-frame rows of the proposed closures."""
    kept: np.ndarray
    """[K] bool: the closure agreed with the consensus and with the solved map."""
    report: dict = field(default_factory=dict)


CONTINUE_M = 0.5
"""(m) A run that starts away from its odometry's origin, this close to where the run before it ended
(in odometry), continues that run's odometry (:func:`continuing_runs`)."""


def at_origin(first: np.ndarray) -> np.ndarray:
    """[R] bool: the first poses [R, 3] that are within 0.5 m and 20° of (0, 0, 0), a power-up's.

    A converted run's first frame is the first camera image on the frame grid, a frame or two after the
    odometry restarted, by when the robot may have moved a little (turning in place at 1.5 rad/s: 17° in
    0.2 s)."""
    return (np.hypot(first[:, 0], first[:, 1]) <= 0.5) & (np.abs(wrap(first[:, 2])) <= math.radians(20.0))


def continuing_runs(odom_pose: np.ndarray, first_rows: np.ndarray) -> np.ndarray:
    """[R] bool: run r continues run r − 1's odometry (the module docstring, step 1): it starts away
    from the origin, within :data:`CONTINUE_M` of run r − 1's last pose; any heading (an operator may
    have turned the robot about where it stood). Rows sorted by (run, frame); run 0 continues nothing."""
    first = odom_pose[first_rows]
    last = odom_pose[first_rows[1:] - 1]
    out = np.zeros(len(first_rows), dtype=bool)
    out[1:] = ~at_origin(first[1:]) & (np.hypot(*(first[1:, :2] - last[:, :2]).T) <= CONTINUE_M)
    return out


def detect_frame(odom_pose: np.ndarray, first_rows: np.ndarray) -> str:
    """run when the first run starts at (0, 0, 0) (:func:`at_origin`) and at least half the others do
    or continue the run before them (:func:`continuing_runs`), else session: runs that share one frame
    start at (0, 0, 0) only by chance, and an operator who carries the robot elsewhere between runs
    sets it down where the last run did not end. In the run frame, a run that does neither is a frame
    of its own, placed by its closures like a restarted run: a chain of explored runs breaks where a
    run's last frames were cut (``convert`` ends an episode where its odometry reaches the run's goal),
    and that must not put the operator's restarted runs into one shared frame."""
    origin = at_origin(odom_pose[first_rows])
    own = (origin | continuing_runs(odom_pose, first_rows))[1:]
    return "run" if bool(origin[0]) and 2 * int(own.sum()) >= len(own) else "session"


def odometry_sigmas(pose: np.ndarray, cfg: MapConfig) -> np.ndarray:
    """[n-1, 3] sigmas of the odometry between consecutive frames of one run: per step, per metre driven,
    per radian turned and the gyro bias over the step."""
    step = relative(pose[:-1], pose[1:])
    metres = np.hypot(step[:, 0], step[:, 1])
    xy = np.hypot(cfg.odom_step[0], cfg.odom_per_metre * metres)
    yaw = np.sqrt(cfg.odom_step[1] ** 2 + (cfg.odom_per_radian * np.abs(step[:, 2])) ** 2
                  + (cfg.gyro_bias / cfg.fps) ** 2)
    return np.stack([xy, xy, yaw], 1)


def agrees(a: np.ndarray, b: np.ndarray, xy: float | np.ndarray, yaw: float | np.ndarray) -> np.ndarray:
    """Whether poses a and b (rows, broadcasting) lie within xy metres and yaw radians of each other."""
    return (np.hypot(a[..., 0] - b[..., 0], a[..., 1] - b[..., 1]) < xy) & (np.abs(wrap(a[..., 2] - b[..., 2])) < yaw)


def support(inliers: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """[H] how many distinct places agree: the fewer, over the two ends, of the distinct stretches
    (``ends`` [K, 2] ids) the inlier closures ([H, K] or [K]) touch. A look-alike room is one
    stretch of each run however many closures it makes; true overlaps are spread along the runs."""
    inliers = np.atleast_2d(inliers)
    out = np.zeros(len(inliers), dtype=np.int64)
    for h, row in enumerate(inliers):
        out[h] = min(len(np.unique(ends[row, 0])), len(np.unique(ends[row, 1])))
    return out


def fit_alignment(pi: np.ndarray, pj: np.ndarray) -> np.ndarray:
    """A with A ∘ pj ≈ pi (least squares): the rotation from the points' layout (2-D Kabsch) when they
    spread over a metre or more, else the mean of the closures' own heading differences."""
    ci, cj = pi[:, :2].mean(0), pj[:, :2].mean(0)
    qi, qj = pi[:, :2] - ci, pj[:, :2] - cj
    if np.sqrt((qj ** 2).sum(1).mean()) >= 1.0:
        yaw = math.atan2((qj[:, 0] * qi[:, 1] - qj[:, 1] * qi[:, 0]).sum(), (qj * qi).sum())
    else:
        d = wrap(pi[:, 2] - pj[:, 2])
        yaw = math.atan2(np.sin(d).mean(), np.cos(d).mean())
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([*(ci - np.array([[c, -s], [s, c]]) @ cj), yaw])


def pair_alignment(pi: np.ndarray, pj: np.ndarray, ends: np.ndarray, cfg: MapConfig,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(A = T_a⁻¹ T_b, inlier mask [K]) from closures whose ends are pi (run a's odometry) and pj (run
    b's), ``ends`` their stretch ids: RANSAC over the alignments the closures imply, each of the 8
    most agreed on refitted to its agreeing closures twice (:func:`fit_alignment`), and the one
    agreed on at the most distinct places (:func:`support`; then by closures) wins."""
    implied = compose(pi, inverse(pj))  # each closure's A: T_a pi = T_b pj
    hyp = implied if len(implied) <= 64 else implied[rng.choice(len(implied), 64, replace=False)]
    votes = agrees(pi[None], compose(hyp[:, None], pj[None]), cfg.consensus_xy, cfg.consensus_yaw)
    best = (-1, -1, None, None)
    for h in np.argsort(-votes.sum(1))[:8]:
        align, inl = hyp[h], votes[h]
        for _ in range(2):
            align = fit_alignment(pi[inl], pj[inl])
            inl = agrees(pi, compose(align, pj), cfg.consensus_xy, cfg.consensus_yaw)
            if not inl.any():
                break
        score = (int(support(inl, ends)[0]), int(inl.sum()))
        if score > best[:2]:
            best = (*score, align, inl)
    return best[2], best[3]


def revote_runs(pose: np.ndarray, nodes: Nodes, pairs: np.ndarray, group: np.ndarray, run_frame: np.ndarray,
                cfg: MapConfig, rng: np.random.Generator) -> None:
    """Each run placed again, in place, by the vote of its closures to the other runs of its group,
    when that agrees with more of them than where it is: a run that two look-alike stretches merged
    wrongly early on goes back where the other runs say it is."""
    ra, rb = nodes.run[pairs[:, 0]], nodes.run[pairs[:, 1]]
    for r in range(len(group)):
        k = np.flatnonzero(((ra == r) ^ (rb == r)) & (group[ra] == group[rb]) & (group[ra] == group[r]))
        if len(k) < cfg.min_inliers:
            continue
        mine = np.where(ra[k] == r, pairs[k, 0], pairs[k, 1])
        other = np.where(ra[k] == r, pairs[k, 1], pairs[k, 0])
        p_other = compose(run_frame[nodes.run[other]], pose[nodes.row[other]])
        p_mine = pose[nodes.row[mine]]
        ends = np.stack([nodes.stretch[other], nodes.stretch[mine]], 1)
        now = agrees(p_other, compose(run_frame[r], p_mine), cfg.consensus_xy, cfg.consensus_yaw)
        align, inl = pair_alignment(p_other, p_mine, ends, cfg, rng)
        if (support(inl, ends)[0], inl.sum()) > (support(now, ends)[0], now.sum()):
            run_frame[r] = align


def run_edges(pose: np.ndarray, nodes: Nodes, pairs: np.ndarray, frame: str, runs: int, cfg: MapConfig,
              rng: np.random.Generator) -> list[tuple[float, int, int, np.ndarray, np.ndarray]]:
    """(weight, a, b, A = T_a⁻¹ T_b, at) for each pair of runs whose closures agree (:func:`pair_alignment`
    on the two runs' own odometry) at ``min_places`` places with ``min_inliers`` closures, weighed
    by places, then closures; in the session frame consecutive runs too, lighter than any. ``at``:
    the agreeing closures' mean position in b's odometry (where the alignment was measured)."""
    ra, rb = nodes.run[pairs[:, 0]], nodes.run[pairs[:, 1]]
    edges = [(0.5, r, r + 1, np.zeros(3), np.zeros(3)) for r in range(runs - 1)] if frame == "session" else []
    keys = ra * runs + rb
    for key in np.unique(keys[ra != rb]):
        k = np.flatnonzero(keys == key)
        if len(k) >= cfg.min_inliers:
            ends = np.stack([nodes.stretch[pairs[k, 0]], nodes.stretch[pairs[k, 1]]], 1)
            pj = pose[nodes.row[pairs[k, 1]]]
            align, inl = pair_alignment(pose[nodes.row[pairs[k, 0]]], pj, ends, cfg, rng)
            places = support(inl, ends)[0]
            if inl.sum() >= cfg.min_inliers and places >= cfg.min_places:
                weight, at = float(places + inl.sum() / (len(k) + 1)), np.array([*pj[inl, :2].mean(0), 0.0])
                edges.append((weight, int(key // runs), int(key % runs), align, at))
    return edges


def confirmed_runs(group: np.ndarray, run_frame: np.ndarray, edges: list, cfg: MapConfig) -> np.ndarray:
    """``group`` with the runs whose place cycles contradict each moved to a group of its own. Every
    edge a→b within a group closes a cycle with the spanning tree that placed a and b; it agrees when
    G_a A_ab puts b's agreeing closures (their mean) within ``cycle_slack`` times the consensus
    tolerance of where G_b does. The run whose edges disagree by the most weight beyond those that
    agree goes first, then the next with the edges left, until every run is agreed with at least as
    much as not. What it catches: a run that a false edge, or the closures' votes, placed where its
    other edges say it is not; what it cannot: a run whose only edge is false (no cycle), nor a false
    alignment that a whole set of edges agrees on (two look-alike corridors, bench/results/
    map-consistency-2026-12-22.md)."""
    group = group.copy()
    xy, yaw = cfg.cycle_slack * cfg.consensus_xy, cfg.cycle_slack * cfg.consensus_yaw
    while True:
        score = np.zeros(len(group))  # weight disagreeing minus agreeing
        for w, a, b, align, at in edges:
            if group[a] == group[b]:
                ok = agrees(compose(compose(run_frame[a], align), at), compose(run_frame[b], at), xy, yaw)
                score[[a, b]] += -w if ok else w
        worst = int(score.argmax())
        if score[worst] <= 0:
            return group
        group[worst] = len(group) + worst  # an id no group has


def kruskal_placement(pose: np.ndarray, nodes: Nodes, pairs: np.ndarray, edges: list, runs: int,
                      cfg: MapConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(each run's frame in its group's [R, 3], group of each run [R]): Kruskal's maximum spanning
    tree, heaviest edge first, each join by the vote of all the closures between the two groups when
    they agree at ``min_places`` places (the edge's own alignment otherwise); then every run placed
    again by all its closures (:func:`revote_runs`)."""
    ra, rb = nodes.run[pairs[:, 0]], nodes.run[pairs[:, 1]]
    group, run_frame = np.arange(runs), np.zeros((runs, 3))
    for _, a, b, align, _ in edges:
        if group[a] == group[b]:
            continue
        ga, gb = group[a], group[b]
        k = np.flatnonzero(((group[ra] == ga) & (group[rb] == gb)) | ((group[ra] == gb) & (group[rb] == ga)))
        joined = compose(compose(run_frame[a], align), inverse(run_frame[b]))  # G_a⁻¹ G_b by this edge
        if len(k) >= cfg.min_inliers:
            flip = group[ra[k]] != ga  # every closure from group a to group b
            i, j = np.where(flip, pairs[k, 1], pairs[k, 0]), np.where(flip, pairs[k, 0], pairs[k, 1])
            ends = np.stack([nodes.stretch[i], nodes.stretch[j]], 1)
            vote, inl = pair_alignment(compose(run_frame[nodes.run[i]], pose[nodes.row[i]]),
                                       compose(run_frame[nodes.run[j]], pose[nodes.row[j]]), ends, cfg, rng)
            if inl.sum() >= cfg.min_inliers and support(inl, ends)[0] >= cfg.min_places:
                joined = vote
        moved = group == gb
        run_frame[moved] = compose(joined, run_frame[moved])
        group[moved] = ga
    for _ in range(2):
        revote_runs(pose, nodes, pairs, group, run_frame, cfg, rng)
    return run_frame, group


def join_runs(pose: np.ndarray, nodes: Nodes, pairs: np.ndarray, frame: str, runs: int,
              frames_per_run: np.ndarray, cfg: MapConfig) -> tuple[np.ndarray, np.ndarray, int]:
    """(each run's odometry frame in the map [R, 3], in-map mask [R], the origin run):
    :func:`kruskal_placement` over :func:`run_edges`, heaviest first, then in the run frame the cycle
    check (``cycle_check``, :func:`confirmed_runs`; in the session frame the odometry itself links
    the runs). The group with the most frames is the map, its longest run the origin (the map's
    frame is that run's odometry frame)."""
    rng = np.random.default_rng(cfg.seed)
    edges = sorted(run_edges(pose, nodes, pairs, frame, runs, cfg, rng), key=lambda e: -e[0])
    run_frame, group = kruskal_placement(pose, nodes, pairs, edges, runs, cfg, rng)
    if cfg.cycle_check and frame == "run":
        group = confirmed_runs(group, run_frame, edges, cfg)
    sizes = np.bincount(group, weights=frames_per_run)
    in_map = group == int(sizes.argmax())
    origin = int(np.flatnonzero(in_map)[frames_per_run[in_map].argmax()])
    run_frame = compose(inverse(run_frame[origin]), run_frame)
    run_frame[~in_map] = np.nan
    return run_frame, in_map, origin


def robust_noise(sigmas, cfg: MapConfig):
    base = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, dtype=np.float64))
    if cfg.robust == "none":
        return base
    kernel = {"cauchy": gtsam.noiseModel.mEstimator.Cauchy,
              "huber": gtsam.noiseModel.mEstimator.Huber}[cfg.robust].Create(cfg.robust_constant)
    return gtsam.noiseModel.Robust.Create(kernel, base)


def solve(initial: np.ndarray, between: list[tuple[int, int, np.ndarray, np.ndarray]],
          closures: np.ndarray, anchor: int, cfg: MapConfig) -> np.ndarray:
    """[n, 3] node poses by Levenberg–Marquardt from ``initial`` (NaN rows: not in the graph):
    Gaussian between-factors (i, j, measured, sigmas), identity closures [K, 2] with the robust kernel,
    and a prior holding ``anchor`` where it starts (the gauge)."""
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for k in np.flatnonzero(~np.isnan(initial[:, 0])):
        values.insert(int(k), gtsam.Pose2(*initial[k]))
    graph.add(gtsam.PriorFactorPose2(anchor, gtsam.Pose2(*initial[anchor]),
                                     gtsam.noiseModel.Diagonal.Sigmas(np.full(3, 1e-4))))
    for i, j, measured, sigmas in between:
        if not (values.exists(int(i)) and values.exists(int(j))):
            continue  # a run left out of the map
        graph.add(gtsam.BetweenFactorPose2(int(i), int(j), gtsam.Pose2(*measured),
                                           gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
    noise, same = robust_noise(cfg.closure_sigma, cfg), gtsam.Pose2()
    for i, j in closures:
        graph.add(gtsam.BetweenFactorPose2(int(i), int(j), same, noise))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.max_iterations)
    params.setRelativeErrorTol(1e-6)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    out = np.full_like(initial, np.nan)
    out[np.array(result.keys(), dtype=np.int64)] = gtsam.utilities.extractPose2(result)
    return out


def closure_residuals(node_pose: np.ndarray, closures: np.ndarray, cfg: MapConfig) -> np.ndarray:
    """[K] whitened norm of each identity closure's residual in the solved map."""
    if not len(closures):
        return np.zeros(0)
    d = relative(node_pose[closures[:, 0]], node_pose[closures[:, 1]])
    return np.linalg.norm(d / np.asarray(cfg.closure_sigma), axis=1)


@dataclass
class Nodes:
    """The graph's nodes: every ``stride``-th frame of a run and its last, in (run, frame) order."""

    row: np.ndarray
    """[n] sorted-frame row of each node."""
    run: np.ndarray
    """[n] run (0..R-1) of each node."""
    of_frame: np.ndarray
    """[N] the node at or before each sorted frame in its run."""
    stretch: np.ndarray
    """[n] id of each node's stretch: its run and ``cfg.stretch``-frame span (closures in one count
    as one place)."""


def pick_nodes(run_of: np.ndarray, frame_of: np.ndarray, stride: int, stretch: int) -> Nodes:
    bounds = np.searchsorted(run_of, np.arange(int(run_of.max()) + 2))
    start = bounds[run_of]
    offset = np.arange(len(run_of)) - start
    last = np.arange(len(run_of)) == bounds[run_of + 1] - 1
    row = np.flatnonzero((offset % stride == 0) | last)
    of_frame = np.searchsorted(row, np.arange(len(run_of)), side="right") - 1
    return Nodes(row, run_of[row], of_frame, run_of[row] * (int(frame_of.max()) + 1) + frame_of[row] // stretch)


def odometry_factors(pose: np.ndarray, nodes: Nodes, cfg: MapConfig) -> list:
    """(i, j, measured, sigmas) between consecutive nodes of a run: the odometry between them, with the
    per-step sigmas of the frames between summed in variance."""
    var = np.zeros((len(pose), 3))
    var[1:] = odometry_sigmas(pose, cfg) ** 2
    cum = np.cumsum(var, axis=0)
    out = []
    for i in np.flatnonzero(nodes.run[:-1] == nodes.run[1:]):
        a, b = nodes.row[i], nodes.row[i + 1]
        out.append((i, i + 1, relative(pose[a], pose[b]), np.sqrt(cum[b] - cum[a])))
    return out


def gate_closures(initial: np.ndarray, pose: np.ndarray, nodes: Nodes, pairs: np.ndarray,
                  cfg: MapConfig) -> np.ndarray:
    """[K] bool, the closures that go into the graph: those whose ends the initial guess puts within
    the consensus tolerance of each other (within a run, growing with the path between); all the
    placed ones when ``reject`` is off."""
    a, b = pairs[:, 0], pairs[:, 1]
    placed = ~np.isnan(initial[a, 0]) & ~np.isnan(initial[b, 0])
    if not cfg.reject:
        return placed
    step = np.zeros(len(pose))
    step[1:] = np.hypot(*(pose[1:, :2] - pose[:-1, :2]).T)
    path = np.cumsum(step)
    same = nodes.run[a] == nodes.run[b]
    slack = np.where(same, cfg.drift_per_metre * np.abs(path[nodes.row[b]] - path[nodes.row[a]]), 0.0)
    with np.errstate(invalid="ignore"):
        # heading: a tenth of the metres in radians (0.3° a metre driven at the 5 % default)
        return placed & agrees(initial[a], initial[b], cfg.consensus_xy + slack, cfg.consensus_yaw + slack / 10)


def build_map(odom_pose: np.ndarray, episode_index: np.ndarray, frame_index: np.ndarray,
              descriptors: np.ndarray, cfg: MapConfig | None = None, truth: np.ndarray | None = None,
              progress: bool = False) -> RecordingMap:
    """The map of a recording (the module docstring's steps), per input frame, with its report."""
    started = time.perf_counter()
    cfg = cfg or MapConfig()
    if cfg.odometry == "exact":
        cfg = dataclasses.replace(cfg, **EXACT_ODOMETRY)
    order = np.lexsort((frame_index, episode_index))
    pose = np.asarray(odom_pose, dtype=np.float64)[order]
    episodes, run_of = np.unique(np.asarray(episode_index)[order], return_inverse=True)
    run_of = run_of.reshape(-1)
    runs = len(episodes)
    frame_of = np.asarray(frame_index, dtype=np.int64)[order]
    first_rows = np.searchsorted(run_of, np.arange(runs))
    frame = detect_frame(pose, first_rows) if cfg.frame == "auto" else cfg.frame
    nodes = pick_nodes(run_of, frame_of, cfg.stride, cfg.stretch)
    # Linked across the gap before them: every run but the first in the session frame; in the run
    # frame, the runs that continue the one before, whose chain is one unit when runs are joined.
    linked = np.arange(runs) > 0 if frame == "session" else continuing_runs(pose, first_rows)
    unit = np.arange(runs) if frame == "session" else np.cumsum(~linked) - 1
    log = LOG.info if progress else LOG.debug

    pairs, _ = propose_closures(np.asarray(descriptors, dtype=np.float32)[order][nodes.row], nodes.run,
                                frame_of[nodes.row], cfg.window, cfg.min_similarity, cfg.min_gap,
                                cfg.closures_per_place)
    log(f"map: {len(pairs)} loop closures proposed ({time.perf_counter() - started:.1f} s)")
    units = int(unit[-1]) + 1
    unit_nodes = dataclasses.replace(nodes, run=unit[nodes.run])
    unit_frame, unit_in_map, origin = join_runs(pose, unit_nodes, pairs, frame, units,
                                                np.bincount(unit[run_of], minlength=units).astype(float), cfg)
    run_frame, run_in_map = unit_frame[unit], unit_in_map[unit]
    initial = compose(run_frame[nodes.run], pose[nodes.row])
    use = gate_closures(initial, pose, unit_nodes, pairs, cfg)

    between = odometry_factors(pose, nodes, cfg)
    # The odometry's own difference across the gap between a linked run and the one before it.
    last = np.searchsorted(nodes.run, np.arange(runs), side="right") - 1
    between += [(last[r - 1], last[r - 1] + 1, relative(pose[nodes.row[last[r - 1]]], pose[nodes.row[last[r - 1] + 1]]),
                 np.asarray(cfg.session_link)) for r in np.flatnonzero(linked)
                if run_in_map[r - 1] and run_in_map[r]]
    anchor = int(np.searchsorted(unit_nodes.run, origin))
    node_pose = solve(initial, between, pairs[use], anchor, cfg)
    kept = use & (closure_residuals(node_pose, pairs, cfg) < cfg.kept_residual)
    if (kept != use).any():
        node_pose = solve(node_pose, between, pairs[kept], anchor, cfg)
        kept &= closure_residuals(node_pose, pairs, cfg) < cfg.kept_residual
    log(f"map: {int(kept.sum())} of {len(pairs)} closures kept ({time.perf_counter() - started:.1f} s)")

    sorted_pose = compose(node_pose[nodes.of_frame], relative(pose[nodes.row[nodes.of_frame]], pose))
    out = np.full_like(sorted_pose, np.nan)
    out[order] = sorted_pose
    in_map = np.zeros(len(order), dtype=bool)
    in_map[order] = run_in_map[run_of]
    rows = order[nodes.row[pairs]].reshape(-1, 2)
    report = {"frame": frame, "runs": runs, "runs_joined": int(run_in_map.sum()),
              "runs_continued": int(linked.sum()) if frame == "run" else 0,
              "runs_left_out": [int(e) for e in episodes[~run_in_map]],
              "closures_proposed": len(pairs), "closures_kept": int(kept.sum())}
    report["seconds"] = round(time.perf_counter() - started, 3)
    if truth is not None:
        report.update(trajectory_error(out, truth, episode_index, frame_index, in_map))
        raw = trajectory_error(np.asarray(odom_pose, dtype=np.float64), truth, episode_index, frame_index,
                               in_map)
        report["raw_ate_rmse_m"] = raw["ate_rmse_m"]
    return RecordingMap(out, in_map, rows.astype(np.int64), kept, report)
