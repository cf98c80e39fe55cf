"""What a user sees on the way from a bag to a robot (issue #16): Ctrl-C saves and resumes exactly, the
pose probe says when it cannot mean anything, ICM is quiet, the evaluation's pictures explain
themselves, and ``convert`` keeps a camera's aspect ratio."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch

from lspe_offline.checkpoint import deferred_interrupt, load_training_state
from lspe_offline.data.images import IMAGE_FITS, fit_image
from lspe_offline.errors import LspeError
from lspe_offline.model.lspe import LSPEModel, ModelConfig
from lspe_offline.model.pretrain import PretrainConfig, pretrain

TINY = dict(image_size=32, conv_channels=8, conv_layers=2, trunk_dim=16, latent_dim=8, fusion_hidden=32,
            dspn_hidden=32, dspn_layers=1, inverse_hidden=16, batch_size=8, augment_pad=2,
            progress=False, device="cpu")
TINY_FLAGS = ["--image-size", "32", "--conv-channels", "8", "--conv-layers", "2", "--trunk-dim", "16",
              "--latent-dim", "8", "--fusion-hidden", "32", "--dspn-hidden", "32", "--dspn-layers", "1",
              "--inverse-hidden", "16", "--batch-size", "8", "--augment-pad", "2", "--no-progress",
              "--device", "cpu"]


# --- 1. Ctrl-C and periodic checkpoints -------------------------------------------------------


@pytest.fixture(autouse=True)
def _sigint_handled():
    """Ctrl-C needs SIGINT handled: a test run started in the background (``nohup``, ``&`` in a script)
    inherits it ignored, and then there is nothing to hold back."""
    previous = signal.getsignal(signal.SIGINT)
    if previous in (signal.SIG_IGN, None):
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def _sigint_default() -> None:
    """``preexec_fn`` of an interrupted child: SIGINT back to its default, so Python handles it."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_second_ctrl_c_interrupts_at_once_and_the_handler_comes_back():
    before = signal.getsignal(signal.SIGINT)
    with deferred_interrupt() as interrupted:
        assert not interrupted()
        signal.raise_signal(signal.SIGINT)  # held back
        assert interrupted()
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before


INTERRUPTIBLE = ("import signal, sys, torch\n"
                 # A shell may start background jobs with SIGINT ignored: the test wants Ctrl-C's default.
                 "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
                 # Bit-identical means the same float sums: as many threads as the resuming process.
                 "torch.set_num_threads(int(sys.argv.pop(1)))\n"
                 "from lspe_offline_cli.main import main\n"
                 "sys.exit(main(sys.argv[1:]))\n")


