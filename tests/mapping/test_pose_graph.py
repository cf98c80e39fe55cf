"""The map from drifting odometry and place recognition (lspe_offline/mapping/pose_graph.py), on small
synthetic recordings (a 6 x 5 m floor, 10 runs of 300 frames: 0.2 s to make, < 1 s to map)."""

from __future__ import annotations

import math

import numpy as np

from lspe_offline.mapping import MapConfig, build_map
from lspe_offline.mapping.pose_graph import compose, confirmed_runs, detect_frame, inverse, relative, wrap
from lspe_offline.mapping.synthetic import Floor, SyntheticRecording, synthetic_recording

FLOOR = Floor(6.0, 5.0)


def recording(seed: int = 1, origin: str = "run", exact: bool = False, runs: int = 10) -> SyntheticRecording:
    return synthetic_recording(runs=runs, frames=300, seed=seed, origin=origin, exact=exact, floor=FLOOR)


def look_alike_stretch(rec: SyntheticRecording, a: int = 0, b: int = 1, length: int = 40) -> tuple[int, int]:
    """Make 40 frames of run b see exactly what 40 frames of run a saw, where the two runs are farthest
    apart (two look-alike rooms); returns (row in a, row in b) of the stretches' middles."""
    pa, pb = np.flatnonzero(rec.episode_index == a), np.flatnonzero(rec.episode_index == b)
    starts = range(0, len(pa) - length, 10)
    _, s, t = max((np.linalg.norm(rec.truth[pa[s:s + length], :2] - rec.truth[pb[t:t + length], :2],
                                    axis=1).min(), s, t) for s in starts for t in starts)
    rec.descriptors[pb[t:t + length]] = rec.descriptors[pa[s:s + length]]
    return int(pa[s + length // 2]), int(pb[t + length // 2])


def build(rec, cfg=None, truth=True):
    return build_map(rec.odom_pose, rec.episode_index, rec.frame_index, rec.descriptors, cfg,
                     truth=rec.truth if truth else None)


def test_se2_helpers_invert_and_compose():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    assert np.allclose(compose(a, inverse(a)), 0.0, atol=1e-12)
    assert np.allclose(compose(a, relative(a, b)), np.concatenate([b[:, :2], wrap(b[:, 2:])], 1))
    assert np.allclose(compose([1.0, 0.0, math.pi / 2], [1.0, 0.0, 0.0]), [1.0, 1.0, math.pi / 2])


def test_drifted_runs_that_restart_come_back():
    """Ten runs restarting at (0, 0, 0) with the simulator's Go2 drift (3 % scale error, 2°/min gyro
    bias, per-step noise); closures from descriptors of the true pose: the runs that overlap the
    others at three places are joined (8 of 10 here), the ATE far under the raw odometry's."""
    rec = recording(seed=2, origin="run")
    m = build(rec)
    r = m.report
    assert r["frame"] == "run" and r["runs_joined"] >= 8
    assert r["closures_kept"] >= 50
    assert r["ate_rmse_m"] < 0.25, r
    assert r["raw_ate_rmse_m"] > 2.0 and r["ate_rmse_m"] < r["raw_ate_rmse_m"] / 10
    assert r["rpe_rmse_m"] < 0.05
    assert np.isfinite(m.pose[m.in_map]).all() and np.isnan(m.pose[~m.in_map]).all()


def test_a_drifting_session_comes_back():
    rec = recording(seed=0, origin="session")
    r = build(rec).report
    assert r["frame"] == "session" and r["runs_joined"] == 10
    assert r["ate_rmse_m"] < 0.2 and r["ate_rmse_m"] < r["raw_ate_rmse_m"] / 2, r


def test_look_alike_rooms_do_not_fold_the_map():
    """Forty frames of run 1 see exactly what run 0 saw 4.4 m away (runs restarting, so only closures
    place them). With the Cauchy kernel the map keeps the two rooms apart, the consensus rejection
    on or off; with the kernel off as well, plain least squares pulls them 2.5 m together: the test
    depends on the kernel."""
    rec = recording(seed=2, origin="run")
    a, b = look_alike_stretch(rec)
    true_gap = np.linalg.norm(rec.truth[a, :2] - rec.truth[b, :2])
    assert true_gap > 4.0

    def gap(m):
        return np.linalg.norm(m.pose[a, :2] - m.pose[b, :2])

    for cfg in (MapConfig(), MapConfig(reject=False)):
        m = build(rec, cfg)
        assert abs(gap(m) - true_gap) < 0.5 and m.report["ate_rmse_m"] < 0.25, cfg
        fake = (rec.episode_index[m.closures] == [0, 1]).all(1) & (
            np.linalg.norm(rec.truth[m.closures[:, 0], :2] - rec.truth[m.closures[:, 1], :2], axis=1) > 2)
        assert fake.sum() >= 3 and not m.kept[fake].any()
    folded = build(rec, MapConfig(reject=False, robust="none"))
    assert gap(folded) < true_gap - 2.0 and folded.report["ate_rmse_m"] > 0.5


def test_a_run_its_cycles_contradict_is_left_out():
    """The first 180 frames of run 7 see exactly what run 8's last 180 saw, 2.9 m away on average: a
    false alignment many closures agree on, which the closures' votes take over run 7's true edge
    (to run 9). Without the cycle check run 7 is placed there (ATE 0.99 m); with it, run 7's
    heavier true edge disagrees with that place and run 7 is left out (ATE 0.14 m)."""
    rec = recording(seed=2, origin="run")
    seven, eight = np.flatnonzero(rec.episode_index == 7), np.flatnonzero(rec.episode_index == 8)
    rec.descriptors[seven[:180]] = rec.descriptors[eight[-180:]]
    old, new = build(rec), build(rec, MapConfig(cycle_check=True))
    assert 7 not in old.report["runs_left_out"] and old.report["ate_rmse_m"] > 0.5, old.report
    assert 7 in new.report["runs_left_out"] and new.report["ate_rmse_m"] < 0.2, new.report
    assert new.report["runs_joined"] == old.report["runs_joined"] - 1


def test_train_policy_s_map_cycle_check_turns_the_check_on():
    """The graph learner's map (place_map) takes the check from --map-cycle-check, off by default."""
    from lspe_offline.policy.place_map import MapSourceConfig, place_map

    rec = recording(seed=2, origin="run")
    seven, eight = np.flatnonzero(rec.episode_index == 7), np.flatnonzero(rec.episode_index == 8)
    rec.descriptors[seven[:180]] = rec.descriptors[eight[-180:]]
    left = {on: place_map(rec.descriptors, rec.odom_pose, rec.episode_index, rec.frame_index, rec.truth,
                          MapSourceConfig(map_frame="run", map_cycle_check=on)).report["runs_left_out"]
            for on in (False, True)}
    assert 7 not in left[False] and 7 in left[True]


def test_confirmed_runs_weighs_the_edges_of_each_run():
    """Runs 0 and 1 agree (edge weight 5); run 2 is placed by its edge to run 0 (weight 3), and its
    heavier edge to run 1 (weight 4) says 3 m elsewhere: run 2 goes to a group of its own. With the
    edge to run 1 lighter than the one to run 0 it stays (agreed with more than not)."""
    frame = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.0, 5.0, 0.0]])
    at = np.zeros(3)

    def edges(w12):
        return [(5.0, 0, 1, relative(frame[0], frame[1]), at), (3.0, 0, 2, relative(frame[0], frame[2]), at),
                (w12, 1, 2, relative(frame[1], frame[2] + [3.0, 0.0, 0.0]), at)]

    assert list(confirmed_runs(np.zeros(3, int), frame, edges(4.0), MapConfig())) == [0, 0, 5]
    assert list(confirmed_runs(np.zeros(3, int), frame, edges(2.0), MapConfig())) == [0, 0, 0]


