"""``kill -9`` at any moment (issue #14): real ``pretrain``, ``train-policy``, ``convert`` and
``benchmark`` processes are killed mid-run; what they leave is whole, and a rerun ends where an
uninterrupted run ends.

Each verb runs once straight (a module fixture: its final artifacts and its wall time), then once
per kill moment:

- ``before-first-checkpoint``: as soon as the run folder has its config.yaml, before any checkpoint;
- ``during-a-checkpoint-write``: the moment a checkpoint's temporary appears beside a checkpoint
  that is already there (the writer is mid-save);
- ``random``: a seeded moment within the straight run's wall time (imports, data loading, feature
  caching, training or saving, wherever it falls).

What a killed training run leaves must be a loadable checkpoint whose config and training state are
of one save, or none; ``--resume`` then ends on the straight run's weights and history exactly
(CPU, ``--threads 1``: a resume is bit-identical on the same thread count).
"""

from __future__ import annotations

import fnmatch
import json
import os
import random
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml
from safetensors.torch import load_file
from test_ux_outputs import TINY_FLAGS

from lspe_offline.checkpoint import load_pretrained, load_training_state, recover, temporary_path
from lspe_offline.outputs import TEMPORARIES

ENV = {**os.environ, "HF_HUB_OFFLINE": "1"}
MOMENTS = ("before-first-checkpoint", "during-a-checkpoint-write", "random")


def cli(args: list) -> list[str]:
    return [sys.executable, "-m", "lspe_offline_cli.main", *map(str, args)]


def run_cli(args: list, log: Path, timeout: float = 600) -> float:
    """Run a verb to its end (exit 0); returns its wall time."""
    started = time.monotonic()
    with open(log, "w") as fh:
        proc = subprocess.run(cli(args), stdout=fh, stderr=subprocess.STDOUT, env=ENV, timeout=timeout,
                              check=False)
    assert proc.returncode == 0, log.read_text()[-4000:]
    return time.monotonic() - started


def kill_when(args: list, log: Path, moment: Callable[[float], bool], timeout: float = 300,
              poll: float = 0.001) -> bool:
    """Start a verb and SIGKILL it once ``moment(seconds since its start)`` holds; True if it was
    still running then (False: it finished first, and nothing was killed)."""
    with open(log, "w") as fh:
        proc = subprocess.Popen(cli(args), stdout=fh, stderr=subprocess.STDOUT, env=ENV)
    started = time.monotonic()
    try:
        while proc.poll() is None and not moment(time.monotonic() - started):
            assert time.monotonic() - started < timeout, "never reached its kill moment"
            time.sleep(poll)
        alive = proc.poll() is None
    finally:
        proc.kill()
        proc.wait()
    return alive


def moment(name: str, verb: str, out: Path, seconds: float) -> Callable[[float], bool]:
    """The kill moment ``name`` (module docstring) of a ``verb`` run writing ``out``, whose straight
    run took ``seconds``."""
    if name == "before-first-checkpoint":
        return lambda t: (out / "config.yaml").is_file()
    if name == "during-a-checkpoint-write":
        return lambda t: (out / "checkpoint").is_dir() and any(out.glob(".checkpoint.tmp-*"))
    at = random.Random(f"{verb}-{name}").uniform(0.15, 0.9) * seconds
    return lambda t: t >= at


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir()
                  if any(fnmatch.fnmatchcase(p.name, pattern) for pattern in TEMPORARIES))


def killed_checkpoint(folder: Path) -> tuple[dict, dict] | None:
    """What a kill left at ``folder``: None, or (config, training state) of one whole save."""
    if not folder.exists():
        return None
    config, _ = load_pretrained(folder)
    state = load_training_state(folder)
    assert config["step"] == state["step"], "config and training state of different saves"
    return config, state


# --- the writer -------------------------------------------------------------------------------

SAVING_LOOP = """
import json, sys
from pathlib import Path
from lspe_offline.checkpoint import atomic_path, write_json

folder = Path(sys.argv[1])
i = json.loads((folder / "config.json").read_text())["step"] if folder.exists() else 0
while True:
    i += 1
    with atomic_path(folder) as tmp:
        tmp.mkdir()
        write_json(tmp / "config.json", {"step": i})
        (tmp / "weights.bin").write_bytes(i.to_bytes(8, "little") * 100_000)
"""


