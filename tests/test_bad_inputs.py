"""Bad inputs (issues #14 and #23): one table of damaged files and mistakes, each run through the real CLI.

Each row of :data:`CASES` is one damaged input and the command line given it, and says what must
come of it:

- ``error``: exit 2 and one line on stderr, ``lspe-offline VERB: error: ...``, that names the file
  (and the topic or field, where there is one) and matches the row's pattern; no traceback; the
  ``--out`` and everything else in the row's folder as it was before.
- ``warning``: exit 0, a warning matching the pattern, and at ``--out`` what could be saved.

The inputs are made once per session from tiny recordings (three 2 s runs with a 32x32 JPEG camera,
written by :class:`~lspe_offline.bags.writer.BagWriter`), each then damaged one way (:func:`make_inputs`).
``python tests/test_bad_inputs.py`` runs every row and prints a markdown table of what each produced.
"""

from __future__ import annotations

import builtins
import contextlib
import errno
import hashlib
import io
import json
import logging
import os
import re
import shlex
import shutil
import struct
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from lspe_offline.bags.messages import header, yaw_quaternion
from lspe_offline.bags.topics import CAMERA_COMPRESSED, CAMERA_RAW, CMD_VEL, EPISODE, ODOM
from lspe_offline.bags.writer import BagWriter

NS = 1_000_000_000
#: Flags the rows' command lines share (``{convert}``, ``{quick}`` ... in a row): a verb that
#: gets as far as training trains a tiny model for a step or two.
FLAGS = {
    "convert": "--image-size 32 --no-progress",
    "quick": "--no-progress --device cpu",
    "light": "--num-samples 2 --ddim-steps 2",
    "tiny": "--image-size 32 --conv-channels 8 --conv-layers 2 --trunk-dim 16 --latent-dim 8 "
            "--fusion-hidden 32 --dspn-hidden 32 --dspn-layers 1 --inverse-hidden 16 --horizon 2 "
            "--batch-size 8 --augment-pad 2 --num-samples 2 --ddim-steps 2 --steps 2",
}
#: Fractions of the good bag's bytes it is cut at (each one a row).
CUTS = (0.02, 0.1, 0.25, 0.4, 0.55, 0.7, 0.85, 0.97, 0.999)


# --- the rows -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    """One damaged input, the command line given it, and what must come of it."""

    id: str
    damage: str
    """The input, in words (the table's first column)."""
    argv: str
    """The command line after ``lspe-offline``: ``{name}`` is an input of :func:`make_inputs` or a
    :data:`FLAGS` entry; ``{out}`` a path in the row's own empty folder ``{tmp}``."""
    expect: str
    """``error`` (exit 2, one line) or ``warning`` (exit 0, a warning and what could be saved)."""
    says: str
    """A pattern the error line, or one warning, must match."""
    names: tuple[str, ...] = ()
    """What the error line must name besides the pattern (``{name}`` placeholders allowed)."""
    fault: str = ""
    """An environment fault while the command runs: ``disk_full`` (under ``{tmp}``) or ``read_only``
    (``{tmp}/ro``)."""
    out_file: bool = False
    """``{out}`` exists beforehand as a file (which must survive unchanged)."""
    subprocess: bool = False
    """Run ``python -m lspe_offline_cli.main`` in a fresh process instead of in this one."""
    into: str = ""
    """An input copied into the row's folder as ``{tmp}/in`` beforehand, so that the check that the
    folder is as it was covers it (an output inside an input, a run to resume)."""

    @property
    def verb(self) -> str:
        return self.argv.split()[0]


def error(id: str, damage: str, argv: str, says: str, *names: str, **kw) -> Case:
    return Case(id, damage, argv, "error", says, names, **kw)


def warning(id: str, damage: str, argv: str, says: str, **kw) -> Case:
    return Case(id, damage, argv, "warning", says, **kw)


ODOM_TOPIC = "/odom"
CAMERA_TOPIC = "/camera/image_raw/compressed"
CUT = r" is cut short at byte \d+"