def test_exact_odometry_gives_the_input_back():
    """The simulator's exact /odom (one frame for every run): the map is the input within 5 cm."""
    rec = recording(seed=0, origin="session", exact=True)
    m = build(rec, MapConfig(odometry="exact"), truth=False)
    assert m.report["frame"] == "session" and m.report["closures_kept"] > 50
    assert np.linalg.norm(m.pose[:, :2] - rec.odom_pose[:, :2], axis=1).max() < 0.05
    assert np.abs(wrap(m.pose[:, 2] - rec.odom_pose[:, 2])).max() < math.radians(1.0)


def test_a_run_no_closure_reaches_is_left_out_and_reported():
    rec = recording(seed=2, origin="run")
    lonely = rec.episode_index == 0
    rng = np.random.default_rng(0)
    noise = rng.normal(size=(int(lonely.sum()), rec.descriptors.shape[1]))
    rec.descriptors[lonely] = noise / np.linalg.norm(noise, axis=1, keepdims=True)
    m = build(rec)
    left_out = np.isin(rec.episode_index, m.report["runs_left_out"])
    assert 0 in m.report["runs_left_out"] and m.report["runs_joined"] + len(m.report["runs_left_out"]) == 10
    assert m.report["runs_joined"] >= 7 and (m.in_map == ~left_out).all()
    assert np.isnan(m.pose[left_out]).all() and np.isfinite(m.pose[~left_out]).all()
    assert not m.kept[lonely[m.closures].any(1)].any()