def test_a_folder_written_in_a_tight_loop_of_saves_is_whole_after_every_kill(tmp_path):
    """20 kills of a process that rewrites one folder without pause: each time the folder is one
    save's config and weights, and the next writer clears what the killed one left."""
    folder, rng, mid_write = tmp_path / "checkpoint", random.Random(0), 0
    for _ in range(20):
        proc = subprocess.Popen([sys.executable, "-c", SAVING_LOOP, str(folder)], env=ENV)
        try:
            before = json.loads((folder / "config.json").read_text())["step"] if folder.exists() else 0
            deadline = time.monotonic() + 60
            while not (folder.exists() and json.loads((folder / "config.json").read_text())["step"] > before):
                assert proc.poll() is None and time.monotonic() < deadline
                time.sleep(0.001)
            time.sleep(rng.uniform(0, 0.03))
        finally:
            proc.kill()
            proc.wait()
        step = json.loads((folder / "config.json").read_text())["step"]
        assert (folder / "weights.bin").read_bytes() == step.to_bytes(8, "little") * 100_000
        mid_write += bool(leftovers(tmp_path))
        assert len(leftovers(tmp_path)) <= 1  # the previous kill's was cleared by this writer
    assert mid_write > 0  # some kills did land inside a save
    recover(folder)
    assert leftovers(tmp_path) == [] and sorted(p.name for p in folder.iterdir()) == ["config.json",
                                                                                       "weights.bin"]


