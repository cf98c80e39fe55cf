"""``lspe-offline explore``: the robot records its own building (issue #24), at 32x32 and a few hundred steps."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lspe_offline.explore import ExploreConfig, explore
from lspe_offline.explore.bonus import ERFBonus, ZeroBonus

LAYOUT = 5


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, tiny_model):
    """A tiny untrained LSPE checkpoint for 32x32 frames (its ERF still varies with what it sees)."""
    root = tmp_path_factory.mktemp("explore_ckpt")
    tiny_model().save(root / "lspe")
    return root / "lspe"


def config(out: Path, checkpoint: Path, **fields) -> ExploreConfig:
    base = dict(checkpoint=checkpoint, layout_seed=LAYOUT, minutes=1 / 3, run_seconds=20.0, out=out,
                progress=False, num_samples=4, ddim_steps=3, threads=1, device="cpu")
    return ExploreConfig(**{**base, **fields})


def trajectory(result) -> np.ndarray:
    return np.concatenate([run.pose[:, :2] for run in result.runs])


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class Interrupting:
    """A bonus that raises KeyboardInterrupt (as Ctrl-C inside the driver would) on its ``at``-th frame."""

    name = "none"

    def __init__(self, at: int):
        self.at, self.calls = at, 0

    def start_run(self, seed: int) -> None:
        pass

    def score(self, frame, action) -> float:
        self.calls += 1
        if self.calls == self.at:
            raise KeyboardInterrupt
        return 0.0


def test_erf_driver_goes_elsewhere_than_the_random_walk_and_than_without_its_bonus(tmp_path, checkpoint):
    erf = explore(config(tmp_path / "erf", checkpoint))
    again = explore(config(tmp_path / "again", checkpoint))
    blind = explore(config(tmp_path / "blind", checkpoint), bonus=ZeroBonus())
    walk = explore(config(tmp_path / "walk", checkpoint, driver="random"))
    path = trajectory(erf)
    np.testing.assert_array_equal(path, trajectory(again))  # seeded: the same run twice
    for other in (blind, walk):
        theirs = trajectory(other)
        n = min(len(path), len(theirs))
        assert np.abs(path[:n] - theirs[:n]).max() > 0.5
    # The frontier driver really moves (it is not the bonus alone that differs).
    assert np.ptp(path, axis=0).max() > 1.0
    starts = [json.loads(m.decode().data) for m in _markers(tmp_path / "erf" / "run_0000.mcap")]
    assert starts[0]["event"] == "start" and starts[0]["driver"] == "erf"


def test_online_erf_is_the_relabel_erf_of_the_same_frames(tiny_model):
    """ERFBonus scores consecutive frames exactly as relabel's ERF scores them as one episode."""
    from lspe_offline.rewards.relabel import erf_bonus

    model = tiny_model()
    frames = np.random.default_rng(0).integers(0, 256, (5, 32, 32, 3), dtype=np.uint8)
    bonus = ERFBonus(model, "expected", num_samples=4, ddim_steps=3, feature_seed=3)
    bonus.start_run(0)
    online = [bonus.score(f, np.zeros(2)) for f in frames]
    n = len(frames)
    successor = np.append(np.arange(1, n), -1)
    offline = erf_bonus(model, frames, np.zeros(n, np.int64), np.arange(n), successor, "expected", 0, 4, 3,
                        n, "cpu", progress=False, feature_seed=3)
    assert online[0] == 0.0 and all(v > 0 for v in online[1:])
    np.testing.assert_allclose(online[1:], offline[:-1], rtol=1e-4)


