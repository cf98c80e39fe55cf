"""replay: an .rrd of a recorded run that Rerun reads back with the right entities and frames."""

from __future__ import annotations

import json
import logging
import math
import os
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
import rerun.chunk as rrc

from lspe_offline.bags.messages import header, yaw_quaternion
from lspe_offline.bags.writer import BagWriter
from lspe_offline.errors import LspeError
from lspe_offline.replay import rerun_log as ent
from lspe_offline.replay.pca import PCA
from lspe_offline.replay.replay import ReplayConfig, replay

RERUN = Path(__file__).resolve().parents[2] / ".venv" / "bin" / "rerun"


# --- reading an .rrd back ------------------------------------------------------------


def read_entities(path: Path) -> dict[str, dict[str, list]]:
    """Entity path -> column name -> values (Python lists), over every chunk of the recording."""
    out: dict[str, dict[str, list]] = {}
    for chunk in rrc.RrdReader(path).store().stream():
        batch = chunk.to_record_batch()
        cols = out.setdefault(chunk.entity_path.lstrip("/"), {})
        for name in batch.schema.names:
            cols.setdefault(name, []).extend(batch.column(name).to_pylist())
    return out


def scalar_series(entities: dict, path: str) -> tuple[np.ndarray, np.ndarray]:
    """(frame, value) of a scalar entity, sorted by frame."""
    cols = entities[path]
    frames = np.asarray(cols[ent.FRAME_TIMELINE])
    values = np.asarray([v[0] for v in cols["Scalars:scalars"]], np.float64)
    order = np.argsort(frames, kind="stable")
    return frames[order], values[order]


def verify(path: Path) -> None:
    env = dict(os.environ, RERUN_ANALYTICS="0")
    res = subprocess.run([str(RERUN), "rrd", "verify", str(path)], check=False, capture_output=True,
                         text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr


# --- a small bag written by hand -------------------------------------------------------


def write_bag(path: Path, episodes: int = 2, frames: int = 12, level: str | None = None,
              junk_marker: bool = False) -> Path:
    """Camera at 10 Hz (JPEG), odometry at 20 Hz, commands at 10 Hz, with episode markers (and, with
    ``junk_marker``, a marker message that is not JSON after each start)."""
    with BagWriter(path, chunk_size=16384) as w:
        t = 1_700_000_000_000_000_000
        for e in range(episodes):
            marker = {"event": "start", "episode": e, "goal": [3.0, 1.0 + e]}
            if level is not None:
                marker.update(level=level, layout_seed=e)
            w.write("/lspe/episode", "std_msgs/msg/String", {"data": json.dumps(marker)}, t)
            if junk_marker:
                w.write("/lspe/episode", "std_msgs/msg/String", {"data": "start?"}, t + 3)
            for i in range(frames * 2):
                x, y, yaw = 0.05 * i, 0.01 * i * e, 0.02 * i
                w.write("/odom", "nav_msgs/msg/Odometry", {
                    "header": header(t, "odom"), "child_frame_id": "base_link",
                    "pose": {"pose": {"position": {"x": x, "y": y, "z": 0.0},
                                      "orientation": yaw_quaternion(yaw)}, "covariance": [0.0] * 36},
                    "twist": {"twist": {"linear": {"x": 0.5, "y": 0.0, "z": 0.0},
                                        "angular": {"x": 0.0, "y": 0.0, "z": 0.2}},
                              "covariance": [0.0] * 36}}, t)
                if i % 2 == 0:
                    img = np.full((16, 16, 3), (i * 10) % 255, np.uint8)
                    jpeg = cv2.imencode(".jpg", img)[1].tobytes()
                    w.write("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage",
                            {"header": header(t, "camera"), "format": "jpeg", "data": jpeg}, t + 1)
                    w.write("/cmd_vel", "geometry_msgs/msg/Twist",
                            {"linear": {"x": 0.5 + 0.01 * i, "y": 0.0, "z": 0.0},
                             "angular": {"x": 0.0, "y": 0.0, "z": 0.2}}, t + 2)
                t += 50_000_000
            w.write("/lspe/episode", "std_msgs/msg/String",
                    {"data": json.dumps({"event": "end", "episode": e})}, t)
            t += 1_000_000_000
    return path


# --- tests ---------------------------------------------------------------------------


def test_pca_is_deterministic_and_orders_axes() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 6)) * np.array([5.0, 2.0, 1.0, 0.1, 0.1, 0.1])
    pca = PCA.fit(x)
    y = pca.transform(x)
    assert y.shape == (200, 3)
    assert np.all(np.diff(y.var(axis=0)) < 0)
    np.testing.assert_allclose(PCA.fit(x).components, pca.components)
    assert PCA.fit(x[:2]).transform(x).shape == (200, 3)  # fewer rows than axes pads with zeros


