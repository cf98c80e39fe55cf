"""Config resolution, atomic outputs, bag reading errors and the CLI's error contract."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Literal

import numpy as np
import pytest
import yaml

from lspe_offline.bags.messages import header, quaternion_yaw, yaw_quaternion
from lspe_offline.bags.reader import BagReader
from lspe_offline.bags.topics import TopicMap
from lspe_offline.bags.writer import BagWriter
from lspe_offline.checkpoint import atomic_path, load_pretrained, save_pretrained
from lspe_offline.config import (
    ConfigError,
    RunConfig,
    add_config_arguments,
    config_from_args,
    field_docs,
    from_dict,
    save_config,
)
from lspe_offline.errors import LspeError
from lspe_offline_cli.main import main


@dataclasses.dataclass
class DemoConfig:
    steps: int = 10
    """How many steps."""
    lr: float = 1e-3
    """Learning rate."""
    device: Literal["cpu", "cuda", "auto"] = "cpu"
    """Where to run."""
    out: Path = Path("runs/x")
    """Output folder."""
    sizes: tuple[int, ...] = (1, 2)
    """Layer sizes."""
    flag: bool = False
    """A switch."""


@dataclasses.dataclass
class DemoStageConfig(RunConfig):
    steps: int = 10
    """How many steps."""
    threads: int = 1


def parse(argv: list[str]) -> DemoConfig:
    p = argparse.ArgumentParser()
    add_config_arguments(p, DemoConfig)
    return config_from_args(DemoConfig, p.parse_args(argv))


def test_config_precedence_default_yaml_flag(tmp_path: Path) -> None:
    assert parse([]).steps == 10
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text("steps: 20\nlr: 0.5\nsizes: [3, 4]\n")
    cfg = parse(["--config", str(cfg_file), "--steps", "30", "--flag"])
    assert (cfg.steps, cfg.lr, cfg.sizes, cfg.flag) == (30, 0.5, (3, 4), True)
    assert isinstance(cfg.out, Path)


def test_config_rejects_unknown_and_bad_values(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown field"):
        from_dict(DemoConfig, {"stepz": 1})
    with pytest.raises(ConfigError, match="steps"):
        from_dict(DemoConfig, {"steps": "many"})
    with pytest.raises(ConfigError, match="device"):
        from_dict(DemoConfig, {"device": "tpu"})


def test_field_docs_and_saved_config(tmp_path: Path) -> None:
    assert field_docs(DemoConfig)["lr"] == "Learning rate."
    path = save_config(DemoConfig(steps=7), tmp_path)
    assert "steps: 7" in path.read_text()


def test_a_stage_config_inherits_the_run_fields_and_lists_them_last(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    add_config_arguments(parser, DemoStageConfig)
    text = parser.format_help().split("options:")[1]
    assert text.index("--steps") < text.index("how it runs") < text.index("--device") < text.index("--threads")
    assert "CPU threads for torch" in text and "(default: 1)" in text  # the base's docstring, its own default
    saved = yaml.safe_load(save_config(DemoStageConfig(), tmp_path).read_text())
    assert list(saved) == ["steps", "device", "threads", "progress"] and saved["threads"] == 1
    assert DemoStageConfig(device="cpu").run_fields() == {"device": "cpu", "threads": 1, "progress": True}


def test_atomic_path_leaves_nothing_on_failure(tmp_path: Path) -> None:
    final = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with atomic_path(final) as tmp:
            tmp.mkdir()
            (tmp / "half").write_text("x")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_save_and_load_pretrained_round_trip(tmp_path: Path) -> None:
    import torch

    w = {"a": torch.arange(6.0).reshape(2, 3)}
    save_pretrained(tmp_path / "ckpt", {"dz": 3}, w, extra_json={"stats.json": {"m": 1}})
    cfg, tensors = load_pretrained(tmp_path / "ckpt")
    assert cfg == {"dz": 3} and torch.equal(tensors["a"], w["a"])


def _write_small_bag(path: Path, n: int = 50) -> None:
    with BagWriter(path, chunk_size=4096) as w:
        for i in range(n):
            t = 1_000_000_000 + i * 20_000_000
            w.write("/odom", "nav_msgs/msg/Odometry", {
                "header": header(t, "odom"), "child_frame_id": "base_link",
                "pose": {"pose": {"position": {"x": 0.1 * i, "y": 0.0, "z": 0.0},
                                  "orientation": yaw_quaternion(0.25)}, "covariance": [0.0] * 36},
                "twist": {"twist": {"linear": {"x": 1.0, "y": 0.0, "z": 0.0},
                                    "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                          "covariance": [0.0] * 36}}, t)


def test_bag_round_trip_file_and_directory(tmp_path: Path) -> None:
    for target in (tmp_path / "a.mcap", tmp_path / "bagdir"):
        _write_small_bag(target)
        msgs = list(BagReader(target).messages())
        assert len(msgs) == 50
        xs = np.array([m.decoded.pose.pose.position.x for m in msgs])
        np.testing.assert_allclose(xs, 0.1 * np.arange(50))
        assert abs(quaternion_yaw(msgs[0].decoded.pose.pose.orientation) - 0.25) < 1e-9
    assert (tmp_path / "bagdir" / "metadata.yaml").is_file()


def test_truncated_bag_keeps_complete_chunks(tmp_path: Path) -> None:
    bag = tmp_path / "t.mcap"
    _write_small_bag(bag, n=400)
    data = bag.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    reader = BagReader(cut)
    n = sum(1 for _ in reader.messages())
    assert 100 < n < 400  # everything in the complete chunks of the first half, not the rest
    assert reader.report.truncated == [cut]


def test_not_an_mcap_and_empty_file_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "text.mcap").write_text("hello")
    with pytest.raises(LspeError, match="empty file"):
        BagReader(tmp_path / "empty.mcap")
    assert main(["info", str(tmp_path / "text.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "text.mcap" in err[0] and "not an MCAP" in err[0]


def test_topic_map_missing_topic_lists_what_the_bag_has(tmp_path: Path) -> None:
    tm = TopicMap.load()
    with pytest.raises(LspeError, match=r"camera.*the bag has /odom \[nav_msgs/msg/Odometry\]"):
        tm.resolve({"/odom": "nav_msgs/msg/Odometry"}, "x.mcap")


def test_info_prints_topics(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    _write_small_bag(tmp_path / "a.mcap")
    assert main(["info", str(tmp_path / "a.mcap")]) == 0
    out = capsys.readouterr().out
    assert "/odom" in out and "nav_msgs/msg/Odometry" in out and "50.00" in out