def test_ctrl_c_in_the_driver_closes_the_run_and_resuming_appends(tmp_path, checkpoint):
    """KeyboardInterrupt inside the driver in the second run: both bags on disk are valid and readable;
    a second call appends runs as new files and leaves the finished ones as they were."""
    from lspe_offline.bags.info import bag_info
    from lspe_offline.bags.reader import BagReader

    out = tmp_path / "session"
    cfg = config(out, checkpoint, minutes=0.5, run_seconds=10.0)
    first = explore(cfg, bonus=Interrupting(at=150))
    assert first.interrupted
    names = sorted(p.name for p in out.glob("run_*.mcap"))
    assert names == ["run_0000.mcap", "run_0001.mcap"]
    assert not list(out.glob(".*partial*"))
    ledger = json.loads((out / "explore.json").read_text())
    assert [r["stopped"] for r in ledger["runs"]] == [None, "interrupted"]
    for name in names:
        info = bag_info(out / name)
        assert info.episodes_marked == 1
        events = [json.loads(m.decode().data) for m in _markers(out / name)]
        assert [e["event"] for e in events] == ["start", "end"]
    assert json.loads(list(BagReader(out / "run_0001.mcap").messages(["/lspe/episode"]))[-1]
                      .decode().data)["stopped"] == "interrupted"
    kept = {name: digest(out / name) for name in names}

    second = explore(cfg)
    assert not second.interrupted
    ledger = json.loads((out / "explore.json").read_text())
    assert [r["episode"] for r in ledger["runs"]] == list(range(len(ledger["runs"])))
    assert len(ledger["runs"]) >= 3 and second.robot_seconds >= 30.0 - 1e-6
    assert {name: digest(out / name) for name in names} == kept
    # Runs go on in time and in seeds: no stamp of a new run before the last one's end.
    starts = [list(BagReader(out / r["file"]).messages(["/lspe/episode"]))[0].log_time_ns for r in ledger["runs"]]
    assert starts == sorted(starts)
    # Another building in the same folder is refused.
    from lspe_offline.errors import LspeError

    with pytest.raises(LspeError, match="layout"):
        explore(config(out, checkpoint, layout_seed=LAYOUT + 1, minutes=1.0))


def test_collision_budget_ends_runs_as_operator_help(tmp_path, checkpoint):
    result = explore(config(tmp_path / "s", checkpoint, driver="random", minutes=0.5, run_seconds=15.0,
                            collision_budget=1))
    runs = result.ledger["runs"]
    assert result.operator_help >= 1
    helped = [r for r in runs if r["operator_help"]]
    assert all(r["stopped"] == "collision budget" and r["bumps"] >= 1 for r in helped)


@pytest.mark.parametrize("powered", [True, False])
def test_explore_bags_convert_and_their_odometry_runs_on_across_runs(tmp_path, checkpoint, powered):
    """The robot stays powered while it explores: the second run's odometry starts where the first's
    ended (not at (0, 0, 0)), and the map reads it as continuing; not powered between runs, it restarts."""
    from lspe_offline.data.convert import convert
    from lspe_offline.data.convert_config import ConvertConfig
    from lspe_offline.data.sources import open_dataset
    from lspe_offline.mapping.pose_graph import at_origin, continuing_runs, detect_frame

    out = tmp_path / "bags"
    result = explore(config(out, checkpoint, driver="noisynet", minutes=0.25, run_seconds=8.0,
                            stay_powered=powered))
    report = convert(out, tmp_path / "ds", ConvertConfig(image_size=32, progress=False))
    assert report.episodes == len(result.runs) == 2
    data = open_dataset(tmp_path / "ds", 32)
    pose, episode = np.asarray(data.pose, np.float64)[:, :3], np.asarray(data.episode_index)
    first = np.searchsorted(episode, np.unique(episode))
    assert at_origin(pose[first[:1]]).all() and detect_frame(pose, first) == "run"
    if powered:
        assert not at_origin(pose[first[1:]]).any(), pose[first]
        assert continuing_runs(pose, first).tolist() == [False, True]
        assert np.hypot(*(pose[first[1], :2] - pose[first[1] - 1, :2])) < 0.2
    else:
        assert continuing_runs(pose, first).tolist() == [False, False]