def test_bag_replay_frames_poses_and_jpeg(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "run.mcap")
    out = replay(ReplayConfig(data=bag, out=tmp_path / "run.rrd"))
    assert out == tmp_path / "run.rrd" and out.is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries left
    verify(out)
    entities = read_entities(out)
    for path in (ent.CAMERA, ent.MAP_ROBOT, ent.MAP_HEADING, ent.MAP_TRAIL, ent.MAP_GOAL,
                 f"{ent.COMMAND_VX}/{ent.RECORDED}", f"{ent.COMMAND_WZ}/{ent.RECORDED}"):
        assert path in entities, path
    cam = entities[ent.CAMERA]
    assert sorted(cam[ent.FRAME_TIMELINE]) == list(range(24))
    assert len(cam[ent.BAG_TIMELINE]) == 24
    # The JPEG is the bag's own bytes.
    blob = bytes(cam["EncodedImage:blob"][0][0])
    assert blob[:2] == b"\xff\xd8"
    frames, vx = scalar_series(entities, f"{ent.COMMAND_VX}/{ent.RECORDED}")
    assert list(frames) == list(range(24))
    # Each command is logged just after its frame, so a frame holds the one before it.
    np.testing.assert_allclose(vx[:3], [0.0, 0.5, 0.52], atol=1e-6)
    # Trails restart with each episode: the first frame of episode 1 is a single point.
    trail = entities[ent.MAP_TRAIL]["LineStrips2D:strips"]
    order = np.argsort(entities[ent.MAP_TRAIL][ent.FRAME_TIMELINE])
    lengths = [len(trail[i][0]) for i in order]
    assert lengths[11] == 12 and lengths[12] == 2


def test_a_marker_the_converter_skips_replay_skips_too(tmp_path: Path, caplog) -> None:
    """A marker that is not JSON: the converter's reading warns and skips it, and replay reads markers
    with it, so a bag that converts replays (the same frames and episodes as without the marker)."""
    from lspe_offline.replay.run import frames_from_bag

    clean = frames_from_bag(write_bag(tmp_path / "clean.mcap"))
    with caplog.at_level(logging.WARNING, logger="lspe_offline"):
        junk = frames_from_bag(write_bag(tmp_path / "junk.mcap", junk_marker=True))
    assert caplog.text.count("is not JSON; ignored") == 2
    for name in ("index", "episode", "pose", "command", "time_ns", "goal_world"):
        np.testing.assert_array_equal(getattr(junk, name), getattr(clean, name), err_msg=name)
    assert junk.episodes_meta == clean.episodes_meta and set(junk.episodes_meta) == {0, 1}


def test_episode_filter_and_bad_input(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "run.mcap")
    out = replay(ReplayConfig(data=bag, out=tmp_path / "one.rrd", episodes=[1]))
    frames = read_entities(out)[ent.CAMERA][ent.FRAME_TIMELINE]
    assert sorted(frames) == list(range(12, 24))
    with pytest.raises(LspeError, match="episodes 7"):
        replay(ReplayConfig(data=bag, out=tmp_path / "bad.rrd", episodes=[7]))
    assert not (tmp_path / "bad.rrd").exists()
    with pytest.raises(LspeError, match="out"):
        replay(ReplayConfig(data=bag))
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a bag")
    with pytest.raises(LspeError, match="junk"):
        replay(ReplayConfig(data=junk, out=tmp_path / "j.rrd"))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_floor_plan_from_simulator_layout(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "sim.mcap", level="easy")
    out = replay(ReplayConfig(data=bag, out=tmp_path / "sim.rrd"))
    plans = read_entities(out)[ent.MAP_FLOOR]
    assert sorted(plans[ent.FRAME_TIMELINE]) == [0, 12]  # one plan per episode, at its first frame
    assert math.isfinite(len(plans["Image:buffer"][0]))