def test_ctrl_c_in_pretrain_saves_a_checkpoint_that_resumes_bit_identically(tiny_sim_bag, tmp_path,
                                                                            same_tensors):
    out = tmp_path / "interrupted"
    args = ["pretrain", "--data", str(tiny_sim_bag.path), "--cache-dir", str(tiny_sim_bag.cache), "--out", str(out),
            "--steps", "1000000", "--save-every", "5", "--no-diagnostics", "--seed", "0", *TINY_FLAGS]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    proc = subprocess.Popen([sys.executable, "-c", INTERRUPTIBLE, str(torch.get_num_threads()), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=_sigint_default)
    state_file = out / "checkpoint" / "training_state.pt"
    deadline = time.monotonic() + 240
    while not state_file.is_file() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 130, stderr
    assert "lspe-offline pretrain: interrupted" in stderr and "--resume continues" in stderr

    saved = json.loads((out / "checkpoint" / "config.json").read_text())["step"]
    assert 5 <= saved < 1_000_000 and load_training_state(out / "checkpoint")["step"] == saved
    LSPEModel.load(out / "checkpoint")  # loadable as it is

    base = PretrainConfig(data=str(tiny_sim_bag.path), cache_dir=str(tiny_sim_bag.cache), save_every=5, diagnostics=False,
                          seed=0, steps=saved + 7, **TINY)
    resumed = pretrain(dataclasses.replace(base, out=str(out), resume=True))
    straight = pretrain(dataclasses.replace(base, out=str(tmp_path / "straight")))
    assert resumed.steps == straight.steps == saved + 7
    same_tensors(straight.checkpoint / "model.safetensors", resumed.checkpoint / "model.safetensors")
    assert [h["loss/total"] for h in resumed.history] == [h["loss/total"] for h in straight.history]


def test_pretrain_ctrl_c_mid_step_finishes_the_step_and_periodic_saves_can_be_off(tiny_sim_bag, tmp_path,
                                                                                    monkeypatch, same_tensors):
    from lspe_offline.model import pretrain as module

    base = PretrainConfig(data=str(tiny_sim_bag.path), cache_dir=str(tiny_sim_bag.cache), save_every=0, diagnostics=False,
                          steps=9, **TINY)
    real, calls = module.train_step, []

    def ctrl_c_inside(*args, **kwargs):
        calls.append(1)
        if len(calls) == 4:
            signal.raise_signal(signal.SIGINT)  # before this step's update: it must still happen
        return real(*args, **kwargs)

    monkeypatch.setattr(module, "train_step", ctrl_c_inside)
    with pytest.raises(KeyboardInterrupt):
        pretrain(dataclasses.replace(base, out=str(tmp_path / "split")))
    monkeypatch.undo()
    assert load_training_state(tmp_path / "split" / "checkpoint")["step"] == 4
    resumed = pretrain(dataclasses.replace(base, out=str(tmp_path / "split"), resume=True))
    straight = pretrain(dataclasses.replace(base, out=str(tmp_path / "straight")))
    same_tensors(straight.checkpoint / "model.safetensors", resumed.checkpoint / "model.safetensors")


def test_ctrl_c_in_train_policy_saves_a_checkpoint_that_resumes_bit_identically(tmp_path, monkeypatch,
                                                                                 tiny_model, tiny_dataset,
                                                                                 same_tensors):
    from lspe_offline.policy.iql import IQL
    from lspe_offline.policy.train import PolicyTrainConfig, train_policy

    model, data = tiny_model(), tiny_dataset()
    model.save(tmp_path / "lspe")
    base = PolicyTrainConfig(checkpoint=tmp_path / "lspe", steps=30, batch_size=16, hidden_dim=32,
                             num_samples=4, ddim_steps=3, log_every=10, save_every=0,
                             feature_cache_dir=tmp_path / "cache", progress=False, device="cpu")
    real, calls = IQL.step, []

    def ctrl_c_inside(self, batch, *args, **kwargs):
        calls.append(1)
        if len(calls) == 13:
            signal.raise_signal(signal.SIGINT)
        return real(self, batch, *args, **kwargs)

    monkeypatch.setattr(IQL, "step", ctrl_c_inside)
    split = tmp_path / "split"
    with pytest.raises(KeyboardInterrupt):
        train_policy(dataclasses.replace(base, out=split), data, model)
    monkeypatch.undo()
    assert load_training_state(split / "checkpoint")["step"] == 13 and not (split / "policy").exists()
    resumed = train_policy(dataclasses.replace(base, out=split, resume=True), data, model)
    straight = train_policy(dataclasses.replace(base, out=tmp_path / "straight"), data, model)
    same_tensors(tmp_path / "straight" / "checkpoint" / "model.safetensors",
                 split / "checkpoint" / "model.safetensors")
    same_tensors(tmp_path / "straight" / "policy" / "model.safetensors", split / "policy" / "model.safetensors")
    assert resumed["history"] == straight["history"]


# --- 2. the pose probe on too few episodes ------------------------------------------------------


def probe_dataset(episodes: int, length: int = 40, pose: bool = True):
    rng = np.random.default_rng(episodes)
    n = episodes * length
    xy = rng.normal(size=(n, 3)).astype(np.float32) if pose else np.full((n, 3), np.nan, np.float32)
    return SimpleNamespace(images=rng.integers(0, 256, (n, 16, 16, 3), dtype=np.uint8), pose=xy,
                           episode_index=np.repeat(np.arange(episodes), length))


def test_probe_dataset_offers_only_what_a_decoded_dataset_has(duck_typed):
    from lspe_offline.data.cache import DecodedDataset

    duck_typed(probe_dataset(2), DecodedDataset)


def probe_model() -> LSPEModel:
    return LSPEModel(ModelConfig(image_size=16, conv_channels=4, conv_layers=2, trunk_dim=6, latent_dim=5,
                                 fusion_hidden=16, dspn_hidden=16, dspn_layers=1, time_embed_dim=8,
                                 num_samples=2, ddim_steps=2, inverse_hidden=8), seed=0).eval()


def test_probe_holds_out_at_least_two_episodes_and_refuses_fewer():
    from lspe_offline.model.diagnostics import holdout_split

    # Four episodes at a quarter held out used to test on one.
    train, test = holdout_split(np.repeat(np.arange(4), 5), 0.25, seed=0)
    assert len(set(np.repeat(np.arange(4), 5)[test])) == 2 and train.sum() == 10
    with pytest.raises(LspeError, match=r"^only 3 episodes; the pose probe needs 4 \(2 held out, 2 to fit\)$"):
        holdout_split(np.repeat(np.arange(3), 5), 0.25)


@pytest.mark.parametrize("episodes,pose,note", [(1, True, "only 1 episode"), (3, True, "only 3 episodes"),
                                                (6, False, "no odometry poses")])
def test_probe_on_too_little_data_says_n_a_and_why(episodes, pose, note):
    from lspe_offline.model.diagnostics import diagnose, format_report

    report = diagnose(probe_model(), probe_dataset(episodes, pose=pose), max_frames=500)
    assert note in report["probe_note"]
    for side in ("trained", "untrained"):
        assert report[side]["pose_r2_u"] is None and report[side]["pose_r2_z_y"] is None
        assert report[side]["effective_rank_u"] > 0  # the rest is still measured
    json.dumps(report)  # None is JSON null
    table = format_report(report)
    assert "nan" not in table and f"pose probe n/a: {report['probe_note']}" in table
    row = next(line for line in table.splitlines() if line.startswith("pose_r2_u "))
    assert row.split()[1:] == ["n/a", "n/a"]


def test_probe_on_enough_episodes_reports_numbers():
    from lspe_offline.model.diagnostics import diagnose, format_report

    report = diagnose(probe_model(), probe_dataset(6), max_frames=500)
    assert "probe_note" not in report and report["test_episodes"] == 2 and report["test_frames"] == 80
    assert all(isinstance(report[s]["pose_r2_u"], float) for s in ("trained", "untrained"))
    assert "2 held-out episodes with 80 frames" in format_report(report)


# --- 3. ICM without torch's requires_grad warning -------------------------------------------------


def test_icm_bonus_raises_no_warning():
    from lspe_offline.rewards.icm import ICMConfig, icm_bonus

    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (24, 16, 16, 3), dtype=np.uint8)
    action = rng.uniform(-0.5, 0.5, (24, 2)).astype(np.float32)
    successor = np.r_[np.arange(1, 12), -1, np.arange(13, 24), -1]
    warn_always = torch.is_warn_always_enabled()
    torch.set_warn_always(True)  # torch warns once per process: an earlier test must not hide it
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            bonus, stats = icm_bonus(images, action, successor, ICMConfig(steps=3, batch_size=8,
                                                                          feature_dim=8), seed=0,
                                     progress=False)
    finally:
        torch.set_warn_always(warn_always)
    assert np.isfinite(bonus).all() and stats["forward_loss_last"] >= 0