CASES: list[Case] = [
    # --- files that are not bags
    error("empty-info", "empty .mcap file", "info {empty}", r"empty file, not an MCAP bag", "{empty}",
          subprocess=True),
    error("empty-convert", "empty .mcap file", "convert {empty} --out {out} {convert}",
          r"empty file, not an MCAP bag", "{empty}"),
    error("text-info", "a text file named .mcap", "info {text}", r"not an MCAP file \(bad magic", "{text}"),
    error("magic-convert", "bag with its first byte changed", "convert {magic} --out {out} {convert}",
          r"not an MCAP file \(bad magic", "{magic}"),
    error("replay-empty", "empty .mcap file", "replay --data {empty} --out {tmp}/r.rrd", r"not an MCAP bag",
          "{empty}"),
    # --- bags cut short (a dead battery, a copy cut short)
    error("cut-4-info", "bag cut inside its magic (4 bytes)", "info {cut_4}", r"not an MCAP file \(bad magic",
          "{cut_4}", subprocess=True),
    error("cut-8-info", "bag cut right after its magic (8 bytes)", "info {cut_8}",
          r"before its first message: nothing to read", "{cut_8}"),
    error("cut-40-convert", "bag cut inside its header record (40 bytes)",
          "convert {cut_40} --out {out} {convert}",
          r"before its first message: nothing to read", "{cut_40}"),
    warning("cut-half-info", "bag cut at half its bytes", "info {cut_0.55}",
            r"truncated or corrupt after byte", subprocess=True),
    *[error(f"cut-{f}", f"bag cut at {f:.1%} of its bytes", f"convert {{cut_{f}}} --out {{out}} {{convert}}",
            r"(missing topic for camera|no episode with at least 2).*" + CUT, f"{{cut_{f}}}")
      for f in CUTS if f < 0.05],  # before the camera's first message
    *[warning(f"cut-{f}", f"bag cut at {f:.1%} of its bytes",
              f"convert {{cut_{f}}} --out {{out}} {{convert}}",
              r"truncated; converted what its complete chunks hold")
      for f in CUTS if f >= 0.05],
    # --- damaged chunks
    warning("crc-info", "bag with a byte flipped in a chunk (bad CRC)", "info {bad_crc}",
            r"chunk at byte \d+ is corrupt \(CRC mismatch\)"),
    warning("crc-convert", "bag with a byte flipped in a chunk (bad CRC)",
            "convert {bad_crc} --out {out} {convert}",
            r"chunk at byte \d+ is corrupt \(CRC mismatch\)"),
    warning("crc-zstd-convert", "bag with a byte flipped in a zstd chunk",
            "convert {bad_zstd} --out {out} {convert}",
            r"chunk at byte \d+ is corrupt"),
    # --- bags with the wrong content
    error("wrong-type", "/odom carries std_msgs/String", "convert {wrong_type} --out {out} {convert}",
          r"carries std_msgs/msg/String, expected", "{wrong_type}", ODOM_TOPIC),
    error("encoding", "/cmd_vel in an unknown message encoding (json)",
          "convert {json_encoding} --out {out} {convert}",
          r"has encoding 'json' with a 'ros2msg' schema, not ROS 2 CDR", "{json_encoding}", "/cmd_vel"),
    error("no-camera", "bag without a camera topic", "convert {no_camera} --out {out} {convert}",
          r"missing topic for camera", "{no_camera}"),
    warning("nan-odom", "NaN odometry positions for 0.3 s", "convert {nan_odom} --out {out} {convert}",
            r"dropped \d+ NaN or infinite samples of /odom"),
    warning("inf-odom", "an infinite odometry velocity", "convert {inf_odom} --out {out} {convert}",
            r"dropped \d+ NaN or infinite samples of /odom"),
    warning("stamps-back", "header stamps stepping back 1.5 s mid-run",
            "convert {stamps_back} --out {out} {convert}",
            r"episode 1: header stamps step back 1.\d+ s on " + CAMERA_TOPIC),
    warning("clock-jump", "a clock jump of 3 hours mid-run", "convert {clock_jump} --out {out} {convert}",
            r"episode 1: no camera image for 3.0 h \(a camera dropout, or a clock jump\)"),
    warning("zero-length", "an episode with no messages between its markers",
            "convert {zero_length} --out {out} {convert}",
            r"1 episode\(s\) with no messages between their markers skipped"),
    error("only-empty", "every episode without messages", "convert {only_empty} --out {out} {convert}",
          r"no episode with at least 2 aligned frames", "{only_empty}"),
    error("one-frame", "episodes of one frame each", "convert {one_frame} --out {out} {convert}",
          r"no episode with at least 2 aligned frames", "{one_frame}"),
    error("one-frame-pretrain", "a dataset of one-frame episodes",
          "pretrain --data {ds_one_frame} --cache-dir {cache} --out {out} --no-diagnostics {tiny} {quick}",
          r"the longest episode has 1 frames", "{ds_one_frame}"),
    warning("size-change", "camera frames 32x32, then 48x36 from the second run",
            "convert {size_change} --out {out} {convert}",
            r"camera frame size changes within the bag \(32x32, 48x36\)"),
    warning("jpeg-some", "three corrupt JPEGs", "convert {jpeg_some} --out {out} {convert}",
            r"3 camera images on " + CAMERA_TOPIC + " would not decode"),
    error("jpeg-all", "every JPEG corrupt", "convert {jpeg_all} --out {out} {convert}",
          r"90 camera images on " + CAMERA_TOPIC + " would not decode", "{jpeg_all}"),
    error("raw-short", "a raw image shorter than height x step", "convert {raw_short} --out {out} {convert}",
          r"sensor_msgs/Image data has \d+ bytes", "{raw_short}", "/camera/image_raw"),
    error("dir-missing-file", "a ros2 bag folder whose metadata.yaml lists a missing file",
          "convert {dir_missing} --out {out} {convert}", r"lists files that are missing", "metadata.yaml"),
    # --- configs
    error("yaml-types", "YAML config with steps: many",
          "pretrain --data {ds} --config {yaml_types} --out {out}",
          r"config field 'steps'", "{yaml_types}"),
    error("yaml-unknown", "YAML config with an unknown key",
          "pretrain --data {ds} --config {yaml_unknown} --out {out}",
          r"unknown field\(s\) stpes", "{yaml_unknown}"),
    error("yaml-list", "YAML config that is a list", "convert {good} --config {yaml_list} --out {out}",
          r"expected a mapping", "{yaml_list}"),
    error("yaml-syntax", "YAML config that does not parse",
          "relabel --data {ds} --config {yaml_syntax} --out {out}",
          r"not valid YAML", "{yaml_syntax}"),
    error("yaml-choice", "YAML config with split: sideways",
          "convert {good} --config {yaml_choice} --out {out}",
          r"config field 'split': must be one of", "{yaml_choice}"),
    # --- checkpoints
    error("ckpt-size", "checkpoint for 48x48 images on a 32x32 dataset",
          "relabel --data {ds} --checkpoint {ckpt48} --cache-dir {cache} --out {out} {quick}",
          r"frames are 32x32, and the checkpoint's encoder takes 48x48", "{ds}"),
    error("ckpt-encoder", "checkpoint whose weights are another encoder's",
          "train-policy --data {ds} --checkpoint {ckpt_other} --cache-dir {cache} --out {out} {quick}",
          r"weights do not match the config", "{ckpt_other}"),
    error("ckpt-policy", "a policy folder given as the encoder checkpoint",
          "relabel --data {ds} --checkpoint {policy} --cache-dir {cache} --out {out} {quick}",
          r"not an LSPE model checkpoint", "{policy}"),
    error("ckpt-cut", "checkpoint with a truncated model.safetensors",
          "train-policy --data {ds} --checkpoint {ckpt_cut} --cache-dir {cache} --out {out} {quick}",
          r"model.safetensors: not a readable safetensors file", "{ckpt_cut}"),
    error("ckpt-json", "checkpoint whose config.json is not JSON",
          "replay --data {ds} --checkpoint {ckpt_json} --cache-dir {cache} --out {tmp}/r.rrd",
          r"not valid JSON", "{ckpt_json}"),
    # --- datasets
    error("ds-no-reward", "dataset without a reward column",
          "train-policy --data {ds_no_reward} --checkpoint {ckpt} --cache-dir {cache} --out {out} {quick}",
          r"no reward feature", "{ds_no_reward}"),
    error("ds-no-image", "dataset without an image feature",
          "pretrain --data {ds_no_image} --cache-dir {cache} --out {out} {tiny} {quick}",
          r"no image or video feature", "{ds_no_image}"),
    error("ds-no-data", "dataset without its data/*.parquet",
          "relabel --data {ds_no_data} --checkpoint {ckpt} --cache-dir {cache} --out {out} {quick}",
          r"no data/\*.parquet files", "{ds_no_data}"),
    # --- policies
    error("policy-no-weights", "policy folder without model.safetensors",
          "evaluate --policy {policy_no_weights} --episodes 1 --out {out} {quick}", r"no model.safetensors",
          "{policy_no_weights}"),
    error("policy-no-encoder", "policy folder without encoder/",
          "export --policy {policy_no_encoder} --out {tmp}/p.pt",
          r"not a checkpoint folder", "{policy_no_encoder}"),
    error("export-neither", "export with neither --policy nor --checkpoint", "export --out {tmp}/p.pt",
          r"give --policy .* or --checkpoint .*, one of them"),
    error("export-checkpoint-json", "export --checkpoint whose config.json is not JSON",
          "export --checkpoint {ckpt_json} --out {tmp}/erf.pt", r"not valid JSON", "{ckpt_json}"),
    error("policy-no-config", "policy folder without config.json",
          "evaluate --policy {policy_no_config} --episodes 1 --out {out} {quick}", r"config.json: not found",
          "{policy_no_config}"),
    error("tracker-scripted", "evaluate --tracker for a scripted policy, which has no tracker",
          "evaluate --policy scripted:oracle --tracker '{\"window\": 240}' --episodes 1 --out {out} {quick}",
          r"tracker: settings of a trained graph policy's tracker; scripted:oracle has none"),
    error("policy-no-encoder-weights", "policy whose encoder/ lacks model.safetensors",
          "replay --data {ds} --policy {policy_no_encoder_weights} --cache-dir {cache} --out {tmp}/r.rrd",
          r"no model.safetensors", "{policy_no_encoder_weights}/encoder"),
    # --- outputs
    error("out-file-convert", "--out is an existing file", "convert {good} --out {out} {convert}",
          r"is a file; convert --out names a folder", "{out}", out_file=True),
    error("out-file-pretrain", "--out is an existing file", "pretrain --data {ds} --out {out} {quick}",
          r"is a file; pretrain --out names a folder", "{out}", out_file=True),
    error("out-folder-export", "--out is an existing folder", "export --policy {policy} --out {tmp}",
          r"is a folder; export --out names a file", "{tmp}"),
    error("read-only-convert", "--out in a read-only folder", "convert {good} --out {tmp}/ro/ds {convert}",
          r"cannot write it \(Permission denied\)", "{tmp}/ro/ds", fault="read_only"),
    error("read-only-relabel", "--out in a read-only folder",
          "relabel --data {ds} --checkpoint {ckpt} --cache-dir {cache} --out {tmp}/ro/rw {light} {quick}",
          r"cannot write it \(Permission denied\)", "{tmp}/ro/rw", fault="read_only"),
    error("disk-full-convert", "disk full while writing the dataset", "convert {good} --out {out} {convert}",
          r"cannot write it \(No space left on device\)", "{out}", fault="disk_full"),
    error("disk-full-relabel", "disk full while writing the rewards",
          "relabel --data {ds} --checkpoint {ckpt} --cache-dir {cache} --out {out} {light} {quick}",
          r"cannot write it \(No space left on device\)", "{out}", fault="disk_full"),
    error("disk-full-pretrain", "disk full while writing the run folder",
          "pretrain --data {ds} --cache-dir {cache} --out {out} --no-diagnostics {tiny} {quick}",
          r"cannot write config.yaml \(No space left on device\)", "{out}", fault="disk_full"),
    # --- numbers that are not numbers (#23): no NaN or infinity in any float field, flag or file
    error("nan-flag", "--beta nan", "relabel --data {ds} --checkpoint {ckpt} --beta nan --out {out}",
          r"--beta must be a finite number, got nan"),
    error("inf-yaml", "YAML config with beta: .inf", "relabel --data {ds} --config {yaml_inf} --out {out}",
          r"beta must be a finite number, got inf", "{yaml_inf}"),
    error("nan-yaml", "YAML config with max_weight: .nan",
          "train-policy --data {ds} --config {yaml_nan} --out {out}",
          r"max_weight must be a finite number, got nan", "{yaml_nan}"),
    error("nan-list", "--goal 1,nan (an item of a list field)", "convert {good} --goal 1,nan --out {out}",
          r"--goal must be a finite number, got nan"),
    # --- outputs named as another format (#23): a verb writes only its own suffixes
    error("suffix-export", "export --out with a suffix export does not write",
          "export --policy {policy} --out {tmp}/policy.txt",
          r"export writes \.pt or \.pt2 or \.onnx files", "{tmp}/policy.txt"),
    error("suffix-replay", "replay --out with a suffix replay does not write",
          "replay --data {ds} --out {tmp}/run.txt", r"replay writes \.rrd files", "{tmp}/run.txt"),
    error("suffix-folder", "a dataset --out named like a bag file", "convert {good} --out {tmp}/ds.mcap {convert}",
          r"names a folder, and a \.mcap name reads as a file", "{tmp}/ds.mcap"),
    # --- outputs inside inputs (#23): refused before anything is written
    error("out-in-bag", "convert --out inside the ros2 bag folder it reads",
          "convert {tmp}/in --out {tmp}/in/bag.mcap {convert}", r"is inside the input", "{tmp}/in",
          into="good_dir"),
    error("out-in-dataset", "pretrain --out inside the dataset it reads",
          "pretrain --data {tmp}/in --out {tmp}/in/run {quick}", r"is inside the input .* \(data\)", "{tmp}/in",
          into="ds"),
    error("out-is-policy", "evaluate --out the policy folder it drives",
          "evaluate --policy {tmp}/in --out {tmp}/in --episodes 1 {quick}", r"is the input .* \(policy\)",
          "{tmp}/in", into="policy"),
    # --- inputs that must belong together (#23)
    warning("rewards-other-ckpt", "rewards relabelled with checkpoint B, train-policy --checkpoint A",
            "train-policy --data {ds} --checkpoint {ckpt} --rewards {rewards_b} --cache-dir {cache} --out {out} "
            "--steps 2 --batch-size 8 --hidden-dim 16 --num-samples 2 --ddim-steps 2 {quick}",
            r"ERF bonus was computed with checkpoint .*ckpt_b, and this policy's features come from"),
    error("resume-other-ckpt", "train-policy --resume on another checkpoint than its policy's features",
          "train-policy --data {ds} --checkpoint {ckpt_b} --cache-dir {cache} --out {tmp}/in --resume "
          "--steps 4 --batch-size 8 --hidden-dim 16 --num-samples 2 --ddim-steps 2 {quick}",
          r"trained on the features of checkpoint .*, not .*ckpt_b's", "{ckpt_b}", into="trained"),
    warning("replay-other-ckpt", "replay --checkpoint B of a policy trained on checkpoint A",
            "replay --data {ds} --checkpoint {ckpt_b} --policy {policy} --cache-dir {cache} --out {out}.rrd "
            "--episodes 0 {light}",
            r"its encoder is not .*ckpt_b: the latent views"),
    error("cache-other-dataset", "a decoded cache that holds another dataset's frames",
          "relabel --data {ds} --checkpoint {ckpt} --cache-dir {cache_other} --out {out} {light} {quick}",
          r"not this dataset's cache", "{cache_other}"),
]


