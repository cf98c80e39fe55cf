"""The command line as a user meets it: outputs never lost, numbers checked, fast help, clear endings.

Issue #16, "From a bag to a robot, the way a user expects": an existing
``--out`` is refused unless ``--overwrite`` (and even then only this tool's
own output is deleted), every numeric field is range-checked with a one-line
error naming the flag, required inputs are required, ``--help`` imports no
torch, help text is plain text, and each verb ends by saying where its output
went.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import typing
from pathlib import Path

import pytest
import yaml
from lspe_offline_cli.main import main

from lspe_offline.config import (
    BOUNDS,
    ConfigError,
    _base_type,
    _resolved_types,
    field_bound,
    format_default,
    from_dict,
    plain_text,
)
from lspe_offline.errors import LspeError
from lspe_offline.outputs import OutputSpec, prepare_output

FOREIGN = "thesis.txt"


def foreign_folder(path: Path) -> Path:
    """A folder this tool did not write, holding something its owner wants kept."""
    path.mkdir(parents=True, exist_ok=True)
    (path / FOREIGN).write_text("four years of work\n")
    return path


def error_of(capsys, argv: list[str]) -> str:
    """The one-line error of a command that must fail with exit code 2."""
    capsys.readouterr()
    assert main(argv) == 2, argv
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


# --- 1. overwrite safety: the rule -------------------------------------------------------------


@dataclasses.dataclass
class _StageConfig:
    out: str = ""
    steps: int = 1


STAGE = OutputSpec("stage", marker="config.yaml", config=_StageConfig, known=("config.yaml", "weights"))


def test_an_existing_output_is_refused_and_named(tmp_path: Path) -> None:
    assert prepare_output(tmp_path / "new", STAGE) == tmp_path / "new"
    (tmp_path / "empty").mkdir()
    prepare_output(tmp_path / "empty", STAGE)
    ours = tmp_path / "ours"
    ours.mkdir()
    (ours / "config.yaml").write_text("out: x\nsteps: 3\n")
    with pytest.raises(LspeError, match=rf"{ours}: already exists .*--overwrite.*--resume"):
        prepare_output(ours, STAGE, resume_flag=True)
    assert prepare_output(ours, STAGE, resume=True) == ours and (ours / "config.yaml").is_file()
    with pytest.raises(LspeError, match="exclude each other"):
        prepare_output(ours, STAGE, resume=True, overwrite=True)


def test_overwrite_deletes_only_what_the_verb_wrote(tmp_path: Path) -> None:
    folder = foreign_folder(tmp_path / "mine")
    with pytest.raises(LspeError, match="not written by lspe-offline stage .*refusing to delete"):
        prepare_output(folder, STAGE, overwrite=True)
    # Another verb's (or a user's) config.yaml is no marker: its keys are not this config's fields.
    (folder / "config.yaml").write_text("learner: graph\n")
    with pytest.raises(LspeError, match="not written by"):
        prepare_output(folder, STAGE, overwrite=True)
    (folder / "config.yaml").write_text("steps: 3\n")
    with pytest.raises(LspeError, match=f"holds {FOREIGN}, which lspe-offline stage did not write"):
        prepare_output(folder, STAGE, overwrite=True)
    assert (folder / FOREIGN).read_text() == "four years of work\n"
    (folder / FOREIGN).unlink()
    (folder / "weights").mkdir()
    (folder / ".weights.tmp-1234abcd").mkdir()  # an interrupted atomic write's leftover
    prepare_output(folder, STAGE, overwrite=True)
    assert list(folder.iterdir()) == []
    # A verb that swaps its output into place whole keeps the old one until the new is done.
    (folder / "config.yaml").write_text("steps: 3\n")
    prepare_output(folder, dataclasses.replace(STAGE, atomic=True), overwrite=True)
    assert (folder / "config.yaml").is_file()


def test_resumable_verbs_continue_only_in_their_own_folder(tmp_path: Path) -> None:
    from lspe_offline_cli import benchmark, run

    for spec in (run.output_spec(), benchmark.output_spec()):
        folder = tmp_path / spec.verb
        (folder / "easy").mkdir(parents=True)
        cfg = spec.config()
        (folder / "config.yaml").write_text(yaml.safe_dump(
            {f.name: str(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}))
        assert prepare_output(folder, spec) == folder  # a resume: nothing touched
        assert (folder / "easy").is_dir()
        stranger = foreign_folder(tmp_path / f"{spec.verb}-stranger")
        for overwrite in (False, True):
            with pytest.raises(LspeError, match="not written by"):
                prepare_output(stranger, spec, overwrite=overwrite)
        assert (stranger / FOREIGN).is_file()


def test_file_outputs_replace_only_their_own_format(tmp_path: Path) -> None:
    spec = OutputSpec("simulate", magic=b"\x89MCAP")
    bag = tmp_path / "runs.mcap"
    bag.write_bytes(b"\x89MCAP0\r\n...")
    with pytest.raises(LspeError, match=rf"{bag}: already exists; pass --overwrite"):
        prepare_output(bag, spec)
    assert prepare_output(bag, spec, overwrite=True) == bag
    notes = tmp_path / "notes.mcap"
    notes.write_text("not a bag")
    with pytest.raises(LspeError, match="refusing to replace it"):
        prepare_output(notes, spec, overwrite=True)
    with pytest.raises(LspeError, match="is a folder"):
        prepare_output(tmp_path, spec, overwrite=True)


# --- 1. overwrite safety: every writing verb ---------------------------------------------------

#: Each writing verb with just enough arguments to get to its output check.
WRITING_VERBS = {
    "convert": ["convert", "{bag}"],
    "pretrain": ["pretrain", "--data", "{bag}"],
    "relabel": ["relabel", "--data", "{bag}"],
    "train-policy": ["train-policy", "--data", "{bag}"],
    "evaluate": ["evaluate", "--policy", "scripted:still"],
    "run": ["run"],
    "benchmark": ["benchmark"],
    "simulate-dir": ["simulate"],
    "explore": ["explore", "--driver", "random", "--layout-seed", "5"],
}
FILE_VERBS = {
    "simulate": (["simulate"], "runs.mcap"),
    "replay": (["replay", "--data", "{bag}"], "run.rrd"),
    "export": (["export", "--policy", "{tmp}"], "policy.pt"),
}


@pytest.mark.parametrize("verb", sorted(WRITING_VERBS))
def test_every_writing_verb_keeps_a_folder_it_did_not_write(verb, tmp_path, capsys) -> None:
    out = foreign_folder(tmp_path / "out")
    argv = [a.format(bag=tmp_path / "no.mcap") for a in WRITING_VERBS[verb]] + ["--out", str(out)]
    err = error_of(capsys, argv)
    assert str(out) in err and ("--overwrite" in err or "not written by" in err), err
    err = error_of(capsys, argv + ["--overwrite"])
    assert str(out) in err and "not written by" in err, err
    assert (out / FOREIGN).read_text() == "four years of work\n"


@pytest.mark.parametrize("verb", sorted(FILE_VERBS))
def test_every_file_writing_verb_keeps_a_file_it_did_not_write(verb, tmp_path, capsys) -> None:
    args, name = FILE_VERBS[verb]
    out = tmp_path / name
    out.write_text("four years of work\n")
    # The input beside the output, not above it: an output inside its input is refused first.
    argv = [a.format(bag=tmp_path / "in", tmp=tmp_path / "in") for a in args] + ["--out", str(out)]
    err = error_of(capsys, argv)
    assert f"{out}: already exists; pass --overwrite" in err, err
    err = error_of(capsys, argv + ["--overwrite"])
    assert "refusing to replace it" in err, err
    assert out.read_text() == "four years of work\n"


def test_convert_replaces_its_own_dataset_and_refuses_twice_without_overwrite(sim_bag, tmp_path, capsys,
                                                                              caplog) -> None:
    out = tmp_path / "ds"
    argv = ["convert", str(sim_bag.path), "--out", str(out), "--no-progress", "--image-size", "32"]
    with caplog.at_level("INFO"):
        assert main(argv) == 0
    printed = capsys.readouterr().out + "\n".join(r.getMessage() for r in caplog.records)
    assert printed.count("worst alignment error") == 1, printed  # the summary once, not log + print
    assert "--overwrite" in error_of(capsys, argv)
    (out / "meta" / "stale.json").write_text("{}")  # inside LeRobot's meta/: replaced with the rest
    assert main(argv + ["--overwrite"]) == 0
    assert (out / "meta" / "lspe_conversion.json").is_file() and not (out / "meta" / "stale.json").exists()


# --- 2. numeric validation ------------------------------------------------------------------


@pytest.mark.parametrize("argv, message", [
    (["pretrain", "--data", "x", "--steps", "-5"], "--steps must be >= 1, got -5"),
    (["train-policy", "--data", "x", "--steps", "-5"], "--steps must be >= 1, got -5"),
    (["train-policy", "--data", "x", "--batch-size", "0"], "--batch-size must be >= 1, got 0"),
    (["pretrain", "--data", "x", "--lr", "0"], "--lr must be > 0, got 0.0"),
    (["relabel", "--data", "x", "--num-samples", "1"], "--num-samples must be >= 2, got 1"),
    (["convert", "x", "--out", "y", "--fps", "0"], "--fps must be >= 1, got 0"),
    (["convert", "x", "--out", "y", "--image-size", "16"], "--image-size must be >= 32, got 16"),
    (["evaluate", "--policy", "scripted:still", "--episodes", "0"], "--episodes must be >= 1, got 0"),
    (["benchmark", "--workers", "0"], "--workers must be >= 1, got 0"),
    (["benchmark", "--seeds", "0,-1"], "--seeds must be >= 0, got -1"),
    (["run", "--hindsight", "1.5"], "--hindsight must be in [0, 1], got 1.5"),
    (["simulate", "--jpeg-quality", "101"], "--jpeg-quality must be in [1, 100], got 101"),
    (["pretrain", "--data", "x", "--threads", "-1"], "--threads must be >= 0, got -1"),
])
def test_numbers_out_of_range_are_one_line_errors_naming_the_flag(argv, message, capsys) -> None:
    assert error_of(capsys, argv).endswith(f"error: {message}")


def test_a_yaml_field_out_of_range_names_the_file_and_field(tmp_path, capsys) -> None:
    path = tmp_path / "pre.yaml"
    path.write_text("data: x\nsteps: -5\n")
    assert error_of(capsys, ["pretrain", "--config", str(path)]).endswith(
        f"{path}: steps must be >= 1, got -5")


def test_a_negative_beta_stays_allowed() -> None:
    """A negative β turns the bonus into a penalty: a benchmark row uses it on purpose."""
    from lspe_offline.pipeline import PipelineConfig
    from lspe_offline.rewards.relabel import RelabelConfig

    assert from_dict(RelabelConfig, {"beta": -0.01}).beta == -0.01
    assert from_dict(PipelineConfig, {"beta": -0.5}).beta == -0.5
    with pytest.raises(ConfigError, match="steps must be >= 1"):
        from_dict(RelabelConfig, {"steps": 0})


#: Numeric fields that may take any value.
FREE = {"beta", "goal"}


def test_every_numeric_field_of_every_verb_has_a_bound() -> None:
    """A numeric field added to a verb's config without a bound (or a place in FREE) fails here."""
    missing = []
    for cls in _verb_configs():
        for f in dataclasses.fields(cls):
            inner, _ = _base_type(_resolved_types(cls)[f.name])
            item = typing.get_args(inner)[0] if typing.get_origin(inner) in (list, tuple) else inner
            if item in (int, float) and f.name not in FREE and field_bound(cls, f.name) is None:
                missing.append(f"{cls.__name__}.{f.name}")
    assert not missing, f"no entry in config.BOUNDS for {missing}"
    assert "beta" not in BOUNDS