# --- 4. the evaluation's pictures ------------------------------------------------------------------


def heatmap_panels(count: int):
    from lspe_offline.evaluation.metrics import CoverageGrid
    from lspe_offline.evaluation.plots import HeatmapPanel

    grid = CoverageGrid(origin=(0.0, 0.0), cell=0.5, free=np.ones((8, 10), bool))
    panels = []
    for k in range(count):
        t = np.linspace(0, 1, 40)[:, None]
        xy = np.concatenate([0.5 + 3.5 * t, 0.5 + (1 + k) * t], axis=1)
        panels.append(HeatmapPanel([xy, xy[:10]], grid, start=tuple(xy[0]), goal=tuple(xy[-1]),
                                   title=f"ep {k} · layout 3\nfail · SPL 0.00 · cov 0.{k}2"))
    return panels


def test_heatmap_has_a_labelled_colour_bar_a_legend_and_a_title_clear_of_the_panels(tmp_path):
    from lspe_offline.evaluation.plots import VISITS_LABEL, coverage_heatmap, heatmap_figure

    fig = heatmap_figure(heatmap_panels(4), "runs/policy/abc · easy · success 0.00")
    import matplotlib.pyplot as plt  # after the figure, which picked the Agg backend
    try:
        bars = [ax for ax in fig.axes if ax.get_ylabel() == VISITS_LABEL]
        assert len(bars) == 1 and "visits" in VISITS_LABEL and "log" in VISITS_LABEL
        assert bars[0].get_ylim()[1] >= 10  # the scale runs up to the most visited cell's count
        assert {t.get_text() for t in fig.legends[0].get_texts()} == {"path driven", "start", "goal"}
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        title = fig._suptitle.get_window_extent(renderer)
        panels = [ax for ax in fig.axes if ax.get_title()]
        assert len(panels) == 4
        for ax in panels:  # (tight_layout left the two-line panel titles 1 px into the suptitle)
            assert title.y0 >= ax.title.get_window_extent(renderer).y1, ax.get_title()
    finally:
        plt.close(fig)
    path = coverage_heatmap(heatmap_panels(1), tmp_path / "heatmap.png", "t")
    assert cv2.imread(str(path)) is not None