# --- the recordings -----------------------------------------------------------------------------

Row = tuple[int, str, str, dict]


def jpeg(value: int, height: int = 32, width: int = 32) -> bytes:
    bgr = np.zeros((height, width, 3), np.uint8)
    bgr[..., 0], bgr[..., 1], bgr[..., 2] = 30, value, 200
    return cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()


def odometry(t: int, x: float, yaw: float, vx: float, wz: float, y: float = 0.0) -> dict:
    return {"header": header(t, "odom"), "child_frame_id": "base_link",
            "pose": {"pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": yaw_quaternion(yaw)},
                     "covariance": [0.0] * 36},
            "twist": {"twist": {"linear": {"x": vx, "y": 0.0, "z": 0.0},
                                "angular": {"x": 0.0, "y": 0.0, "z": wz}}, "covariance": [0.0] * 36}}


def recording(runs: int = 3, steps: int = 20, gap_s: float = 3.0, markers: bool = True) -> list[Row]:
    """Go2-style runs: episode markers, 10 Hz commands, 50 Hz odometry, a 15 Hz 32x32 JPEG camera.

    Each row is (log time, topic, type, message); every run starts ``gap_s`` after the last ends.
    """
    rows: list[Row] = []
    t0 = NS
    for r in range(runs):
        end = t0 + steps * NS // 10
        if markers:
            rows.append((t0 - 1_000_000, EPISODE, "std_msgs/msg/String",
                         {"data": json.dumps({"event": "start", "episode": r, "goal": [5.0, 5.0]})}))
            rows.append((end + 50_000_000, EPISODE, "std_msgs/msg/String",
                         {"data": json.dumps({"event": "end", "episode": r})}))
        for k in range(steps):
            rows.append((t0 + k * NS // 10 + 1_000_000, CMD_VEL, "geometry_msgs/msg/Twist",
                         {"linear": {"x": 0.4, "y": 0.0, "z": 0.0},
                          "angular": {"x": 0.0, "y": 0.0, "z": 0.2}}))
        for t in range(t0, end + 1, NS // 50):
            s = (t - t0) / NS
            rows.append((t + 2_000_000, ODOM, "nav_msgs/msg/Odometry",
                         odometry(t, 0.4 * s, 0.2 * s, 0.4, 0.2)))
        for i, t in enumerate(range(t0 + 5_000_000, end + 1, NS // 15)):
            rows.append((t + 3_000_000, CAMERA_COMPRESSED, "sensor_msgs/msg/CompressedImage",
                         {"header": header(t, "camera"), "format": "jpeg", "data": jpeg(20 + 7 * i % 230)}))
        t0 = end + int(gap_s * NS)
    return rows


def write(path: Path, rows: list[Row], chunk_size: int = 4096, compression: str = "zstd") -> Path:
    with BagWriter(path, chunk_size=chunk_size, compression=compression) as writer:
        for log_t, topic, msgtype, msg in sorted(rows, key=lambda row: row[0]):
            writer.write(topic, msgtype, msg, log_t)
    return path


def run_of(t_ns: int, runs: int = 3, steps: int = 20, gap_s: float = 3.0) -> tuple[int, float]:
    """(run index, seconds into the run) of a log time of :func:`recording`."""
    period = steps * NS // 10 + int(gap_s * NS)
    run = (t_ns - NS // 2) // period  # a run's start marker, a millisecond early, is the run's
    return run, (t_ns - NS - run * period) / NS


def restamp(msg: dict, shift_ns: int) -> dict:
    stamp = msg["header"]["stamp"]
    t = stamp["sec"] * NS + stamp["nanosec"] + shift_ns
    return {**msg, "header": header(t, msg["header"]["frame_id"])}


def damaged_recordings() -> dict[str, list[Row]]:
    """Each damage of a good recording, as the rows to write."""
    good = recording()
    out: dict[str, list[Row]] = {}
    out["wrong_type"] = [(t, topic, "std_msgs/msg/String", {"data": "odometry"}) if topic == ODOM
                         else (t, topic, mt, m) for t, topic, mt, m in good]
    out["no_camera"] = [row for row in good if row[1] != CAMERA_COMPRESSED]

    def in_run(t: int, run: int, lo: float, hi: float = 1e9) -> bool:
        r, s = run_of(t)
        return r == run and lo <= s < hi

    def edit_odom(rows: list[Row], when, change) -> list[Row]:
        return [(t, topic, mt, change(m) if topic == ODOM and when(t) else m) for t, topic, mt, m in rows]

    def position(m: dict, x: float) -> dict:
        pose = {**m["pose"], "pose": {**m["pose"]["pose"], "position": {"x": x, "y": 0.0, "z": 0.0}}}
        return {**m, "pose": pose}

    def velocity(m: dict, vx: float) -> dict:
        twist = {**m["twist"], "twist": {**m["twist"]["twist"], "linear": {"x": vx, "y": 0.0, "z": 0.0}}}
        return {**m, "twist": twist}

    out["nan_odom"] = edit_odom(good, lambda t: in_run(t, 1, 0.6, 0.9), lambda m: position(m, float("nan")))
    out["inf_odom"] = edit_odom(good, lambda t: in_run(t, 1, 1.0, 1.01), lambda m: velocity(m, float("inf")))
    # The robot's clock steps back 1.5 s one second into the second run (header stamps; log times go on).
    out["stamps_back"] = [(t, topic, mt, restamp(m, -3 * NS // 2) if "header" in m and in_run(t, 1, 1.0)
                           else m) for t, topic, mt, m in good]
    # Every clock jumps 3 h forward one second into the second run (log times and stamps alike).
    jump = 3 * 3600 * NS
    out["clock_jump"] = [(t + jump, topic, mt, restamp(m, jump) if "header" in m else m)
                         if run_of(t)[0] > 1 or in_run(t, 1, 1.0) else (t, topic, mt, m)
                         for t, topic, mt, m in good]
    # An extra pair of markers with nothing between them, after the last run.
    last = max(t for t, *_ in good)
    out["zero_length"] = good + [
        (last + NS, EPISODE, "std_msgs/msg/String", {"data": json.dumps({"event": "start", "episode": 3})}),
        (last + 2 * NS, EPISODE, "std_msgs/msg/String", {"data": json.dumps({"event": "end", "episode": 3})})]
    # Every marker pair empty: the data all lies outside them.
    unmarked = recording(markers=False)
    out["only_empty"] = unmarked + [
        (t, EPISODE, "std_msgs/msg/String", {"data": json.dumps({"event": e, "episode": 0})})
        for t, e in ((last + NS, "start"), (last + 2 * NS, "end"))]
    out["one_frame"] = recording(steps=1)
    out["size_change"] = [(t, topic, mt, {**m, "data": jpeg(90, 36, 48)})
                          if topic == CAMERA_COMPRESSED and run_of(t)[0] >= 1 else (t, topic, mt, m)
                          for t, topic, mt, m in good]
    cams = [i for i, row in enumerate(good) if row[1] == CAMERA_COMPRESSED]
    bad_jpeg = b"\xff\xd8 not a jpeg at all" + bytes(20)
    some = {cams[40], cams[41], cams[42]}
    out["jpeg_some"] = [(t, topic, mt, {**m, "data": bad_jpeg}) if i in some else (t, topic, mt, m)
                        for i, (t, topic, mt, m) in enumerate(good)]
    out["jpeg_all"] = [(t, topic, mt, {**m, "data": bad_jpeg}) if topic == CAMERA_COMPRESSED
                       else (t, topic, mt, m) for t, topic, mt, m in good]
    out["raw_short"] = [(t, CAMERA_RAW, "sensor_msgs/msg/Image",
                         {"header": m["header"], "height": 32, "width": 32, "encoding": "bgr8",
                          "is_bigendian": 0, "step": 96, "data": bytes(1000)})
                        if topic == CAMERA_COMPRESSED else (t, topic, mt, m) for t, topic, mt, m in good]
    return out


def flip_byte_in_chunk(data: bytes, value: float) -> bytes:
    """``data`` with one byte flipped in the float64 ``value`` of an uncompressed chunk (a bad CRC)."""
    at = data.index(struct.pack("<d", value))
    return data[:at + 7] + bytes([data[at + 7] ^ 0x40]) + data[at + 8:]


def flip_byte_in_zstd_chunk(path: Path) -> bytes:
    """The bag with one byte flipped in the middle of its middle chunk's compressed bytes."""
    from mcap.reader import make_reader

    data = path.read_bytes()
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    chunk = chunks[len(chunks) // 2]
    at = chunk.chunk_start_offset + chunk.chunk_length // 2
    return data[:at] + bytes([data[at] ^ 0xFF]) + data[at + 1:]


def reencoded(src: Path, dest: Path, topic: str, encoding: str) -> Path:
    """``src`` rewritten with ``topic``'s channel declaring ``encoding`` (its bytes unchanged)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as fh, open(dest, "wb") as out:
        writer = Writer(out)
        writer.start()
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in make_reader(fh).iter_messages(log_time_order=False):
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, encoding if channel.topic == topic else channel.message_encoding,
                    schemas[schema.id])
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time)
        writer.finish()
    return dest


# --- the inputs ---------------------------------------------------------------------------------


def make_inputs(root: Path) -> dict[str, str]:
    """Every input a row names, made under ``root``: bags, a dataset, checkpoints, policies, YAML."""
    from lspe_offline.data.convert import ConvertConfig, convert
    from lspe_offline.model.lspe import LSPEModel, ModelConfig

    paths: dict[str, Path] = {"cache": root / "cache"}
    bags = root / "bags"
    bags.mkdir(parents=True)
    good = paths["good"] = write(bags / "good.mcap", recording())
    data = good.read_bytes()
    paths["empty"] = bags / "empty.mcap"
    paths["empty"].write_bytes(b"")
    paths["text"] = bags / "notes.mcap"
    paths["text"].write_text("these are not the bags you are looking for\n")
    paths["magic"] = bags / "magic.mcap"
    paths["magic"].write_bytes(b"\x88" + data[1:])
    for n in (4, 8, 40):
        paths[f"cut_{n}"] = bags / f"cut_{n}.mcap"
        paths[f"cut_{n}"].write_bytes(data[:n])
    for frac in CUTS:
        paths[f"cut_{frac}"] = bags / f"cut_{frac}.mcap"
        paths[f"cut_{frac}"].write_bytes(data[: int(len(data) * frac)])
    plain = write(bags / "plain.mcap", recording(), compression="none")
    paths["bad_crc"] = bags / "bad_crc.mcap"
    paths["bad_crc"].write_bytes(flip_byte_in_chunk(plain.read_bytes(), 0.4 * 1.02))
    paths["bad_zstd"] = bags / "bad_zstd.mcap"
    paths["bad_zstd"].write_bytes(flip_byte_in_zstd_chunk(good))
    paths["json_encoding"] = reencoded(good, bags / "json_encoding.mcap", CMD_VEL, "json")
    for name, rows in damaged_recordings().items():
        paths[name] = write(bags / f"{name}.mcap", rows)
    folder = write(bags / "dir_missing", recording())
    (folder / "dir_missing_0.mcap").unlink()
    paths["dir_missing"] = folder
    paths["good_dir"] = write(bags / "good_dir", recording())

    # A dataset, and the dataset damaged.
    quick = ConvertConfig(image_size=32, progress=False)
    ds = paths["ds"] = root / "ds"
    convert(good, ds, quick)
    paths["ds_one_frame"] = root / "ds_one_frame"
    convert(paths["one_frame"], paths["ds_one_frame"], ConvertConfig(image_size=32, progress=False,
                                                                     min_episode_frames=1))
    paths["ds_no_reward"] = without_feature(ds, root / "ds_no_reward", "next.reward")
    paths["ds_no_image"] = without_feature(ds, root / "ds_no_image", "observation.image")
    paths["ds_no_data"] = root / "ds_no_data"
    shutil.copytree(ds, paths["ds_no_data"])
    shutil.rmtree(paths["ds_no_data"] / "data")

    # Checkpoints.
    tiny = {"conv_channels": 8, "conv_layers": 2, "trunk_dim": 16, "latent_dim": 8, "fusion_hidden": 32,
            "dspn_hidden": 32, "dspn_layers": 1, "inverse_hidden": 16, "horizon": 2, "num_samples": 2,
            "ddim_steps": 2}
    ckpt = LSPEModel(ModelConfig(image_size=32, **tiny), seed=0).save(root / "ckpt")
    paths["ckpt"] = ckpt
    paths["ckpt_b"] = LSPEModel(ModelConfig(image_size=32, **tiny), seed=1).save(root / "ckpt_b")
    paths["ckpt48"] = LSPEModel(ModelConfig(image_size=48, **tiny), seed=0).save(root / "ckpt48")
    other = LSPEModel(ModelConfig(image_size=32, **{**tiny, "conv_channels": 4}), seed=0).save(root / "other")
    paths["ckpt_other"] = root / "ckpt_other"
    shutil.copytree(ckpt, paths["ckpt_other"])
    shutil.copy(other / "model.safetensors", paths["ckpt_other"] / "model.safetensors")
    paths["ckpt_cut"] = root / "ckpt_cut"
    shutil.copytree(ckpt, paths["ckpt_cut"])
    weights = (ckpt / "model.safetensors").read_bytes()
    (paths["ckpt_cut"] / "model.safetensors").write_bytes(weights[: len(weights) // 2])
    paths["ckpt_json"] = root / "ckpt_json"
    shutil.copytree(ckpt, paths["ckpt_json"])
    (paths["ckpt_json"] / "config.json").write_text('{"model_type": "lspe", "model": {')

    # A policy (trained for two updates), and the policy missing a file.
    from lspe_offline_cli.main import main

    trained = root / "trained"
    with contextlib.redirect_stdout(io.StringIO()):
        code = main(shlex.split(f"-q train-policy --data {ds} --checkpoint {ckpt} "
                                f"--cache-dir {paths['cache']} --out {trained} --steps 2 --batch-size 8 "
                                f"--hidden-dim 16 --num-samples 2 "
                                f"--ddim-steps 2 --feature-cache-dir {root / 'features'} {FLAGS['quick']}"))
    assert code == 0
    paths["trained"] = trained
    policy = paths["policy"] = trained / "policy"
    paths["rewards_b"] = root / "rewards_b"  # relabelled with another checkpoint than the policy's
    with contextlib.redirect_stdout(io.StringIO()):
        code = main(shlex.split(f"-q relabel --data {ds} --checkpoint {paths['ckpt_b']} "
                                f"--cache-dir {paths['cache']} --out {paths['rewards_b']} {FLAGS['light']} "
                                f"{FLAGS['quick']}"))
    assert code == 0
    # The decoded cache, copied, as if another dataset of the same name had been decoded into it.
    paths["cache_other"] = root / "cache_other"
    shutil.copytree(paths["cache"] / "decoded", paths["cache_other"] / "decoded")
    for meta_file in (paths["cache_other"] / "decoded").glob("*/meta.json"):
        meta = json.loads(meta_file.read_text())
        meta_file.write_text(json.dumps({**meta, "frames": meta["frames"] + 7}))
    for name, missing in (("policy_no_weights", "model.safetensors"), ("policy_no_encoder", "encoder"),
                          ("policy_no_config", "config.json"),
                          ("policy_no_encoder_weights", "encoder/model.safetensors")):
        paths[name] = root / name
        shutil.copytree(policy, paths[name])
        gone = paths[name] / missing
        shutil.rmtree(gone) if gone.is_dir() else gone.unlink()

    # Configs.
    yaml_files = {"yaml_types": "steps: many\n", "yaml_unknown": "stpes: 10\n", "yaml_list": "- fps: 10\n",
                  "yaml_syntax": "steps: [1, 2\n", "yaml_choice": "split: sideways\n",
                  "yaml_inf": "beta: .inf\n", "yaml_nan": "max_weight: .nan\n"}
    for name, text in yaml_files.items():
        paths[name] = root / f"{name}.yaml"
        paths[name].write_text(text)
    return {k: str(v) for k, v in paths.items()}


def without_feature(ds: Path, dest: Path, feature: str) -> Path:
    """A copy of dataset ``ds`` without ``feature``: gone from meta/info.json and from the parquet."""
    import pyarrow.parquet as pq

    shutil.copytree(ds, dest)
    info_path = dest / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["features"].pop(feature)
    info_path.write_text(json.dumps(info, indent=2))
    for f in (dest / "data").rglob("*.parquet"):
        table = pq.read_table(f)
        if feature in table.column_names:
            pq.write_table(table.drop([feature]), f)
    if (dest / "videos" / feature).exists():
        shutil.rmtree(dest / "videos" / feature)
    return dest


# --- running a row ------------------------------------------------------------------------------


def tree(folder: Path) -> dict[str, str]:
    """Every path under ``folder`` with its content's hash (folders as ``dir``)."""
    return {str(p.relative_to(folder)): "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*"))}


def refuse_writes(monkeypatch: pytest.MonkeyPatch, under: Path, code: int) -> None:
    """Make every Python-level write under ``under`` fail with ``code`` (ENOSPC, EACCES): a full disk,
    or a read-only folder (which root, running these tests, would write to anyway)."""
    under = os.path.abspath(under)

    def check(path, writing: bool) -> None:
        if writing and isinstance(path, (str, os.PathLike)) and os.path.abspath(path).startswith(under):
            raise OSError(code, os.strerror(code), os.fspath(path))

    real_open, real_os_open, real_mkdir = builtins.open, os.open, os.mkdir

    def fake_open(file, mode="r", *args, **kwargs):
        check(file, any(c in mode for c in "wax+"))
        return real_open(file, mode, *args, **kwargs)

    def fake_os_open(path, flags, *args, **kwargs):
        check(path, bool(flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT)))
        return real_os_open(path, flags, *args, **kwargs)

    def fake_mkdir(path, *args, **kwargs):
        check(path, True)
        return real_mkdir(path, *args, **kwargs)

    for module, name, fake in ((builtins, "open", fake_open), (io, "open", fake_open),
                               (os, "open", fake_os_open), (os, "mkdir", fake_mkdir)):
        monkeypatch.setattr(module, name, fake)


@dataclass
class Outcome:
    """What a command line produced: exit code, stdout, stderr and the log records."""

    code: int
    stdout: str
    stderr: str
    log: str = ""

    @property
    def text(self) -> str:
        return f"{self.stdout}\n{self.stderr}\n{self.log}"

    def line(self, case: Case) -> str:
        """The last stderr line (an error, or any failure), else the first line matching the row's
        pattern (a warning row's warning)."""
        if case.expect == "error" or self.code != 0:
            lines = self.stderr.strip().splitlines()
            return lines[-1] if lines else ""
        return next((ln for ln in self.text.splitlines() if re.search(case.says, ln)), "")


class _Records(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(f"{record.levelname} {record.name}: {record.getMessage()}")


def fill(text: str, values: dict[str, str]) -> str:
    return re.sub(r"\{([\w.]+)\}", lambda m: values[m.group(1)], text)


def prepare(case: Case, tmp: Path, inputs: dict[str, str]) -> dict[str, str]:
    """The row's placeholders, and what its folder ``tmp`` holds before the command runs."""
    values = {**FLAGS, **inputs, "tmp": str(tmp), "out": str(tmp / "out")}
    if case.out_file:
        (tmp / "out").write_text("a file the user keeps\n")
    if case.into:
        shutil.copytree(inputs[case.into], tmp / "in")
    if case.fault == "read_only":
        (tmp / "ro").mkdir()
        (tmp / "ro").chmod(0o555)
    return values


def run_case(case: Case, values: dict[str, str]) -> Outcome:
    """Run the row's command line: in this process (faults injected), or in a fresh one."""
    argv = shlex.split(fill(case.argv, values))
    if case.subprocess:
        proc = subprocess.run([sys.executable, "-m", "lspe_offline_cli.main", *argv], capture_output=True,
                              text=True, env={**os.environ, "HF_HUB_OFFLINE": "1"}, timeout=300, check=False)
        return Outcome(proc.returncode, proc.stdout, proc.stderr)
    from lspe_offline_cli.main import main

    tmp = Path(values["tmp"])
    out, err, records = io.StringIO(), io.StringIO(), _Records()
    root = logging.getLogger()
    root.addHandler(records)
    with pytest.MonkeyPatch.context() as monkeypatch:
        if case.fault == "disk_full":
            refuse_writes(monkeypatch, tmp, errno.ENOSPC)
        elif case.fault == "read_only":
            refuse_writes(monkeypatch, tmp / "ro", errno.EACCES)
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                code = main(argv)
        finally:
            root.removeHandler(records)
    return Outcome(code, out.getvalue(), err.getvalue(), "\n".join(records.lines))


# --- the test -----------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def inputs(tmp_path_factory) -> dict[str, str]:
    return make_inputs(tmp_path_factory.mktemp("bad_inputs"))


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, inputs: dict[str, str], tmp_path: Path) -> None:
    values = prepare(case, tmp_path, inputs)
    before = tree(tmp_path)
    got = run_case(case, values)
    assert "Traceback" not in got.text, got.text
    line = got.line(case)
    if case.expect == "error":
        assert got.code == 2, got.text
        assert got.stderr.strip() == line, f"more than one line on stderr:\n{got.stderr}"
        assert line.startswith(f"lspe-offline {case.verb}: error: "), line
        assert re.search(case.says, line), line
        for name in case.names:
            assert fill(name, values) in line, f"{line!r} does not name {fill(name, values)}"
        assert tree(tmp_path) == before, "the row's folder changed: partial output left behind"
    else:
        assert got.code == 0, got.text
        assert line, f"no warning matching {case.says!r} in:\n{got.text}"
        if case.verb == "convert":  # what could be saved was saved
            report = json.loads((Path(values["out"]) / "meta" / "lspe_conversion.json").read_text())
            assert report["frames"] > 0 and any(re.search(case.says, w) for w in report["warnings"])
        assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")], "temporaries left"


def test_the_table_has_enough_rows() -> None:
    assert len(CASES) >= 40 and len({c.id for c in CASES}) == len(CASES)


# --- the table of what each row produced --------------------------------------------------------


def markdown_table(root: Path) -> str:
    """Run every row (outside pytest) and return a markdown table of what each produced."""
    inputs = make_inputs(root / "inputs")
    lines = ["| input | command | exit | what it said |", "|---|---|---|---|"]
    for case in CASES:
        tmp = root / "rows" / case.id
        tmp.mkdir(parents=True)
        try:
            got = run_case(case, prepare(case, tmp, inputs))
        except Exception as exc:  # noqa: BLE001 - a row that fails is a row of the table
            got = Outcome(-1, "", f"TRACEBACK {type(exc).__name__}: {exc}")

        def short(text: str, tmp: Path = tmp) -> str:
            text = text.replace(f"{tmp}/", "").replace(f"{root}/inputs/", "").replace(f"{root}/", "")
            return text.replace("|", "\\|")

        shown = {**inputs, **dict.fromkeys(FLAGS, ""), "cache": "", "tmp": str(tmp), "out": str(tmp / "out")}
        command = " ".join(fill(case.argv.replace("--cache-dir {cache}", ""), shown).split())
        said = short(got.line(case))
        lines.append(f"| {case.damage} | `lspe-offline {short(command)}` | {got.code} | {said} |")
    return "\n".join(lines)


if __name__ == "__main__":
    import tempfile

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    logging.getLogger().addHandler(logging.NullHandler())  # so that main's basicConfig prints nothing
    with tempfile.TemporaryDirectory() as scratch:
        print(markdown_table(Path(scratch)))