def _verb_configs() -> list[type]:
    from lspe_offline.bags.info import InfoConfig
    from lspe_offline.benchmark import BenchmarkConfig
    from lspe_offline.data.convert import ConvertConfig
    from lspe_offline.evaluation.rollout import EvaluateConfig
    from lspe_offline.explore.session import ExploreConfig
    from lspe_offline.model.diagnostics import ProbeConfig
    from lspe_offline.model.pretrain import PretrainConfig
    from lspe_offline.pipeline import PipelineConfig
    from lspe_offline.policy.export import ExportConfig
    from lspe_offline.policy.train import PolicyTrainConfig
    from lspe_offline.replay.replay import ReplayConfig
    from lspe_offline.rewards.relabel import RelabelConfig
    from lspe_offline.sim.recorder import SimConfig

    return [ConvertConfig, BenchmarkConfig, EvaluateConfig, ProbeConfig, PretrainConfig, PipelineConfig,
            PolicyTrainConfig, ReplayConfig, RelabelConfig, SimConfig, ExportConfig, InfoConfig, ExploreConfig]


# --- 3, 4. required inputs --------------------------------------------------------------------


def test_evaluate_needs_a_policy(capsys) -> None:
    err = error_of(capsys, ["evaluate", "--episodes", "1"])
    assert "--policy is required" in err and "scripted:oracle" in err
    # The verb is found after top-level options too (only its parser is built in full).
    assert "--policy is required" in error_of(capsys, ["-vq", "evaluate"])