def test_sigint_to_the_cli_keeps_a_valid_bag(tmp_path):
    """Ctrl-C sent to ``lspe-offline explore``: it exits 130 and every bag in --out opens."""
    from lspe_offline.bags.reader import BagReader

    out = tmp_path / "cli"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "PYGLET_HEADLESS": "true"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "lspe_offline_cli.main", "explore", "--driver", "random", "--layout-seed",
         str(LAYOUT), "--minutes", "10", "--run-seconds", "5", "--image-size", "32", "--out", str(out),
         "--no-progress"], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        # A shell without job control starts background jobs with SIGINT ignored, and Python keeps
        # an inherited ignore: give the child the terminal's default, as a user's Ctrl-C meets it.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while not (out / "run_0000.mcap").exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        assert (out / "run_0000.mcap").exists(), proc.stdout.read() if proc.poll() is not None else ""
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, output
    bags = sorted(out.glob("run_*.mcap"))
    ledger = json.loads((out / "explore.json").read_text())
    assert [r["file"] for r in ledger["runs"]] == [b.name for b in bags]
    assert ledger["runs"][-1]["stopped"] == "interrupted"
    for bag in bags:
        assert [json.loads(m.decode().data)["event"] for m in BagReader(bag).messages(["/lspe/episode"])] \
            == ["start", "end"]


def _markers(bag: Path):
    from lspe_offline.bags.reader import BagReader

    return list(BagReader(bag).messages(["/lspe/episode"]))



def test_noisynet_drives_a_trained_policy_under_weight_noise(tmp_path, checkpoint, train_tiny):
    """--policy: the actor's weights get noise per goal (another sigma, another path), the clean
    weights are kept to draw from."""
    trained = train_tiny(tmp_path / "policy")
    paths = []
    for sigma in (0.0, 0.5):
        result = explore(config(tmp_path / f"s{sigma}", checkpoint, driver="noisynet", minutes=0.2,
                                run_seconds=12.0, policy=trained.cfg.out, noise_sigma=sigma))
        paths.append(trajectory(result))
    n = min(map(len, paths))
    assert np.abs(paths[0][:n] - paths[1][:n]).max() > 1e-3


class MapPolicy:
    """A stand-in graph policy: a map of five cells along x (0..4 m), a tracker that reads the odometry
    pose as its estimate (the map frame is the run's), and an actor that drives (0.5, 0) toward the
    goal's side; it records every goal it was given. ``bank_xy``: where the map's frames were recorded
    (its place bank's poses)."""

    def __init__(self, bank_xy=None):
        import torch
        from types import SimpleNamespace

        xy = torch.tensor([[float(i), 0.0] for i in range(5)])
        dist = torch.cdist(xy, xy)
        self.module = SimpleNamespace(planner=SimpleNamespace(cell_xy=xy, dist=dist))
        if bank_xy is not None:
            bank = torch.zeros(len(bank_xy), 3)
            bank[:, :2] = torch.as_tensor(np.asarray(bank_xy, np.float32))
            self.module.planner.bank_pose = bank
        self.memory, self.goals, self.pose = None, [], np.zeros(3)

    def reset(self):
        self.memory = None

    def act(self, image, goal, state, command=(0.0, 0.0)):
        self.goals.append(np.array(goal))
        self.memory = np.array([[*self.pose, 1.0, 0.0, 0.0, 0.0]])
        return 0.5, float(np.sign(goal[1]) * 0.3)