def test_the_input_order_does_not_matter():
    rec = recording(seed=1, origin="run", runs=6)
    shuffle = np.random.default_rng(0).permutation(len(rec.odom_pose))
    m = build(rec, truth=False)
    s = build_map(rec.odom_pose[shuffle], rec.episode_index[shuffle], rec.frame_index[shuffle],
                  rec.descriptors[shuffle], truth=None)
    assert np.allclose(s.pose, m.pose[shuffle], atol=1e-6, equal_nan=True)


def test_auto_frame():
    # A converted run starts a frame or two after the odometry's restart: near (0, 0, 0), not on it.
    first = np.array([[0.0, 0.0, 0.0], [0.03, -0.005, math.radians(9)]])
    assert detect_frame(first, np.array([0, 1])) == "run"
    assert detect_frame(first + [0.6, 0.0, 0.0], np.array([0, 1])) == "session"
    # Two runs of two frames: the second starts turned 24° (not a restart) where the first did not end.
    poses = np.array([[0.0, 0.0, math.radians(15)], [3.0, 1.0, 0.0], [0.03, -0.005, math.radians(24)], [1.0, 0.0, 0.0]])
    assert detect_frame(poses, np.array([0, 2])) == "session"
    # Where the first ended, any heading: it continues the first run's odometry (explore's runs).
    poses[2] = [3.1, 1.2, math.radians(200)]
    assert detect_frame(poses, np.array([0, 2])) == "run"
    # Runs that restart, a chain that breaks once (convert cut a run's last frames at its goal): still
    # the run frame. Most runs starting elsewhere than where the one before ended: one shared frame.
    starts = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [5.0, 5.0, 1.0], [0.0, 0.0, 0.0]]
    ends = [[3.0, 1.0, 0.0], [5.0, 5.0, 0.0], [7.0, 1.0, 0.0], [2.0, 2.0, 0.0]]
    runs = np.array([p for pair in zip(starts, ends) for p in pair])
    assert detect_frame(runs, np.arange(0, 8, 2)) == "run"
    runs[[2, 6]] = [[1.0, 4.0, 0.0], [4.0, -2.0, 0.0]]
    assert detect_frame(runs, np.arange(0, 8, 2)) == "session"
    assert build(recording(seed=1, origin="run", runs=4), truth=False).report["frame"] == "run"
    assert build(recording(seed=1, origin="session", runs=4), truth=False).report["frame"] == "session"
    assert build(recording(seed=1, origin="run", runs=4), MapConfig(frame="session"),
                 truth=False).report["frame"] == "session"


def test_runs_that_continue_the_one_before_share_their_odometry_frame():
    """An explorer's runs: the last 4 of 10 each start where the one before ended, the odometry carried
    on from one power-up. The map reads them as continuing (the run frame, 3 links), and a run of that
    chain no closure reaches stays on the map through its neighbours; restarted at (0, 0, 0), the same
    run is left out."""
    chain = synthetic_recording(runs=10, frames=300, seed=2, origin="run", floor=FLOOR, continued=4)
    lonely = chain.episode_index == 8
    rng = np.random.default_rng(0)
    noise = rng.normal(size=(int(lonely.sum()), chain.descriptors.shape[1]))
    chain.descriptors[lonely] = noise / np.linalg.norm(noise, axis=1, keepdims=True)
    m = build(chain)
    assert m.report["frame"] == "run" and m.report["runs_continued"] == 3
    assert 8 not in m.report["runs_left_out"] and m.in_map[lonely].all()
    assert m.report["ate_rmse_m"] < 0.3, m.report
    # Without the chain: runs 8 and 9 restarted at the origin (each its own frame); 8 is reached by nothing.
    for r in (8, 9):
        rows = chain.episode_index == r
        chain.odom_pose[rows] = compose(inverse(chain.odom_pose[rows][0]), chain.odom_pose[rows])
    cut = build(chain).report
    assert cut["runs_continued"] == 1 and 8 in cut["runs_left_out"]