@pytest.mark.parametrize("verb", ["relabel", "train-policy", "pretrain"])
def test_training_data_is_required(verb, capsys) -> None:
    assert "--data is required" in error_of(capsys, [verb])


def test_a_required_field_may_come_from_yaml(tmp_path, capsys) -> None:
    path = tmp_path / "eval.yaml"
    path.write_text("episodes: 0\npolicy: scripted:still\n")
    # Past the required check: the next error is the episodes bound, from the same file.
    assert error_of(capsys, ["evaluate", "--config", str(path)]).endswith(
        f"{path}: episodes must be >= 1, got 0")


def test_export_and_info_take_a_config_file_as_every_verb_does(tmp_path, capsys, train_tiny) -> None:
    info_yaml = tmp_path / "info.yaml"
    info_yaml.write_text("gap: -1\n")
    assert error_of(capsys, ["info", "--config", str(info_yaml), str(tmp_path)]).endswith(
        f"{info_yaml}: gap must be > 0, got -1.0")
    export_yaml = tmp_path / "export.yaml"
    out = tmp_path / "p.pt"
    export_yaml.write_text(f"policy: {train_tiny(tmp_path / 'train').cfg.out / 'policy'}\nout: {out}\n")
    assert main(["export", "--config", str(export_yaml)]) == 0
    # The resolved config goes beside the file, as simulate's beside a .mcap.
    assert yaml.safe_load((tmp_path / "p.pt.config.yaml").read_text()) == {
        "policy": str(tmp_path / "train" / "run" / "policy"), "checkpoint": None, "out": str(out), "camera": "",
        "camera_fit": "crop", "num_samples": 8, "ddim_steps": 10, "feature_seed": 0, "tracker": {}}