def test_erf_map_travels_to_the_maps_edge_with_the_policy_then_explores_there():
    from lspe_offline.explore.drivers import FrontierConfig, FrontierDriver, MapFrontierDriver

    policy = MapPolicy()
    local = FrontierDriver(ZeroBonus(), FrontierConfig())
    driver = MapFrontierDriver(policy, local, dt=0.1, travel_seconds=3.0, local_seconds=1.0)
    driver.start_run(0)
    frame, pose, modes, cmds = np.zeros((32, 32, 3), np.uint8), np.zeros(3), [], []
    for _ in range(60):
        policy.pose = pose.copy()
        driver.see(frame, pose, (0.0, 0.0))
        cmds.append(driver.command(pose, False))
        modes.append(driver.mode)
        pose = pose + [0.1 * np.cos(pose[2]), 0.1 * np.sin(pose[2]), 0.0]
    # The first target is an end of the map (cell 0 or 4: fewest cells around), beyond 2 m: cell 4.
    assert driver.targets[0] == 4
    # Travelling, the robot goes where the policy says (its goal was the target in the robot frame);
    # once there it explores with the frontier driver for a second, then travels again.
    assert modes[0] == "travel" and "local" in modes and modes.index("local") >= 20
    first_goal = policy.goals[1]
    np.testing.assert_allclose(first_goal, [4.0, 0.0], atol=0.2)
    assert len(driver.targets) >= 2 and driver.targets[1] != 4  # visited: the next target is elsewhere
    with pytest.raises(Exception, match="graph"):
        from types import SimpleNamespace

        MapFrontierDriver(SimpleNamespace(module=SimpleNamespace()), local)


def test_erf_tour_spends_more_of_its_time_travelling_than_erf_map_and_erf_route_more_still():
    """The map drivers differ in their settings alone: erf-route explores 2 s at a place, erf-tour 10 s
    and erf-map 40 s before travelling on (a driver built without MAP_DRIVERS' settings fails this)."""
    from lspe_offline.explore.drivers import FrontierConfig, FrontierDriver, map_driver

    share = {}
    for name in ("erf-map", "erf-tour", "erf-route"):
        policy = MapPolicy()
        driver = map_driver(name, policy, FrontierDriver(ZeroBonus(), FrontierConfig()), dt=0.1)
        assert driver.name == name
        driver.start_run(0)
        frame, pose, modes = np.zeros((32, 32, 3), np.uint8), np.zeros(3), []
        for _ in range(600):
            policy.pose = pose.copy()
            driver.see(frame, pose, (0.0, 0.0))
            driver.command(pose, False)
            modes.append(driver.mode)
            pose = pose + [0.1 * np.cos(pose[2]), 0.1 * np.sin(pose[2]), 0.0]
        share[name] = modes.count("travel") / len(modes)
    assert share["erf-tour"] > share["erf-map"] + 0.2, share
    assert share["erf-route"] > share["erf-tour"] + 0.05, share


def test_erf_thin_goes_where_the_map_holds_the_fewest_frames_and_remembers_its_visits():
    """The map's frames pile up at both ends (x = 0 and 4 m); cell 2 has none within VISIT_M. erf-thin's
    first target is cell 2, erf-tour's (the same map and policy, scored by the map's edge) is cell 4:
    it fails if the recorded frames are ignored. Its visits outlive a run without keep_places."""
    from lspe_offline.explore.drivers import VISIT_M, FrontierConfig, FrontierDriver, map_driver

    bank_xy = [[0.0, 0.0]] * 100 + [[4.0, 0.0]] * 100
    firsts = {}
    for name in ("erf-thin", "erf-tour"):
        policy = MapPolicy(bank_xy)
        driver = map_driver(name, policy, FrontierDriver(ZeroBonus(), FrontierConfig()), dt=0.1)
        driver.start_run(0)
        _drive_map_driver(driver, policy, 5)
        firsts[name] = driver.targets[0]
        if name == "erf-thin":
            near = np.linalg.norm(np.asarray(bank_xy)[:, None] - driver.cell_xy[None], axis=2) < VISIT_M
            np.testing.assert_array_equal(driver.recorded, near.sum(0))
            visited = driver.visited.copy()
            assert visited.sum() > 0
            driver.start_run(1)
            np.testing.assert_array_equal(driver.visited, visited)
    assert firsts == {"erf-thin": 2, "erf-tour": 4}, firsts