# --- with a checkpoint and a policy ----------------------------------------------------


def dataset_from_bag(bag: Path, size: int = 16):
    """A decoded dataset with the fields replay and relabel read, made straight from the bag.

    Stands in for ``open_training_data`` so the model part is tested on its own.
    """
    from types import SimpleNamespace

    from lspe_offline.replay.run import frames_from_bag

    fr = frames_from_bag(bag)
    images = np.stack([cv2.resize(cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_COLOR)[..., ::-1],
                                  (size, size)) for j in fr.jpeg])
    frame_index = np.concatenate([np.arange((fr.episode == e).sum()) for e in np.unique(fr.episode)])
    n = len(fr)
    reward = np.zeros(n, np.float32)
    reward[np.r_[np.flatnonzero(np.diff(fr.episode)), n - 1]] = 1.0
    return SimpleNamespace(images=images, action=fr.command, reward=reward, done=reward > 0,
                           goal=np.tile([1.0, 0.5], (n, 1)).astype(np.float32),
                           state=np.tile([0.5, 0.2], (n, 1)).astype(np.float32),
                           pose=fr.pose.astype(np.float32), episode_index=fr.episode,
                           frame_index=frame_index, fps=10)


def test_dataset_from_bag_offers_only_what_a_decoded_dataset_has(tmp_path: Path, duck_typed) -> None:
    from lspe_offline.data.cache import DecodedDataset

    duck_typed(dataset_from_bag(write_bag(tmp_path / "b.mcap")), DecodedDataset)


def tiny_checkpoint(folder: Path, size: int = 16) -> Path:
    from lspe_offline.model.lspe import LSPEModel, ModelConfig

    cfg = ModelConfig(image_size=size, conv_channels=8, conv_layers=2, trunk_dim=8, latent_dim=6,
                      fusion_hidden=16, horizon=2, dspn_hidden=32, dspn_layers=2, time_embed_dim=8,
                      diffusion_steps=20, inverse_hidden=16)
    return LSPEModel(cfg, seed=0).save(folder)


def tiny_policy(folder: Path, checkpoint: Path) -> Path:
    """A policy folder in the layout ``Policy.load`` reads, with an untrained actor."""
    import torch

    from lspe_offline.checkpoint import save_pretrained
    from lspe_offline.model.lspe import LSPEModel
    from lspe_offline.policy.inference import ENCODER_DIR, POLICY_TYPE, GaussianActor

    model = LSPEModel.load(checkpoint)
    obs_dim = model.latent_dim + 4
    torch.manual_seed(0)
    actor = GaussianActor(obs_dim, 2, 16, 2)
    tensors = {f"actor.{k}": v for k, v in actor.state_dict().items()}
    tensors.update(obs_mean=torch.zeros(obs_dim), obs_std=torch.ones(obs_dim),
                   noise=torch.randn(4, model.trunk_dim))
    save_pretrained(folder, {"policy_type": POLICY_TYPE, "obs_dim": obs_dim, "action_dim": 2,
                             "hidden_dim": 16, "num_layers": 2, "ddim_steps": 3}, tensors)
    model.save(folder / ENCODER_DIR)
    return folder


