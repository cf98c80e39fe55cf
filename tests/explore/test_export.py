"""The ERF driver exported for a robot: the file scores as the simulator's driver does, and drives alike."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lspe_offline.errors import LspeError
from lspe_offline.explore.bonus import ERFBonus
from lspe_offline.explore.drivers import FrontierConfig, FrontierDriver
from lspe_offline.explore.export import ExportedBonus, export_driver, load_driver


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, tiny_model):
    root = tmp_path_factory.mktemp("driver_ckpt")
    tiny_model().save(root / "lspe")
    return root / "lspe"


def walk(steps: int, seed: int, size: int = 32):
    """A drive's worth of (frame, odometry pose, bumped): frames that drift, a pose that turns and moves."""
    rng = np.random.default_rng(seed)
    frames = np.clip(rng.integers(0, 256, (size, size, 3)) + rng.normal(0, 10, (steps, size, size, 3)).cumsum(0),
                     0, 255).astype(np.uint8)
    pose = np.zeros(3)
    for t in range(steps):
        yield frames[t], pose.copy(), bool(t % 17 == 16)
        pose += [0.05 * np.cos(pose[2]), 0.05 * np.sin(pose[2]), rng.normal(0, 0.2)]


def drive(driver, steps: int = 60, seed: int = 3) -> np.ndarray:
    driver.start_run(seed)
    cmds = []
    for frame, pose, bumped in walk(steps, seed):
        driver.see(frame, pose, np.zeros(2))
        cmds.append(driver.command(pose, bumped))
    return np.array(cmds)


@pytest.mark.parametrize("suffix", [".pt", ".onnx"])
def test_the_exported_driver_scores_and_drives_as_the_simulators(checkpoint, tiny_model, tmp_path, suffix):
    out = tmp_path / f"erf{suffix}"
    frontier = FrontierConfig(cell=0.5, replan_seconds=2.0)
    info = export_driver(checkpoint, out, num_samples=4, ddim_steps=3, frontier=frontier)
    assert info["max_rel_diff"] <= info["tolerance"] and out.is_file()
    assert json.loads(out.with_suffix(suffix + ".json").read_text())["export"]["frontier"]["cell"] == 0.5

    from lspe_offline.model.lspe import load_lspe_model

    reference = ERFBonus(load_lspe_model(checkpoint, "cpu"), num_samples=4, ddim_steps=3)
    exported = ExportedBonus(out)
    for bonus in (reference, exported):
        bonus.start_run(0)
    scores = np.array([[b.score(frame, np.zeros(2)) for b in (reference, exported)]
                       for frame, _, _ in walk(20, 1)])
    assert scores[0].tolist() == [0.0, 0.0] and scores[1:, 0].min() > 0  # a run's first frame has none
    np.testing.assert_allclose(scores[:, 1], scores[:, 0], rtol=1e-4, atol=1e-4 * scores[:, 0].max())

    # The robot's driver (the file and the sidecar's settings) commands what the simulator's does.
    robot = load_driver(out)
    assert robot.cfg == frontier
    np.testing.assert_allclose(drive(robot), drive(FrontierDriver(reference, frontier)), atol=1e-6)


def test_a_camera_file_takes_the_cameras_frames(checkpoint, tmp_path):
    out = tmp_path / "erf.pt"
    info = export_driver(checkpoint, out, camera=(48, 64), num_samples=4, ddim_steps=3)
    assert info["camera"] == {"height": 48, "width": 64, "fit": "crop"}
    bonus = ExportedBonus(out)
    bonus.start_run(0)
    frames = [f for f, _, _ in walk(3, 2, size=64)]
    assert [bonus.score(f[:48], np.zeros(2)) > 0 for f in frames] == [False, True, True]


def test_the_command_line_exports_a_checkpoint_or_a_policy_never_both(checkpoint, tmp_path, capsys):
    from lspe_offline_cli.main import main

    assert main(["export", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "erf.pt"), "--num-samples", "4",
                 "--ddim-steps", "3"]) == 0
    assert json.loads(capsys.readouterr().out)["driver"] == "erf" and (tmp_path / "erf.pt.json").is_file()
    assert main(["export", "--checkpoint", str(checkpoint), "--policy", str(checkpoint.parent),
                 "--out", str(tmp_path / "b.pt")]) == 2
    assert "--checkpoint" in capsys.readouterr().err and not (tmp_path / "b.pt").exists()
    lonely = tmp_path / "erf.onnx"
    lonely.write_bytes(b"\x08")
    with pytest.raises(LspeError, match="erf.onnx.json"):
        ExportedBonus(lonely)


def test_with_a_graph_policy_the_robots_driver_is_erf_map(checkpoint, tmp_path, train_tiny):
    from lspe_offline.explore.drivers import MapFrontierDriver

    out = tmp_path / "erf.pt"
    export_driver(checkpoint, out, num_samples=4, ddim_steps=3)
    graph = train_tiny(tmp_path / "graph", steps=30, save_every=30, learner="graph")
    driver = load_driver(out, policy=graph.cfg.out)
    assert isinstance(driver, MapFrontierDriver) and isinstance(driver.frontier.bonus, ExportedBonus)
    cmds = drive(driver, steps=20)
    assert np.isfinite(cmds).all() and np.abs(cmds).max() > 0
    tour = load_driver(out, policy=graph.cfg.out, map_driver="erf-tour")
    assert tour.name == "erf-tour" and tour.local_steps < driver.local_steps
    with pytest.raises(LspeError, match="map_driver"):
        load_driver(out, policy=graph.cfg.out, map_driver="erf-maps")