def test_through_share_is_highest_at_the_cell_that_joins_two_rooms():
    """Two 3 x 3 rooms of cells joined through one door cell: every route between them passes it."""
    from lspe_offline.explore.drivers import through_share

    left = [(x, y) for x in range(3) for y in range(3)]
    xy = np.array(left + [(3, 1)] + [(x + 4, y) for x, y in left], dtype=float)
    near = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    edges = np.where(near < 1.5, near, np.inf)  # 8-neighbours
    dist = edges.copy()
    for k in range(len(xy)):  # Floyd-Warshall: the geodesic distances a map holds
        dist = np.minimum(dist, dist[:, k:k + 1] + dist[k:k + 1, :])
    share = through_share(dist)
    assert share.argmax() == 9 and share[9] == 1.0
    beside = {6, 7, 8, 10, 11, 12}  # the rooms' cells next to the door cell
    assert set(np.argsort(share)[::-1][1:3].tolist()) <= beside


def test_erf_doors_goes_to_the_maps_bottleneck_and_remembers_its_passes():
    """On the five-cell line the middle cell is on most routes: erf-doors' first target is cell 2, where
    erf-tour's is the far end (cell 4); it fails if the bottleneck weight is ignored."""
    from lspe_offline.explore.drivers import FrontierConfig, FrontierDriver, map_driver

    firsts = {}
    for name in ("erf-doors", "erf-tour"):
        policy = MapPolicy()
        driver = map_driver(name, policy, FrontierDriver(ZeroBonus(), FrontierConfig()), dt=0.1)
        driver.start_run(0)
        _drive_map_driver(driver, policy, 5)
        firsts[name] = driver.targets[0]
        if name == "erf-doors":
            visited = driver.visited.copy()
            driver.start_run(1)
            np.testing.assert_array_equal(driver.visited, visited)
    assert firsts == {"erf-doors": 2, "erf-tour": 4}, firsts


def test_erf_steer_drives_its_travels_along_the_maps_path_not_with_the_actor():
    """The robot at the line's start faces +y; the target is down the line (+x). The stand-in actor
    would drive on at 0.5 m/s; erf-steer turns in place toward its waypoint, the cell ahead on the
    map's path (1.5 m: cell 1, not the target 4), and backs off after a bump. erf-doors, the same
    driver carried by the actor, drives on. It fails if the actor's command is kept."""
    from lspe_offline.explore.drivers import FrontierConfig, FrontierDriver, map_driver

    pose, frame, first = np.array([0.0, 0.0, np.pi / 2]), np.zeros((32, 32, 3), np.uint8), {}
    for name in ("erf-steer", "erf-doors"):
        policy = MapPolicy()
        driver = map_driver(name, policy, FrontierDriver(ZeroBonus(), FrontierConfig()), dt=0.1)
        driver.start_run(0)
        policy.pose = pose.copy()
        for _ in range(2):  # the tracker holds an estimate from the policy's first step on
            driver.see(frame, pose, (0.0, 0.0))
            first[name] = driver.command(pose, False)
        assert driver.mode == "travel" and driver.target == 2
        if name == "erf-steer":
            np.testing.assert_allclose(driver.waypoint(pose, 4), [1.0, 0.0])
            np.testing.assert_allclose(driver.waypoint(np.array([3.2, 0.0]), 4), [4.0, 0.0])
            assert driver.command(pose, True)[0] < 0  # a bump: back off
    assert first["erf-steer"][0] == 0.0 and first["erf-steer"][1] < 0, first  # turn right, in place
    assert first["erf-doors"][0] == 0.5, first