def test_model_and_policy_views_and_relabel_equality(tmp_path: Path) -> None:
    from lspe_offline.rewards.relabel import RelabelConfig, relabel

    bag = write_bag(tmp_path / "run.mcap", episodes=3, frames=10)
    ds = dataset_from_bag(bag)
    ckpt = tiny_checkpoint(tmp_path / "ckpt")
    policy = tiny_policy(tmp_path / "policy", ckpt)
    cfg = ReplayConfig(data=tmp_path / "ds", checkpoint=ckpt, policy=policy, out=tmp_path / "m.rrd",
                       num_samples=4, ddim_steps=3, batch_size=7, seed=3)
    out = replay(cfg, dataset=ds)
    verify(out)
    entities = read_entities(out)
    for path in (ent.CAMERA, ent.MAP_ROBOT, ent.REWARD_TASK, ent.REWARD_EXPLORATION, ent.UNCERTAINTY,
                 f"{ent.LATENT_U}/{ent.TRAJECTORY}", f"{ent.LATENT_U}/{ent.CURRENT}",
                 f"{ent.LATENT_U}/{ent.SAMPLES}", f"{ent.LATENT_Z}/{ent.SAMPLES}",
                 f"{ent.LATENT_Z}/{ent.ACTUAL_FUTURE}", f"{ent.COMMAND_VX}/{ent.POLICY}",
                 f"{ent.COMMAND_WZ}/{ent.POLICY}"):
        assert path in entities, path
    n = 30
    assert sorted(entities[ent.CAMERA][ent.FRAME_TIMELINE]) == list(range(n))
    samples = entities[f"{ent.LATENT_U}/{ent.SAMPLES}"]["Points3D:positions"]
    assert len(samples) == n and all(len(s) == 4 for s in samples)
    frames, f_logged = scalar_series(entities, ent.REWARD_EXPLORATION)
    assert list(frames) == list(range(n))
    expected = relabel(RelabelConfig(data=tmp_path / "ds", checkpoint=ckpt, num_samples=4,
                                     ddim_steps=3, batch_size=7, seed=3, device="cpu", progress=False),
                       dataset=ds, write=False).columns["bonus"]
    np.testing.assert_allclose(f_logged, expected, rtol=1e-6, atol=0)
    assert (f_logged > 0).sum() >= n - 3  # every transition but the episode ends has a bonus
    _, trace = scalar_series(entities, ent.UNCERTAINTY)
    assert np.all(trace > 0)
    _, act = scalar_series(entities, f"{ent.COMMAND_VX}/{ent.POLICY}")
    assert act.shape == (n,) and np.all(np.isfinite(act))

    # An episode filter shows fewer frames but keeps relabel's numbers for them.
    cfg.episodes, cfg.out = [1], tmp_path / "one.rrd"
    entities = read_entities(replay(cfg, dataset=ds))
    frames, f_one = scalar_series(entities, ent.REWARD_EXPLORATION)
    assert list(frames) == list(range(10, 20))
    np.testing.assert_allclose(f_one, expected[10:20], rtol=1e-6, atol=0)


