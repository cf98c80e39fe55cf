"""Training on many processes (issue #14): at one global batch, two gloo processes take one process's steps.

Each equivalence test trains in this process and in two processes spawned with the environment
``torchrun`` gives its workers (``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``, ``MASTER_ADDR``/``PORT``), gloo
on the CPU, and compares what rank 0 logged and saved. A checkpoint crosses between the two on the
way (a one-process run resumes a two-process one, and the other way round), so resuming is held too.

They agree to float rounding, not bit for bit: a shard's forward pass and the gradient's sum over
two shards add in another order than one pass over the batch. Measured here (CPU, 1 thread, these
configs): pretrain's logged losses and latent health within 4.7e-5 relative (1.3e-6 absolute), its
weights within 9e-8; IQL's losses and start-state values within 1.7e-7 relative, its weights within
3e-8. Asserted: :data:`RTOL` / :data:`ATOL`, either one (``pytest.approx``, ``assert_close``).
"""

from __future__ import annotations

import dataclasses
import os
import socket
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import torch.multiprocessing as mp
from safetensors.torch import load_file

from lspe_offline import distributed
from lspe_offline.errors import LspeError
from lspe_offline.model.pretrain import PretrainConfig, pretrain
from lspe_offline.policy.train import PolicyTrainConfig, train_policy

RTOL, ATOL = 1e-4, 1e-6
"""Tolerance of every logged loss and saved weight of two processes against one."""

TINY = {"image_size": 32, "conv_channels": 8, "conv_layers": 2, "trunk_dim": 16, "latent_dim": 8,
        "fusion_hidden": 32, "dspn_hidden": 32, "dspn_layers": 1, "inverse_hidden": 16, "augment_pad": 2,
        "progress": False, "device": "cpu", "threads": 1}


def _worker(rank: int, world: int, port: int, train, args: tuple, out: Path) -> None:
    os.environ.update(WORLD_SIZE=str(world), RANK=str(rank), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.save(train(*args), out / f"rank{rank}.pt")


def in_two_processes(train, *args, out: Path) -> list:
    """``train(*args)`` in two gloo processes, as ``torchrun --nproc-per-node 2`` runs it; both results."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out.mkdir()
    mp.spawn(_worker, args=(2, port, train, args, out), nprocs=2, join=True)
    return [torch.load(out / f"rank{rank}.pt", weights_only=False) for rank in range(2)]


def assert_close_history(two: list[dict], one: list[dict]) -> None:
    assert len(two) == len(one)
    for a, b in zip(two, one, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            assert a[key] == pytest.approx(b[key], rel=RTOL, abs=ATOL), (key, a, b)


def assert_close_weights(a_file: Path, b_file: Path) -> None:
    a, b = load_file(str(a_file)), load_file(str(b_file))
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=RTOL, atol=ATOL, msg=key)


def test_pretrain_in_two_processes_takes_the_steps_of_one(tiny_sim_bag, tmp_path):
    base = PretrainConfig(data=str(tiny_sim_bag.path), cache_dir=str(tiny_sim_bag.cache), steps=8,
                          batch_size=8, log_every=2, save_every=0, diagnostics=False, **TINY)
    straight = pretrain(dataclasses.replace(base, out=str(tmp_path / "one")))
    split = dataclasses.replace(base, out=str(tmp_path / "two"), steps=4)
    first, other = in_two_processes(pretrain, split, out=tmp_path / "results")
    assert other.history == first.history  # the processes' weights and EMA targets move as one
    assert_close_history(first.history, straight.history[:4])
    resumed = pretrain(dataclasses.replace(split, steps=8, resume=True))  # one process, on from two
    assert_close_history(resumed.history, straight.history)
    assert_close_weights(resumed.checkpoint / "model.safetensors", straight.checkpoint / "model.safetensors")


def test_train_policy_in_two_processes_takes_the_updates_of_one(tiny_model, tiny_dataset, tmp_path):
    model, data = tiny_model(), tiny_dataset()
    model.save(tmp_path / "lspe")
    base = PolicyTrainConfig(checkpoint=tmp_path / "lspe", steps=40, batch_size=16, hidden_dim=32,
                             num_samples=4, ddim_steps=3, log_every=10, save_every=0,
                             feature_cache_dir=tmp_path / "cache", progress=False, device="cpu")
    straight = train_policy(dataclasses.replace(base, out=tmp_path / "one"), data, model)
    train_policy(dataclasses.replace(base, out=tmp_path / "two", steps=20), data, model)
    resumed, other = in_two_processes(train_policy, dataclasses.replace(base, out=tmp_path / "two",
                                                                        resume=True),
                                      data, model, out=tmp_path / "results")  # two processes, on from one
    assert other["history"] == resumed["history"]  # each process's own V of the start states: one V
    assert_close_history(resumed["history"], straight["history"])
    for part in ("checkpoint", "policy"):
        assert_close_weights(tmp_path / "two" / part / "model.safetensors",
                             tmp_path / "one" / part / "model.safetensors")


def test_sharded_window_samplers_draw_one_global_batch_between_them(tiny_dataset):
    from lspe_offline.data.windows import WindowSampler

    class Frames(SimpleNamespace):  # the decoded cache's arrays, and its length
        def __len__(self) -> int:
            return len(self.images)

    data = tiny_dataset()  # four episodes of ten frames
    dataset = Frames(**vars(data), episode_last=data.episode_index * 10 + 9)
    one = WindowSampler(dataset, horizon=3, batch_size=8, seed=5).sample()
    shards = [WindowSampler(dataset, horizon=3, batch_size=8, seed=5, rank=r, world_size=2).sample()
              for r in range(2)]
    for key, value in one.items():
        assert torch.equal(torch.cat([s[key] for s in shards]), value), key
    with pytest.raises(ValueError, match="does not split"):
        WindowSampler(dataset, batch_size=7, world_size=2)


def test_a_global_batch_that_does_not_split_is_a_clear_error(monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    assert distributed.per_process(8) == 4 and distributed.shard(8) == slice(4, 8)
    with pytest.raises(LspeError, match="--batch-size 7 is the global batch .* multiple of 2"):
        distributed.per_process(7)
    monkeypatch.delenv("WORLD_SIZE")
    monkeypatch.delenv("RANK")
    batch = {"x": torch.arange(6)}
    assert distributed.shard_batch(batch) is batch and distributed.gather_shards(batch["x"]) is batch["x"]