def test_erf_rehearse_drives_through_its_target_then_back_and_forth_along_its_own_track():
    """On the five-cell line erf-rehearse picks cell 2 (the bottleneck) and travels on to cell 4, 2 m of
    path past it. Having arrived it drives its own odometry track back 5 m (to the line's start) and
    forth, twice, then explores; erf-doors, the same driver without rehearsing, never turns back. The
    robot is a unicycle driven by the commands."""
    from lspe_offline.explore.drivers import FrontierConfig, FrontierDriver, map_driver

    policy = MapPolicy()
    assert map_driver("erf-rehearse", policy, FrontierDriver(ZeroBonus(), FrontierConfig())).beyond(
        np.zeros(3), 2) == 4
    assert map_driver("erf-rehearse", policy, FrontierDriver(ZeroBonus(), FrontierConfig())).beyond(
        np.array([4.0, 0.0, 0.0]), 2) == 0
    xs = {}
    for name in ("erf-rehearse", "erf-doors"):
        policy = MapPolicy()
        driver = map_driver(name, policy, FrontierDriver(ZeroBonus(), FrontierConfig()), dt=0.1)
        driver.start_run(0)
        frame, pose, modes, x = np.zeros((32, 32, 3), np.uint8), np.zeros(3), [], []
        for _ in range(700):
            policy.pose = pose.copy()
            driver.see(frame, pose, (0.0, 0.0))
            vx, wz = driver.command(pose, False)
            modes.append(driver.mode)
            x.append(pose[0])
            pose = pose + [vx * np.cos(pose[2]) * 0.1, vx * np.sin(pose[2]) * 0.1, wz * 0.1]
            if modes[-1] != "rehearse" and "rehearse" in modes:
                break
        xs[name] = (np.array(x), np.array(modes) == "rehearse")
        assert driver.rehearsals == (name == "erf-rehearse")
    x, rehearsing = xs["erf-rehearse"]
    assert rehearsing.any() and not xs["erf-doors"][1].any()
    start = int(np.flatnonzero(rehearsing)[0])
    assert x[start] > 3.0  # arrived within 1 m of cell 4, past cell 2
    during = x[rehearsing]
    assert during.min() < 0.5  # back to the line's start
    turns = np.flatnonzero(np.diff(np.sign(np.diff(during[::5]))) != 0)
    assert len(turns) >= 3, during[::5].round(1)  # out, home, out, home: three turnarounds at least
    assert abs(x[np.flatnonzero(rehearsing)[-1]] - x[start]) < 0.6  # it ends where it arrived


def test_erf_reach_leaves_a_door_its_travels_fail_to_reach():
    """The robot is stuck at the line's start: every step bumps, so every travel ends after
    travel_bumps blocked steps without arriving. erf-doors sets out for the bottleneck (cell 2) every
    time; erf-reach scores it down after each failure and tries the far end (cell 4) on its fourth
    travel. It fails if failed travels are forgotten. Its failures, like its visits, outlive a run;
    its count of travels by how they ended is the run's."""
    from lspe_offline.explore.drivers import FrontierConfig, FrontierDriver, map_driver

    targets = {}
    for name in ("erf-reach", "erf-doors"):
        policy = MapPolicy()
        driver = map_driver(name, policy, FrontierDriver(ZeroBonus(), FrontierConfig()), dt=0.1)
        driver.start_run(0)
        frame, pose = np.zeros((32, 32, 3), np.uint8), np.zeros(3)
        for _ in range(200):
            policy.pose = pose.copy()
            driver.see(frame, pose, (0.0, 0.0))
            driver.command(pose, True)
        targets[name], travels = driver.targets, dict(driver.travels)
        ended = len(targets[name]) - (driver.mode == "travel")  # the last may still be under way
        assert travels["blocked"] == ended and travels["arrived"] == travels["timed out"] == 0, travels
        if name == "erf-doors":
            assert travels["again"] == len(targets[name]) - 1, travels
        else:
            assert driver.failed[2] >= 1 and driver.failed[0] == 0, driver.failed
            failed = driver.failed.copy()
            driver.start_run(1)
            np.testing.assert_array_equal(driver.failed, failed)
            assert sum(driver.travels.values()) == 0
    assert len(targets["erf-doors"]) >= 4 and set(targets["erf-doors"]) == {2}, targets
    assert targets["erf-reach"][:4] == [2, 2, 2, 4], targets