# --- the acceptance test: a simulated run, its conversion, a checkpoint and a policy ----


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Two short simulated runs, converted once into a private cache."""
    from lspe_offline.data.sources import open_training_data
    from lspe_offline.sim import SimConfig, simulate

    root = tmp_path_factory.mktemp("sim")
    bag = root / "runs.mcap"
    simulate(SimConfig(runs=2, seed=0, out=bag, max_run_seconds=4.0, layouts=2))
    cache = root / "cache"
    dataset = open_training_data(bag, cache_dir=cache)
    ckpt = tiny_checkpoint(root / "ckpt", size=int(dataset.images.shape[1]))
    return {"bag": bag, "cache": cache, "dataset": dataset, "ckpt": ckpt,
            "policy": tiny_policy(root / "policy", ckpt)}


def test_simulated_run_with_checkpoint_and_policy(sim_run: dict, tmp_path: Path) -> None:
    from lspe_offline.bags.reader import BagReader
    from lspe_offline.rewards.relabel import RelabelConfig, relabel

    bag, dataset = sim_run["bag"], sim_run["dataset"]
    cfg = ReplayConfig(data=bag, checkpoint=sim_run["ckpt"], policy=sim_run["policy"],
                       out=tmp_path / "sim.rrd", cache_dir=sim_run["cache"], seed=5, batch_size=32)
    out = replay(cfg)
    verify(out)
    entities = read_entities(out)
    expected_entities = {
        ent.CAMERA, ent.MAP_FLOOR, ent.MAP_ROBOT, ent.MAP_HEADING, ent.MAP_TRAIL, ent.MAP_GOAL,
        ent.REWARD_TASK, ent.REWARD_EXPLORATION, ent.UNCERTAINTY,
        *(f"{root}/{leaf}" for root in (ent.LATENT_U, ent.LATENT_Z)
          for leaf in (ent.TRAJECTORY, ent.CURRENT, ent.SAMPLES)),
        f"{ent.LATENT_Z}/{ent.ACTUAL_FUTURE}",
        *(f"{c}/{who}" for c in (ent.COMMAND_VX, ent.COMMAND_WZ) for who in (ent.RECORDED, ent.POLICY)),
    }
    assert expected_entities <= set(entities), expected_entities - set(entities)

    # Every camera message of the bag is a frame, with the bag's JPEG bytes and clock.
    camera_msgs = sum(1 for _ in BagReader(bag).messages(["/camera/image_raw/compressed"], decode=False))
    cam = entities[ent.CAMERA]
    assert sorted(cam[ent.FRAME_TIMELINE]) == list(range(camera_msgs))
    assert len(cam[ent.BAG_TIMELINE]) == camera_msgs
    assert bytes(cam["EncodedImage:blob"][0][0])[:2] == b"\xff\xd8"
    # The model scored every row of the converted dataset, each shown at its own camera frame.
    n = len(dataset)
    assert n < camera_msgs  # 10 fps rows under a 15 Hz camera
    frames, f_logged = scalar_series(entities, ent.REWARD_EXPLORATION)
    assert len(f_logged) == n and np.all(np.diff(frames) >= 0)
    samples = entities[f"{ent.LATENT_U}/{ent.SAMPLES}"]["Points3D:positions"]
    assert len(samples) == n and {len(s) for s in samples} == {cfg.num_samples}

    expected = relabel(RelabelConfig(data=bag, checkpoint=sim_run["ckpt"], seed=5, batch_size=32,
                                     device="cpu", progress=False),
                       dataset=dataset, write=False).columns["bonus"]
    np.testing.assert_array_equal(f_logged.astype(np.float32), expected)
    _, task = scalar_series(entities, ent.REWARD_TASK)
    np.testing.assert_array_equal(task, np.asarray(dataset.reward, np.float32).reshape(-1))
    _, policy_vx = scalar_series(entities, f"{ent.COMMAND_VX}/{ent.POLICY}")
    assert len(policy_vx) == n and np.all(np.isfinite(policy_vx))


def test_cli_replays_a_simulated_bag(sim_run: dict, tmp_path: Path) -> None:
    from lspe_offline_cli.main import main

    out = tmp_path / "cli.rrd"
    assert main(["replay", "--data", str(sim_run["bag"]), "--out", str(out), "--episodes", "1"]) == 0
    verify(out)
    plans = read_entities(out)[ent.MAP_FLOOR]
    assert len(plans[ent.FRAME_TIMELINE]) == 1  # the one episode's floor plan
    assert main(["replay", "--data", str(sim_run["bag"]), "--out", str(tmp_path / "x.txt")]) == 2


def test_graph_policy_replay_shows_its_localisation_and_waypoints(tmp_path: Path) -> None:
    """A hierarchical (graph) policy's replay draws where it believed the robot was and the waypoint
    it drove to, for every frame, on the map."""
    from lspe_offline.model.lspe import LSPEModel
    from lspe_offline.policy.train import PolicyTrainConfig, train_policy

    bag = write_bag(tmp_path / "run.mcap", episodes=3, frames=10)
    ds = dataset_from_bag(bag)
    ckpt = tiny_checkpoint(tmp_path / "ckpt")
    train_policy(PolicyTrainConfig(out=tmp_path / "pol", checkpoint=ckpt, steps=5, batch_size=8, hidden_dim=16,
                                   num_samples=4, ddim_steps=3, log_every=5, save_every=5, learner="graph",
                                   feature_cache_dir=tmp_path / "cache", progress=False, device="cpu"),
                 dataset=ds, model=LSPEModel.load(ckpt))
    cfg = ReplayConfig(data=tmp_path / "ds", policy=tmp_path / "pol" / "policy", out=tmp_path / "g.rrd",
                       batch_size=7)
    entities = read_entities(replay(cfg, dataset=ds))
    n = 30
    for path in (ent.MAP_LOCALISED, ent.MAP_WAYPOINT, ent.MAP_WAYPOINT_LINE):
        assert path in entities, path
    localised = entities[ent.MAP_LOCALISED]["Points2D:positions"]
    waypoints = entities[ent.MAP_WAYPOINT]["Points2D:positions"]
    assert len(localised) == n and len(waypoints) == n
    assert np.isfinite(np.concatenate(waypoints)).all()