def test_recover_puts_back_a_folder_set_aside_by_a_two_rename_swap_and_spares_live_writers(tmp_path):
    """Where folders cannot be swapped in one step, a kill between the two renames leaves no
    ``final`` and its previous version aside: recover() puts that back and drops the new one."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    final = tmp_path / "checkpoint"

    def named(kind: str, pid: int) -> Path:
        path = temporary_path(final, kind)
        head, _, host = path.name.rpartition("-")
        return path.with_name(f"{head.rpartition('-')[0]}-{pid}-{host}")

    old, new, live = named("old", dead.pid), named("tmp", dead.pid), named("tmp", os.getpid())
    for path, step in ((old, 1), (new, 2), (live, 3)):
        path.mkdir()
        (path / "config.json").write_text(json.dumps({"step": step}))
    recover(final)
    assert json.loads((final / "config.json").read_text())["step"] == 1
    assert leftovers(tmp_path) == [live.name]  # a live writer's temporary is its own


# --- pretrain ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bag(tiny_sim_bag, tiny_model, tmp_path_factory):
    """The shared tiny bag (three short runs at 32x32, converted into ``cache``) and a tiny LSPE checkpoint."""
    lspe = tmp_path_factory.mktemp("kill_lspe") / "lspe"
    tiny_model().save(lspe)
    return SimpleNamespace(path=tiny_sim_bag.path, cache=tiny_sim_bag.cache, lspe=lspe)


def pretrain_args(bag, out: Path) -> list:
    return ["pretrain", "--data", bag.path, "--cache-dir", bag.cache, "--out", out, "--steps", 200,
            "--save-every", 5, "--no-diagnostics", "--seed", 0, "--threads", 1, *TINY_FLAGS]


@pytest.fixture(scope="module")
def straight_pretrain(bag, tmp_path_factory):
    out = tmp_path_factory.mktemp("pretrain") / "straight"
    seconds = run_cli(pretrain_args(bag, out), out.parent / "straight.log")
    return SimpleNamespace(out=out, seconds=seconds)


@pytest.mark.parametrize("when", MOMENTS)
def test_killed_pretrain_resumes_to_the_uninterrupted_weights(bag, straight_pretrain, tmp_path, when,
                                                              same_tensors):
    from lspe_offline.model.lspe import LSPEModel

    out = tmp_path / "killed"
    args = pretrain_args(bag, out)
    alive = kill_when(args, tmp_path / "killed.log", moment(when, "pretrain", out, straight_pretrain.seconds))
    assert alive or when == "random", f"pretrain finished before the kill moment {when}"
    left = killed_checkpoint(out / "checkpoint")
    if left is not None:
        LSPEModel.load(out / "checkpoint")  # the last good checkpoint, loadable as it is
    if when == "during-a-checkpoint-write":
        assert left is not None and leftovers(out), "the kill missed the checkpoint write"

    run_cli([*args, "--resume"], tmp_path / "resumed.log")
    straight = straight_pretrain.out / "checkpoint"
    same_tensors(straight / "model.safetensors", out / "checkpoint" / "model.safetensors")
    history = load_training_state(out / "checkpoint")["history"]
    assert len(history) == 200 and history == load_training_state(straight)["history"]
    assert leftovers(out) == []


# --- train-policy -----------------------------------------------------------------------------


def train_args(bag, out: Path, features: Path) -> list:
    return ["train-policy", "--data", bag.path, "--cache-dir", bag.cache, "--checkpoint", bag.lspe,
            "--out", out, "--steps", 2000, "--save-every", 100, "--batch-size", 16, "--hidden-dim", 32,
            "--num-samples", 4, "--ddim-steps", 3, "--log-every", 100, "--feature-cache-dir", features,
            "--seed", 0, "--threads", 1, "--device", "cpu", "--no-progress"]


@pytest.fixture(scope="module")
def straight_policy(bag, tmp_path_factory):
    root = tmp_path_factory.mktemp("policy")
    out = root / "straight"
    seconds = run_cli(train_args(bag, out, root / "features"), root / "straight.log")
    return SimpleNamespace(out=out, seconds=seconds)


@pytest.mark.parametrize("when", MOMENTS)
def test_killed_train_policy_resumes_to_the_uninterrupted_weights(bag, straight_policy, tmp_path, when,
                                                                  same_tensors):
    from lspe_offline.policy.iql import IQL, IQLConfig

    out = tmp_path / "killed"
    args = train_args(bag, out, tmp_path / "features")  # its own feature cache: a kill may land there
    alive = kill_when(args, tmp_path / "killed.log", moment(when, "train-policy", out, straight_policy.seconds))
    assert alive or when == "random", f"train-policy finished before the kill moment {when}"
    left = killed_checkpoint(out / "checkpoint")
    if left is not None:
        config, _ = load_pretrained(out / "checkpoint")
        IQL(IQLConfig(**config["iql"])).load_state_dict(load_file(str(out / "checkpoint" / "model.safetensors")))
    if when == "during-a-checkpoint-write":
        assert left is not None and leftovers(out), "the kill missed the checkpoint write"

    run_cli([*args, "--resume"], tmp_path / "resumed.log")
    straight = straight_policy.out
    for part in ("checkpoint/model.safetensors", "policy/model.safetensors",
                 "policy/encoder/model.safetensors"):
        same_tensors(straight / part, out / part)
    assert (load_training_state(out / "checkpoint")["history"]
            == load_training_state(straight / "checkpoint")["history"])
    assert (json.loads((out / "metrics.json").read_text())["history"]
            == json.loads((straight / "metrics.json").read_text())["history"])
    assert leftovers(out) == []


# --- convert ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def conversion(tmp_path_factory, easy_bag):
    """A bag of four 10 s runs (about 5 s to convert here) and its uninterrupted conversion."""
    root = tmp_path_factory.mktemp("convert")
    bag = root / "runs.mcap"
    easy_bag(bag, runs=4, seed=3, seconds=10.0)
    out = root / "straight" / "dataset"
    seconds = run_cli(convert_args(bag, out), root / "straight.log")
    return SimpleNamespace(bag=bag, out=out, seconds=seconds)


def convert_args(bag: Path, out: Path) -> list:
    return ["convert", bag, "--out", out, "--image-size", 32, "--no-progress"]


def lerobot(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("local/go2_lspe", root=root, video_backend="pyav")


@pytest.mark.parametrize("when", ["staging", "random"])
def test_killed_convert_leaves_no_dataset_and_its_rerun_succeeds(conversion, tmp_path, when):
    out = tmp_path / "runs" / "dataset"
    staging = lambda t: out.parent.is_dir() and any(out.parent.glob(".dataset.tmp-*"))
    at = random.Random(f"convert-{when}").uniform(0.3, 0.9) * conversion.seconds
    alive = kill_when(convert_args(conversion.bag, out), tmp_path / "killed.log",
                      staging if when == "staging" else (lambda t: t >= at))
    assert alive or when == "random", "convert finished before its staging folder was seen"
    if alive:
        assert not out.exists()
        # Only hidden, temporary-named staging is left: nothing that reads as a dataset at --out.
        assert all(name.startswith(".") for name in leftovers(out.parent)) and (
            sorted(p.name for p in out.parent.iterdir()) == leftovers(out.parent))

    run_cli(convert_args(conversion.bag, out), tmp_path / "rerun.log")  # no --overwrite needed
    rerun, straight = lerobot(out), lerobot(conversion.out)
    assert (rerun.num_episodes, rerun.num_frames) == (straight.num_episodes, straight.num_frames)
    assert leftovers(out.parent) == []  # the rerun cleared the killed one's staging


# --- benchmark --------------------------------------------------------------------------------

#: The smallest benchmark that still has what a resume must get right: two (level, seed) jobs, a
#: shared dataset, a pretraining, a staged policy (learning curve of 2 points) and a reference row.
BENCH = {"levels": ["easy"], "seeds": [0, 1], "protocol": "target", "learner": "graph", "methods": ["lspe"],
         "references": ["oracle"], "runs": 4, "layouts": 2, "max_run_seconds": 15, "image_size": 32,
         "pretrain_steps": 8, "pretrain_batch_size": 8, "bonus_steps": 8, "num_samples": 2, "ddim_steps": 2,
         "policy_steps": 40, "policy_batch_size": 64, "curve_points": 2, "eval_episodes": 2,
         "train_layout_episodes": 0, "eval_max_steps": 100, "data_minutes": [1.0], "data_methods": ["lspe"],
         "num_envs": 2, "threads": 1}
TIMINGS = {"seconds", "date", "steps_per_second", "updates_per_second"}


def table(out: Path) -> tuple[dict, list[str]]:
    """results.json without timings and timestamps (paths read ``<out>``), and results.md's tables."""

    def strip(value):
        if isinstance(value, dict):
            return {k: strip(v) for k, v in value.items() if k not in TIMINGS}
        if isinstance(value, list):
            return [strip(v) for v in value]
        return value

    results = json.loads((out / "results.json").read_text().replace(str(out), "<out>"))
    markdown = (out / "results.md").read_text().splitlines()
    return strip(results), [line for line in markdown if line.startswith("|")]