def test_the_summary_counts_a_map_drivers_travels_over_the_folders_runs(tmp_path):
    """explore's summary sums the ledger's travel counts over every run of the folder, and says
    nothing of travels for a driver without a map."""
    from lspe_offline.explore.session import ExploreResult, describe

    runs = [{"seconds": 60.0, "travels": {"arrived": 2, "blocked": 1, "timed out": 0, "again": 1}},
            {"seconds": 30.0, "travels": {"arrived": 1, "blocked": 0, "timed out": 1, "again": 0}}]
    result = ExploreResult(tmp_path, ledger={"level": "hard", "layout_seed": 3, "runs": runs})
    assert result.travels == {"arrived": 3, "blocked": 1, "timed out": 1, "again": 1}
    assert ("travels to the map's places: 3 of 5 arrived, 1 blocked, 1 timed out; 1 set out again"
            in describe(result)), describe(result)
    plain = ExploreResult(tmp_path, ledger={"level": "hard", "layout_seed": 3, "runs": [{"seconds": 5.0}]})
    assert plain.travels is None and "travels" not in describe(plain)


def _drive_map_driver(driver, policy, steps: int) -> None:
    frame, pose = np.zeros((32, 32, 3), np.uint8), np.zeros(3)
    for _ in range(steps):
        policy.pose = pose.copy()
        driver.see(frame, pose, (0.0, 0.0))
        driver.command(pose, False)
        pose = pose + [0.1 * np.cos(pose[2]), 0.1 * np.sin(pose[2]), 0.0]


@pytest.mark.parametrize("keep", [True, False])
def test_a_map_drivers_memory_outlives_a_run_when_kept(keep):
    """Run 1 travels to the map's far end (cell 4) and explores there. A second run that keeps the
    map's memory starts with run 1's visits and ERF at the map's cells, and with its frontier grid in
    the odometry frame (``keep_grid``); one that forgets starts empty."""
    from lspe_offline.explore.drivers import FrontierConfig, FrontierDriver, MapFrontierDriver

    policy = MapPolicy()
    local = FrontierDriver(ZeroBonus(), FrontierConfig())
    driver = MapFrontierDriver(policy, local, dt=0.1, travel_seconds=3.0, local_seconds=1.0)
    driver.start_run(0)
    _drive_map_driver(driver, policy, 60)
    assert driver.targets[0] == 4 and driver.visited[4] > 0
    grid, visited, erf_n = dict(local.visits), driver.visited.copy(), driver.erf_n.copy()
    assert erf_n.sum() > 0
    driver.start_run(1, keep_grid=keep, keep_places=keep)
    if keep:
        assert local.visits == grid
        np.testing.assert_array_equal(driver.visited, visited)
        np.testing.assert_array_equal(driver.erf_n, erf_n)
    else:
        assert not local.visits and not driver.visited.any() and not driver.erf_n.any()
    assert driver.mode == "travel" and driver.target is None and driver.targets == []


def test_explore_keeps_its_drivers_memory_across_the_runs_of_a_call(tmp_path, checkpoint):
    """explore() hands the driver keep_grid (powered) and keep_places from the second run of a call on:
    with keep_maps the first run is the same and the second differs (it fails if the flag is dropped)."""
    paths = {}
    for keep in (True, False):
        result = explore(config(tmp_path / f"k{keep}", checkpoint, driver="erf", minutes=0.5,
                                run_seconds=15.0, keep_maps=keep))
        assert len(result.runs) == 2
        paths[keep] = [run.pose[:, :2] for run in result.runs]
    np.testing.assert_allclose(paths[True][0], paths[False][0])
    n = min(len(paths[True][1]), len(paths[False][1]))
    assert np.abs(paths[True][1][:n] - paths[False][1][:n]).max() > 1e-3
