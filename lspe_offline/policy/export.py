"""``export``: a policy folder → one TorchScript file for on-robot inference.

The file holds :class:`~lspe_offline.policy.inference.PolicyModule` traced
with ``torch.jit.trace``: encoder, D-SPN DDIM chains (unrolled, starting from
the policy's stored noise), fusion head, feature normalisation and actor. Its
signature is ``actions = module(image, goal, state, command)`` with image
uint8 [B, H, W, 3], goal float32 [B, 2] (robot frame), state float32 [B, 2]
(vx, wz achieved over the last step), command float32 [B, 2] (that step's
command, the module's previous output) and actions float32 [B, 2] (vx m/s,
wz rad/s) within the robot's limits. It is deterministic and needs only
libtorch (``torch.jit.load`` in Python, or ``torch::jit::load`` in C++). ONNX
is not used: the onnx package is not a dependency. After tracing, the file is
loaded back and checked against :meth:`Policy.act_batch` on random inputs of
two batch sizes.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch

from lspe_offline.checkpoint import atomic_path, write_json
from lspe_offline.errors import LspeError
from lspe_offline.policy.inference import Policy


def example_inputs(size: int, batch: int, seed: int, state_dim: int = 2) -> tuple[np.ndarray, ...]:
    """Random (image uint8, goal, state, command) inputs for tracing and parity checks."""
    rng = np.random.default_rng(seed)
    return (rng.integers(0, 256, (batch, size, size, 3), dtype=np.uint8),
            rng.normal(0, 2, (batch, 2)).astype(np.float32),
            rng.normal(0, 0.5, (batch, state_dim)).astype(np.float32),
            rng.normal(0, 0.5, (batch, 2)).astype(np.float32))


def export_policy(policy_dir: str | Path, out_file: str | Path, tolerance: float = 1e-5) -> dict:
    """Trace the policy to ``out_file`` (TorchScript); returns the parity check's numbers."""
    policy = Policy.load(policy_dir, "cpu")
    module = policy.module.eval()
    state_dim = int(policy.config.get("state_dim", 2))
    inputs = tuple(torch.from_numpy(a) for a in example_inputs(policy.image_size, 2, 0, state_dim))
    with torch.inference_mode(), warnings.catch_warnings():
        # The DDIM schedule is a constant of the policy, which is what the tracer warns about.
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        traced = torch.jit.trace(module, inputs, check_trace=False)
    out_file = Path(out_file)
    with atomic_path(out_file) as tmp:
        traced.save(str(tmp))
        loaded = torch.jit.load(str(tmp))
        worst = 0.0
        for batch, seed in ((1, 1), (7, 2)):
            arrays = example_inputs(policy.image_size, batch, seed, state_dim)
            with torch.inference_mode():
                got = loaded(*(torch.from_numpy(a) for a in arrays)).numpy()
            worst = max(worst, float(np.abs(got - policy.act_batch(*arrays)).max()))
        if not worst <= tolerance:
            raise LspeError(f"{out_file}: exported actions differ from Policy.act by {worst:.2e} "
                            f"(> {tolerance:.0e}); not written")
    info = {"format": "torchscript", "file": str(out_file), "policy": str(policy_dir),
            "image_size": policy.image_size, "max_abs_diff": worst,
            "inputs": "image uint8 [B,H,W,3], goal float32 [B,2], state float32 [B,2], "
                      "command float32 [B,2]",
            "outputs": "actions float32 [B,2] = (vx m/s, wz rad/s)"}
    write_json(out_file.with_suffix(out_file.suffix + ".json"), info)
    return info
