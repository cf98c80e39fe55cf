"""Trajectory error with evo, and the map's picture (lspe_offline/mapping/trajectory_error.py, plot.py)."""

from __future__ import annotations

import numpy as np

from lspe_offline.mapping import MapConfig, build_map, plot_map, trajectory_error
from lspe_offline.mapping.pose_graph import compose
from lspe_offline.mapping.synthetic import Floor, synthetic_recording


def two_runs(rng):
    truth = np.cumsum(rng.normal(0.0, 0.05, (200, 3)), axis=0)
    return truth, np.repeat([0, 1], 100), np.tile(np.arange(100), 2)


def test_a_rigidly_moved_map_has_no_error_and_a_noisy_one_its_noise():
    rng = np.random.default_rng(0)
    truth, episode, frame = two_runs(rng)
    moved = compose([3.0, -2.0, 1.0], truth)
    err = trajectory_error(moved, truth, episode, frame, np.ones(200, bool))
    assert err["ate_rmse_m"] < 1e-6 and err["rpe_rmse_m"] < 1e-6
    noisy = moved + np.concatenate([rng.normal(0.0, 0.1, (200, 2)), np.zeros((200, 1))], 1)
    err = trajectory_error(noisy, truth, episode, frame, np.ones(200, bool))
    assert 0.1 < err["ate_rmse_m"] < 0.17  # √2 · 0.1 in the plane, less what the alignment absorbs
    assert set(err) == {"ate_rmse_m", "ate_median_m", "rpe_rmse_m", "rpe_median_m"}


def test_frames_out_of_the_map_are_not_measured():
    rng = np.random.default_rng(1)
    truth, episode, frame = two_runs(rng)
    pose = truth.copy()
    pose[100:] = np.nan
    err = trajectory_error(pose, truth, episode, frame, episode == 0)
    assert err["ate_rmse_m"] < 1e-6


def test_evo_stays_quiet(capsys):
    rng = np.random.default_rng(2)
    truth, episode, frame = two_runs(rng)
    trajectory_error(truth, truth, episode, frame, np.ones(200, bool))
    assert capsys.readouterr().out == ""


def test_the_map_picture_is_written(tmp_path):
    rec = synthetic_recording(runs=4, frames=300, seed=1, floor=Floor(6.0, 5.0))
    m = build_map(rec.odom_pose, rec.episode_index, rec.frame_index, rec.descriptors, MapConfig(),
                  truth=rec.truth)
    plot_map(m, rec.odom_pose, rec.episode_index, tmp_path / "map.png", truth=rec.truth)
    plot_map(m, rec.odom_pose, rec.episode_index, tmp_path / "map_alone.png")
    assert (tmp_path / "map.png").stat().st_size > 10_000 and (tmp_path / "map_alone.png").exists()
