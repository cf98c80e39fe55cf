"""``pretrain`` end to end on a simulator bag: learning, no collapse, probe, cache reuse, resume, verbs."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from safetensors.torch import load_file

from lspe_offline.model.lspe import LSPEModel
from lspe_offline.model.pretrain import PretrainConfig, pretrain

TINY = dict(image_size=32, conv_channels=16, conv_layers=3, trunk_dim=24, latent_dim=16,
            fusion_hidden=64, dspn_hidden=96, dspn_layers=2, inverse_hidden=64, batch_size=32,
            augment_pad=2, progress=False, device="cpu")


@pytest.fixture(scope="module")
def bag(tmp_path_factory, easy_bag):
    """Six short runs through one easy layout, recorded at 32x32."""
    out = tmp_path_factory.mktemp("pretrain_bag") / "go2_runs.mcap"
    easy_bag(out, runs=6, seed=1, seconds=15.0)
    return out


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("pretrain_cache")


@pytest.fixture(scope="module")
def trained(bag, cache_dir, tmp_path_factory):
    cfg = PretrainConfig(data=str(bag), cache_dir=str(cache_dir), out=str(tmp_path_factory.mktemp("run")),
                         steps=250, log_every=25, lr=1e-3, seed=0, **TINY)
    return cfg, pretrain(cfg)


def test_pretrain_learns_without_collapse_and_beats_the_untrained_probe(trained):
    _, result = trained
    summary = result.loss_summary(window=30)
    for name in ("loss/total", "loss/dspn", "loss/inverse"):
        start, end = summary[name]
        assert end < start, (name, start, end)
    report = json.loads((result.out / "diagnostics.json").read_text())
    trained_r, untrained_r = report["trained"], report["untrained"]
    assert trained_r["latent_std_u"] > 0.05 and trained_r["latent_std_z"] > 0.05
    assert trained_r["effective_rank_u"] > 3 and trained_r["effective_rank_z"] > 3
    assert trained_r["pose_r2_u"] > untrained_r["pose_r2_u"] + 0.05, (trained_r, untrained_r)


def test_checkpoint_is_a_hugging_face_style_folder(trained):
    cfg, result = trained
    folder = result.checkpoint
    config = json.loads((folder / "config.json").read_text())
    assert config["model"]["image_size"] == 32 and config["step"] == cfg.steps
    assert config["pretrain"]["steps"] == cfg.steps and config["dataset"]["fingerprint"]
    assert (folder / "normalization.json").is_file() and (result.out / "config.yaml").is_file()
    assert any((result.out / "tensorboard").iterdir())
    model = LSPEModel.load(folder)
    assert model.config.encoder == "lspe" and model.config.horizon == cfg.horizon
    obs = torch.zeros(2, 3, 32, 32, dtype=torch.uint8)
    assert model.future_aware(obs, num_samples=4)["u_samples"].shape == (2, 4, 16)


def test_second_run_on_the_bag_reuses_the_conversion(bag, cache_dir, tmp_path, monkeypatch, trained):
    from lspe_offline.data import sources

    def no_convert(*args, **kwargs):
        raise AssertionError("the bag was converted a second time")

    monkeypatch.setattr(sources, "convert_plans", no_convert)
    cfg = PretrainConfig(data=str(bag), cache_dir=str(cache_dir), out=str(tmp_path / "again"), steps=2,
                         diagnostics=False, **TINY)
    assert pretrain(cfg).steps == 2


def test_resume_is_bit_identical(bag, cache_dir, tmp_path, trained):
    base = PretrainConfig(data=str(bag), cache_dir=str(cache_dir), steps=8, diagnostics=False,
                          save_every=3, **TINY)
    straight = pretrain(dataclasses.replace(base, out=str(tmp_path / "straight")))
    pretrain(dataclasses.replace(base, out=str(tmp_path / "split"), steps=4))
    resumed = pretrain(dataclasses.replace(base, out=str(tmp_path / "split"), resume=True))
    assert resumed.steps == 8 and len(resumed.history) == 8
    a = load_file(str(straight.checkpoint / "model.safetensors"))
    b = load_file(str(resumed.checkpoint / "model.safetensors"))
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    assert [h["loss/total"] for h in straight.history] == [h["loss/total"] for h in resumed.history]


def test_pretrain_and_probe_verbs_on_a_bag(bag, cache_dir, tmp_path, capsys, trained):
    from lspe_offline_cli.main import main

    out = tmp_path / "cli"
    args = ["pretrain", "--data", str(bag), "--cache-dir", str(cache_dir), "--out", str(out),
            "--steps", "2", "--no-diagnostics", "--no-progress", "--device", "cpu",
            "--image-size", "32", "--conv-layers", "2", "--conv-channels", "8", "--batch-size", "8"]
    assert main(args) == 0
    assert (out / "checkpoint" / "model.safetensors").is_file()
    assert main(["probe", "--checkpoint", str(out / "checkpoint"), "--data", str(bag),
                 "--cache-dir", str(cache_dir), "--device", "cpu", "--frames", "300"]) == 0
    assert "pose_r2_u" in capsys.readouterr().out
    assert (out / "diagnostics.json").is_file()
    assert main(["pretrain", "--data", str(tmp_path / "missing.mcap"), "--out", str(out)]) == 2
