"""Data-parallel training under ``torchrun`` / ``accelerate launch``: the process group and its helpers.

A launcher starts one process per GPU (or CPU slot) and tells each its place
through the environment: ``WORLD_SIZE`` processes in all, this one's ``RANK``
and its ``LOCAL_RANK`` on its node. :func:`setup` joins them (NCCL on GPUs,
gloo on the CPU); without a launcher (``WORLD_SIZE`` unset or 1) every helper
here is the identity or a no-op, so a plain run is exactly what it was.

The trainers keep one rule that makes N processes compute what one process
computes at the same global batch: every process draws the *global* batch
from the same seeded generator and keeps its :func:`shard` of the rows, and
DistributedDataParallel averages the shards' gradients, which is the mean over
the global batch. Logging, progress bars and checkpoints are rank 0's; the
others wait at a :func:`barrier` while it writes.
"""

from __future__ import annotations

import atexit
import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import timedelta

import torch
import torch.distributed as dist
from torch import nn

from lspe_offline.errors import LspeError

WAIT = timedelta(hours=2)
"""How long a collective waits: the others wait at a barrier while rank 0 converts a bag or caches the
features (NCCL's own default, 10 min, is shorter than a large conversion). A dead process ends the run
sooner: the launcher stops the rest."""


def world_size() -> int:
    """Processes taking part: the process group's size, else the launcher's ``WORLD_SIZE`` (default 1)."""
    return dist.get_world_size() if dist.is_initialized() else int(os.environ.get("WORLD_SIZE", "1"))


def rank() -> int:
    """This process's place among them (0 without a launcher)."""
    return dist.get_rank() if dist.is_initialized() else int(os.environ.get("RANK", "0"))


def is_main() -> bool:
    """Rank 0: the process that logs, shows progress and writes outputs."""
    return rank() == 0


def setup(device: str) -> str:
    """Join the launcher's process group (once) and return this process's device.

    NCCL for a CUDA ``device``, which becomes ``cuda:LOCAL_RANK``; gloo for the CPU. The other ranks
    log warnings only. Without a launcher nothing happens and ``device`` comes back as it is.
    """
    if world_size() == 1:
        return device
    if not is_main():
        logging.getLogger("lspe_offline").setLevel(logging.WARNING)
    if device.startswith("cuda"):
        device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo", timeout=WAIT)
        atexit.register(dist.destroy_process_group)
    return device


def barrier() -> None:
    """Wait for every process (no-op alone)."""
    if dist.is_initialized():
        dist.barrier()


@contextmanager
def main_first() -> Iterator[None]:
    """Rank 0 runs the block first, then the others: a conversion or a cache it writes, they then read."""
    if not is_main():
        barrier()
    try:
        yield
    finally:
        if is_main():
            barrier()  # also on an error, which the others then meet themselves


def per_process(global_batch: int, option: str = "--batch-size") -> int:
    """Rows of a global batch that each process takes; a clear error when they do not split evenly."""
    n = world_size()
    if global_batch % n:
        raise LspeError(f"{option} {global_batch} is the global batch and does not split over {n} "
                        f"processes: pass a multiple of {n}")
    return global_batch // n


def shard(global_batch: int) -> slice:
    """This process's rows of a global batch: the ``rank``-th of ``world_size`` equal, contiguous parts."""
    size = per_process(global_batch)
    return slice(rank() * size, (rank() + 1) * size)


def shard_batch(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Every tensor of a global batch cut to this process's rows."""
    if world_size() == 1:
        return batch
    rows = shard(len(next(iter(batch.values()))))
    return {k: v[rows] for k, v in batch.items()}


class _GatherShards(torch.autograd.Function):
    """All-gather along dim 0; the gradient of the result goes back to this process's rows.

    Meant for a loss that every process computes alike on the gathered batch: the
    gradient reaching a shard is then the same everywhere, so the sum over
    processes a reduce-scatter would make is ``world_size`` times the local one,
    and DistributedDataParallel's average turns it back into the loss's gradient.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        parts = [torch.empty_like(x) for _ in range(dist.get_world_size())]
        dist.all_gather(parts, x.contiguous())
        ctx.rows = slice(dist.get_rank() * len(x), (dist.get_rank() + 1) * len(x))
        return torch.cat(parts)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        return grad[ctx.rows] * dist.get_world_size()


def gather_shards(x: torch.Tensor) -> torch.Tensor:
    """The global batch of ``x`` [rows, ...] from every process's shard, in rank order (see
    :class:`_GatherShards` for its gradient); ``x`` itself alone."""
    return _GatherShards.apply(x) if world_size() > 1 else x


def mean_over_processes(values: dict[str, torch.Tensor]) -> dict[str, float]:
    """Scalars averaged over the processes (one all-reduce), as floats: shard means → global means."""
    if world_size() == 1 or not values:
        return {k: float(v) for k, v in values.items()}
    stacked = torch.stack([v.detach().float().reshape(()) for v in values.values()])
    dist.all_reduce(stacked)
    return dict(zip(values, (stacked / world_size()).tolist()))


def any_process(flag: bool) -> bool:
    """True on every process when it is True on one (a Ctrl-C seen by one rank stops them all together)."""
    if world_size() == 1:
        return flag
    t = torch.tensor([int(flag)], device="cuda" if dist.get_backend() == "nccl" else "cpu")
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item())


def data_parallel(module: nn.Module, device: str) -> nn.Module:
    """``module`` under DistributedDataParallel (gradients averaged over the processes in backward);
    ``module`` itself alone."""
    if world_size() == 1:
        return module
    from torch.nn.parallel import DistributedDataParallel

    ids = [torch.device(device).index] if device.startswith("cuda") else None
    # No running statistics to keep in step (LayerNorm only), so buffers are not re-broadcast each call.
    return DistributedDataParallel(module, device_ids=ids, broadcast_buffers=False)