# --- 5. fast --help: no torch ----------------------------------------------------------------


def _imports_after(argv: list[str]) -> dict:
    code = ("import json, sys\nfrom lspe_offline_cli.main import main\n"
            "try:\n    rc = main(sys.argv[1:])\nexcept SystemExit as exc:\n    rc = exc.code\n"
            "print(json.dumps({'rc': rc, 'torch': 'torch' in sys.modules, "
            "'lerobot': 'lerobot' in sys.modules}))")
    res = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=120,
                         check=False)
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_help_and_a_bags_info_import_no_torch(sim_bag, tmp_path) -> None:
    assert _imports_after(["--help"]) == {"rc": 0, "torch": False, "lerobot": False}
    assert _imports_after(["info", str(sim_bag.path)]) == {"rc": 0, "torch": False, "lerobot": False}
    # convert's checks (config, inputs, output) run before LeRobot and torch are imported.
    out = foreign_folder(tmp_path / "out")
    assert _imports_after(["convert", str(sim_bag.path), "--out", str(out)]) == {
        "rc": 2, "torch": False, "lerobot": False}


# --- 6. help text ----------------------------------------------------------------------------


def test_plain_text_and_comma_defaults() -> None:
    assert plain_text("see :mod:`lspe_offline.policy.planner` and :class:`~a.b.Policy`") == \
        "see lspe_offline.policy.planner and Policy"
    assert plain_text("``<pretrain out>/checkpoint``; :data:`GRAPH_HORIZON`") == \
        "<pretrain out>/checkpoint; GRAPH_HORIZON"
    assert format_default([0, 1, 2]) == "0,1,2" and format_default(("a", "b")) == "a,b"
    assert format_default([]) == "none" and format_default(None) == "none"


