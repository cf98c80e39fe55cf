"""The graph learner's map on simulated bags: exact odometry gives today's map back; a Go2's restarting
odometry is joined into one map, drawn, reported and measured against the truth beside the bag."""

from __future__ import annotations

import json

import numpy as np
import pytest
from lspe_offline_cli.main import main

from lspe_offline.data.convert import ConvertConfig
from lspe_offline.data.sources import open_training_data
from lspe_offline.policy.features import compute_trunk
from lspe_offline.policy.place_map import MapSourceConfig, place_map, unit_descriptors


@pytest.fixture(scope="module")
def go2_bag(tmp_path_factory):
    """Eight runs of up to 12 s in one easy building, set down anywhere, odometry restarting per run."""
    from lspe_offline.sim import SimConfig, simulate

    root = tmp_path_factory.mktemp("go2_bag")
    path = root / "go2.mcap"
    simulate(SimConfig(level="easy", runs=8, seed=1, out=path, max_run_seconds=12, layouts=1,
                       starts="anywhere", odometry="go2", odometry_origin="run", image_width=32,
                       image_height=32), progress=False)
    return path


def test_a_bag_with_exact_odometry_gives_todays_map_within_5_cm(tmp_path, easy_bag, tiny_model):
    path = tmp_path / "exact.mcap"
    easy_bag(path, runs=4, seed=5, seconds=10.0)
    dataset = open_training_data(path, cache_dir=tmp_path / "cache", convert_cfg=ConvertConfig(image_size=32))
    unit = unit_descriptors(compute_trunk(tiny_model(), np.asarray(dataset.images), progress=False))[0]
    pose = np.asarray(dataset.pose, np.float64)
    built = place_map(unit, pose, np.asarray(dataset.episode_index), np.asarray(dataset.frame_index),
                      np.asarray(dataset.truth_pose), MapSourceConfig(map_odometry="exact"))
    assert built.report["frame"] == "session" and built.usable.all()
    # Exact odometry is the truth: the recorded poses were today's map, and the pose graph keeps them.
    assert np.abs(pose[:, :2] - dataset.truth_pose[:, :2]).max() < 0.02  # the 10 Hz truth, interpolated
    assert np.abs(built.pose[:, :2] - pose[:, :2]).max() < 0.05
    assert built.report["ate_rmse_m"] < 0.05


def test_map_verb_joins_restarting_runs_and_draws_them(go2_bag, tmp_path, capsys):
    """``lspe-offline map`` on a Go2-odometry bag: the runs, whose raw odometry shares no frame, are
    joined (or left out and named), the closures counted, the ATE against the truth reported."""
    cache = str(tmp_path / "cache")
    pre = tmp_path / "pre"
    small = ["--device", "cpu", "--no-progress", "--cache-dir", cache]
    assert main(["pretrain", "--data", str(go2_bag), "--out", str(pre), "--steps", "30", "--image-size", "32",
                 "--conv-layers", "2", "--conv-channels", "8", "--batch-size", "16", "--no-diagnostics",
                 "--threads", "1", *small]) == 0
    capsys.readouterr()
    out = tmp_path / "map"
    assert main(["map", "--data", str(go2_bag), "--checkpoint", str(pre), "--out", str(out), *small]) == 0
    printed = capsys.readouterr().out
    report = json.loads((out / "map.json").read_text())
    assert (out / "map.png").stat().st_size > 10_000
    assert report["frame"] == "run" and report["runs"] == 8
    assert report["runs_joined"] + len(report["runs_left_out"]) == 8
    assert report["closures_proposed"] >= report["closures_kept"] > 0
    assert report["ate_rmse_m"] < report["raw_ate_rmse_m"]  # restarting odometry is no map at all
    assert f"{report['runs_joined']} of 8 runs joined" in printed and "ATE RMSE" in printed
    assert main(["map", "--data", str(go2_bag), "--out", str(tmp_path / "x"), *small]) == 2
    assert "--checkpoint" in capsys.readouterr().err