def test_killed_benchmark_resumes_and_ends_with_the_same_table(tmp_path):
    config = tmp_path / "bench.yaml"
    config.write_text(yaml.safe_dump(BENCH))
    args = lambda out: ["benchmark", "--config", config, "--out", out, "--no-progress"]
    straight = tmp_path / "straight"
    run_cli(args(straight), tmp_path / "straight.log")

    out = tmp_path / "killed"
    seed0 = out / "easy" / "seed-0"
    kills = {
        # After its first finished step (the simulated bags of seed 0).
        "first step": lambda t: any(out.rglob("done.json")),
        # Inside the staged policy training (a step that resumes from its own checkpoint).
        "train-policy": lambda t: (seed0 / "lspe" / "train" / "checkpoint").is_dir(),
        # In the second job, once the first job's rows are in results.json.
        "second job": lambda t: (out / "easy" / "seed-1" / "sim" / "done.json").is_file(),
    }
    for name, when in kills.items():
        assert kill_when(args(out), tmp_path / f"killed-{name}.log", when, poll=0.005), f"finished before: {name}"
        if (out / "results.json").exists():
            json.loads((out / "results.json").read_text())  # partial results, but whole
    run_cli(args(out), tmp_path / "rerun.log")
    assert table(out) == table(straight)

    # A kill after a step's work but before its done.json (written last, in one rename): the steps
    # that resume from their own checkpoints find all their work there and end the same.
    for step in ("pretrain-lspe", "lspe/train"):
        (seed0 / step / "done.json").unlink()
    run_cli(args(out), tmp_path / "rerun-markers.log")
    assert table(out) == table(straight)


WORKERS = """
import multiprocessing, os, sys, time
from concurrent.futures import ProcessPoolExecutor
from lspe_offline.benchmark import _follow_parent

pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=_follow_parent,
                           initargs=(os.getpid(),))
print(pool.submit(os.getpid).result(), flush=True)
pool.submit(time.sleep, 120)
time.sleep(120)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_benchmark_workers_die_with_a_killed_benchmark():
    """``benchmark --workers N``: a job's worker must not outlive a kill -9 of the benchmark, or it
    would go on writing that job's steps while the rerun redoes them."""
    proc = subprocess.Popen([sys.executable, "-c", WORKERS], stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        worker = int(proc.stdout.readline())
    finally:
        proc.kill()
        proc.wait()
    deadline = time.monotonic() + 30
    while running(worker):
        assert time.monotonic() < deadline, f"worker {worker} outlived the killed benchmark"
        time.sleep(0.05)


def running(pid: int) -> bool:
    """Is ``pid`` a live process (not gone, not a zombie nobody reaped)?"""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0] != "Z"
    except FileNotFoundError:
        return False