@pytest.mark.parametrize("verb", ["train-policy", "benchmark", "relabel", "pretrain", "run"])
def test_help_is_plain_text_with_comma_lists(verb, capsys) -> None:
    with pytest.raises(SystemExit):
        main([verb, "--help"])
    text = capsys.readouterr().out
    for markup in ("``", ":mod:", ":class:", ":func:", ":data:", "default: ["):
        assert markup not in text, (verb, markup)
    if verb == "benchmark":
        assert "(default: 0,1,2)" in " ".join(text.split())
    if verb == "pretrain":
        flat = " ".join(text.split())
        assert "--threads" in flat and "11 min" in flat and "(required)" in flat


def test_threads_are_applied(sim_bag, tmp_path) -> None:
    import torch

    from lspe_offline.model.pretrain import PretrainConfig, pretrain

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        pretrain(PretrainConfig(data=str(sim_bag.path), cache_dir=str(tmp_path / "cache"),
                                out=str(tmp_path / "pre"), steps=1, threads=1, image_size=32,
                                conv_layers=2, conv_channels=4, batch_size=4, diagnostics=False,
                                progress=False, device="cpu"))
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


# --- 7. what the user sees at the end ---------------------------------------------------------


def test_from_a_bag_to_a_policy_each_verb_says_where_its_output_went(sim_bag, tmp_path, capsys) -> None:
    bag, cache = str(sim_bag.path), str(tmp_path / "cache")
    small = ["--device", "cpu", "--no-progress"]
    pre = tmp_path / "pre"
    pre_args = ["pretrain", "--data", bag, "--cache-dir", cache, "--out", str(pre), "--steps", "2",
                "--image-size", "32", "--conv-layers", "2", "--conv-channels", "4", "--batch-size", "4",
                "--no-diagnostics", "--threads", "1", *small]
    assert main(pre_args) == 0
    capsys.readouterr()
    # A second pretrain into the same folder would have silently replaced the checkpoint.
    assert f"{pre}: already exists" in error_of(capsys, pre_args)
    assert main(pre_args + ["--resume", "--steps", "3"]) == 0
    assert "(3 steps" in capsys.readouterr().out

    rewards = tmp_path / "rewards"
    assert main(["relabel", "--data", bag, "--checkpoint", str(pre), "--cache-dir", cache, "--out",
                 str(rewards), "--num-samples", "2", "--ddim-steps", "1", *small]) == 0
    out = capsys.readouterr().out
    assert out.startswith("relabelled ") and f"rewards     {rewards}" in out and "{" not in out, out

    policy = tmp_path / "policy"
    train = ["train-policy", "--data", bag, "--checkpoint", str(pre), "--rewards", str(rewards),
             "--cache-dir", cache, "--feature-cache-dir", str(tmp_path / "features"), "--out", str(policy),
             "--steps", "2", "--batch-size", "8", "--hidden-dim", "16", "--num-samples", "2",
             "--ddim-steps", "1", "--learner", "iql", *small]
    assert main(train) == 0
    out = capsys.readouterr().out
    assert out.startswith("trained a policy (iql learner) for 2 updates")
    assert f"policy      {policy / 'policy'}" in out
    assert "{" not in out, out
    assert "--overwrite" in error_of(capsys, train)
    assert main(train + ["--overwrite"]) == 0

    rrd = tmp_path / "run.rrd"
    assert main(["replay", "--data", bag, "--cache-dir", cache, "--out", str(rrd), "--episodes", "0"]) == 0
    out = capsys.readouterr().out
    assert f"open it with: rerun {rrd}" in out


def test_simulate_says_what_it_wrote_once(tmp_path, capsys, caplog) -> None:
    out = tmp_path / "b.mcap"
    argv = ["simulate", "--runs", "1", "--max-run-seconds", "1", "--out", str(out)]
    with caplog.at_level("DEBUG"):
        assert main(argv) == 0
    printed = capsys.readouterr().out
    logged = [r.getMessage() for r in caplog.records if r.levelno >= 20]
    assert printed.count(f"wrote {out}") == 1 and not any(f"wrote {out}" in m for m in logged)
    assert "--overwrite" in error_of(capsys, argv)
    assert main(argv + ["--overwrite"]) == 0