def test_frame_strip_says_which_episode_and_step(tmp_path):
    from lspe_offline.evaluation.plots import frame_captions, frame_strip, frame_strip_image

    frames = [np.full((64, 64, 3), 100 + 5 * i, np.uint8) for i in range(30)]
    heading, captions = frame_captions(30, [0, 10, 29], episode=4)
    assert heading == "episode 4: the robot's camera, 3 of its 30 frames"
    assert captions == ["step 0", "step 10", "step 29"]
    plain = frame_strip_image(frames, count=3)
    captioned = frame_strip_image(frames, count=3, episode=4)
    assert plain.shape == (128, 3 * 128 + 2 * 2, 3)
    assert captioned.shape[1] == plain.shape[1] and captioned.shape[0] > plain.shape[0] + 30
    heading_band, caption_band = captioned[:22], captioned[22 + 128:]
    assert (heading_band < 100).any() and (caption_band < 100).any()  # text was drawn
    np.testing.assert_array_equal(captioned[22:22 + 128], plain)  # the frames themselves unchanged
    written = cv2.imread(str(frame_strip(frames, tmp_path / "frames.png", count=3, episode=4)))
    assert written.shape == captioned.shape


# --- 5. the camera's aspect ratio in convert ---------------------------------------------------------


def camera_frame(h: int = 480, w: int = 640) -> np.ndarray:
    """A grey frame with a white disc of diameter 300 px in the middle (BGR or RGB alike)."""
    img = np.full((h, w, 3), 60, np.uint8)
    cv2.circle(img, (w // 2, h // 2), 150, (255, 255, 255), -1, cv2.LINE_AA)
    return img


def disc_size(img: np.ndarray) -> tuple[int, int]:
    """(width, height) in pixels of the bright disc."""
    ys, xs = np.nonzero(img[..., 1] > 160)
    return int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)


def test_fit_image_keeps_a_disc_round_except_in_stretch():
    frame = camera_frame()
    crop, pad, stretch = (fit_image(frame, 64, mode) for mode in ("crop", "pad", "stretch"))
    w, h = disc_size(crop)
    assert abs(w - h) <= 1 and h == pytest.approx(300 * 64 / 480, abs=1.5)
    w, h = disc_size(pad)
    assert abs(w - h) <= 1 and w == pytest.approx(300 * 64 / 640, abs=1.5)
    assert (pad[:8] == 0).all() and (pad[-8:] == 0).all() and (pad[32, :] == 60).any()  # black bars
    np.testing.assert_array_equal(stretch, cv2.resize(frame, (64, 64), interpolation=cv2.INTER_AREA))
    w, h = disc_size(stretch)
    assert w / h == pytest.approx(0.75, abs=0.06)
    portrait = fit_image(camera_frame(640, 480), 64, "crop")
    assert abs(np.subtract(*disc_size(portrait))) <= 1
    with pytest.raises(ValueError, match="crop, pad, stretch"):
        fit_image(frame, 64, "squash")


def test_square_frames_come_out_as_before_in_every_fit():
    from lspe_offline.data.convert import ImageDecoder

    square = np.random.default_rng(0).integers(0, 256, (100, 100, 3), dtype=np.uint8)
    before = cv2.resize(square, (64, 64), interpolation=cv2.INTER_AREA)
    msg = SimpleNamespace(encoding="rgb8", height=100, width=100, step=300, data=square.tobytes())
    for mode in IMAGE_FITS:
        np.testing.assert_array_equal(fit_image(square, 64, mode), before)
        np.testing.assert_array_equal(ImageDecoder(64, fit=mode)(msg, "/camera"), before)
    np.testing.assert_array_equal(fit_image(before, 64, "crop"), before)  # already the size: untouched


def test_decoder_fits_raw_and_jpeg_frames_and_records_the_camera_size():
    from lspe_offline.data.convert import ImageDecoder

    rgb = camera_frame()
    raw = SimpleNamespace(encoding="rgb8", height=480, width=640, step=640 * 3, data=rgb.tobytes())
    jpeg = SimpleNamespace(format="jpeg", data=cv2.imencode(".jpg", rgb[..., ::-1])[1].tobytes())
    decoder = ImageDecoder(32)  # crop by default
    for msg in (raw, jpeg, jpeg):  # the second JPEG is decoded at a reduced DCT scale
        w, h = disc_size(decoder(msg, "/camera"))
        assert abs(w - h) <= 1, (w, h)
    assert decoder.camera_sizes == {(480, 640)}
    stretched = ImageDecoder(32, fit="stretch")(raw, "/camera")
    np.testing.assert_array_equal(stretched, cv2.resize(rgb, (32, 32), interpolation=cv2.INTER_AREA))


def write_camera_bag(path: Path, steps: int = 20) -> None:
    """One 2 s run: 10 Hz commands, 50 Hz odometry and a 15 Hz 640x480 JPEG camera showing a disc."""
    from lspe_offline.bags.messages import header, yaw_quaternion
    from lspe_offline.bags.topics import CAMERA_COMPRESSED, CMD_VEL, ODOM
    from lspe_offline.bags.writer import BagWriter

    ns, t0 = 1_000_000_000, 1_000_000_000
    end = t0 + steps * ns // 10
    rows = []
    for k in range(steps):
        rows.append((t0 + k * ns // 10, CMD_VEL, "geometry_msgs/msg/Twist",
                     {"linear": {"x": 0.3, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}))
    for t in range(t0, end + 1, ns // 50):
        x = 0.3 * (t - t0) / ns
        rows.append((t + 1_000_000, ODOM, "nav_msgs/msg/Odometry", {
            "header": header(t, "odom"), "child_frame_id": "base_link",
            "pose": {"pose": {"position": {"x": x, "y": 0.0, "z": 0.0}, "orientation": yaw_quaternion(0.0)},
                     "covariance": [0.0] * 36},
            "twist": {"twist": {"linear": {"x": 0.3, "y": 0.0, "z": 0.0},
                                "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}, "covariance": [0.0] * 36}}))
    data = cv2.imencode(".jpg", camera_frame(), [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
    for t in range(t0 + 5_000_000, end + 1, ns // 15):
        rows.append((t + 2_000_000, CAMERA_COMPRESSED, "sensor_msgs/msg/CompressedImage",
                     {"header": header(t, "camera"), "format": "jpeg", "data": data}))
    rows.sort(key=lambda row: row[0])
    with BagWriter(path) as writer:
        for log_t, topic, msgtype, msg in rows:
            writer.write(topic, msgtype, msg, log_t)


def test_convert_crops_a_4_3_camera_to_a_round_disc_and_says_so(tmp_path):
    from lspe_offline.data.cache import DecodedDataset
    from lspe_offline.data.convert import REPORT_FILE, ConvertConfig, convert

    bag = tmp_path / "camera.mcap"
    write_camera_bag(bag)
    convert(bag, tmp_path / "ds", ConvertConfig(image_size=64, progress=False))
    report = json.loads((tmp_path / "ds" / REPORT_FILE).read_text())
    assert report["config"]["image_fit"] == "crop"
    assert report["images"]["fit"] == "crop" and report["images"]["camera_sizes"] == [[480, 640]]
    assert report["images"]["how"].startswith("centre-cropped to a square")
    images = np.asarray(DecodedDataset.open(tmp_path / "ds", cache_dir=tmp_path / "cache",
                                            progress=False).images)
    assert images.shape[1:] == (64, 64, 3)
    for img in images[:: max(1, len(images) // 4)]:
        w, h = disc_size(img)
        assert abs(w - h) <= 2 and h == pytest.approx(40, abs=2), (w, h)


def test_convert_refuses_an_unknown_fit(tmp_path):
    from lspe_offline.data.convert import ConvertConfig, convert

    with pytest.raises(LspeError, match="config field 'image_fit': one of crop, pad, stretch"):
        convert(tmp_path / "missing.mcap", tmp_path / "ds", ConvertConfig(image_fit="squash"))
