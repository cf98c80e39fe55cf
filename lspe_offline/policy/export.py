"""``export``: a policy folder → one TorchScript, torch.export or ONNX file for on-robot inference.

The file holds :class:`~lspe_offline.policy.inference.PolicyModule`: encoder,
D-SPN DDIM chains (unrolled, starting from the policy's stored noise), fusion
head, feature normalisation and actor. Its signature is ``actions =
module(image, goal, state, command)`` with image uint8 [B, H, W, 3], goal
float32 [B, 2] (robot frame), state float32 [B, 2] (vx, wz achieved over the
last step), command float32 [B, 2] (that step's command, the module's previous
output) and actions float32 [B, 2] (vx m/s, wz rad/s) within the robot's
limits; the batch size B is free. It is deterministic.

- ``*.onnx``: ``torch.onnx.export`` (the dynamo exporter, opset of the
  installed onnxscript), for ONNX Runtime, TensorRT and the like; needs the
  ``onnx`` extra (``pip install 'lspe-offline[onnx]'``), and is checked with
  ONNX Runtime.
- ``*.pt2``: ``torch.export`` (an ``ExportedProgram``, free batch size), the
  format PyTorch is moving to: ``torch.export.load(f).module()`` in Python, or
  AOTInductor for a compiled C++ artifact;
- anything else (``*.pt``): ``torch.jit.trace``, for libtorch
  (``torch.jit.load`` in Python, ``torch::jit::load`` in C++; torch 2.11
  marks TorchScript deprecated).

After writing, the file is loaded back and checked against
:meth:`Policy.act_batch` on random inputs of two batch sizes; one that
differs by more than the tolerance is not written.
"""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from pathlib import Path
from typing import Any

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


INPUT_NAMES = ("image", "goal", "state", "command")


def _torchscript(module: torch.nn.Module, inputs: tuple[torch.Tensor, ...], path: Path):
    """Trace and save; returns a function of numpy inputs that runs the saved file."""
    with torch.inference_mode(), warnings.catch_warnings():
        # The DDIM schedule is a constant of the policy, which is what the tracer warns about.
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        traced = torch.jit.trace(module, inputs, check_trace=False)
    traced.save(str(path))
    return _torch_runner(torch.jit.load(str(path)))


def _torch_runner(loaded: Any):
    """A function of numpy inputs that runs a loaded torch module."""

    def run(*arrays: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return loaded(*(torch.from_numpy(a) for a in arrays)).numpy()

    return run


def _free_batch(inputs: tuple[torch.Tensor, ...]) -> tuple[dict[int, Any], ...]:
    """``dynamic_shapes`` for torch.export: every input's first dimension is one free batch size."""
    from torch.export import Dim

    batch = Dim("batch", min=1, max=1 << 16)
    return tuple({0: batch} for _ in inputs)


def _exported_program(module: torch.nn.Module, inputs: tuple[torch.Tensor, ...], path: Path):
    """``torch.export`` and save; returns a function that runs the file loaded back."""
    with torch.inference_mode():
        program = torch.export.export(module, inputs, dynamic_shapes=_free_batch(inputs))
    torch.export.save(program, str(path))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # torch.frombuffer on a read-only buffer
        return _torch_runner(torch.export.load(str(path)).module())


def _onnx(module: torch.nn.Module, inputs: tuple[torch.Tensor, ...], path: Path):
    """Export with the dynamo exporter (free batch size); returns a function that runs it in ONNX Runtime."""
    try:
        import onnxruntime
        import onnxscript  # noqa: F401 - the exporter needs it; fail here with the extra's name
    except ImportError as exc:
        raise LspeError(f"{path}: ONNX export needs the onnx extra (pip install 'lspe-offline[onnx]'): "
                        f"{exc.name} is missing") from None
    # The exporter's optimiser logs every pass at INFO: keep it to warnings while it runs.
    chatty = [logging.getLogger(name) for name in ("onnxscript", "onnx_ir", "torch.onnx")]
    levels = [lg.level for lg in chatty]
    for lg in chatty:
        lg.setLevel(logging.WARNING)
    with (torch.inference_mode(), warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()),
          contextlib.ExitStack() as restore):
        restore.callback(lambda: [lg.setLevel(lv) for lg, lv in zip(chatty, levels, strict=True)])
        warnings.simplefilter("ignore")  # the exporter's own deprecation and fallback chatter
        torch.onnx.export(module, inputs, str(path), dynamo=True, input_names=list(INPUT_NAMES),
                          output_names=["actions"], dynamic_shapes=_free_batch(inputs),
                          verbose=False)
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])

    def run(*arrays: np.ndarray) -> np.ndarray:
        return session.run(None, dict(zip(INPUT_NAMES, arrays, strict=True)))[0]

    return run


def export_policy(policy_dir: str | Path, out_file: str | Path, tolerance: float = 1e-5) -> dict:
    """Write the policy to ``out_file`` (ONNX for ``*.onnx``, torch.export for ``*.pt2``, else
    TorchScript); returns the parity check's numbers."""
    policy = Policy.load(policy_dir, "cpu")
    if policy.privileged:
        raise LspeError(f"{policy_dir}: trained on privileged features (the true pose), a diagnostic that "
                        "cannot drive a robot; export a policy trained with features: latent")
    module = policy.module.eval()
    state_dim = int(policy.config.get("state_dim", 2))
    inputs = tuple(torch.from_numpy(a) for a in example_inputs(policy.image_size, 2, 0, state_dim))
    out_file = Path(out_file)
    fmt = {".onnx": "onnx", ".pt2": "torch.export"}.get(out_file.suffix.lower(), "torchscript")
    writer = {"onnx": _onnx, "torch.export": _exported_program, "torchscript": _torchscript}[fmt]
    with atomic_path(out_file) as tmp:
        run = writer(module, inputs, tmp)
        worst = 0.0
        for batch, seed in ((1, 1), (7, 2)):
            arrays = example_inputs(policy.image_size, batch, seed, state_dim)
            worst = max(worst, float(np.abs(run(*arrays) - policy.act_batch(*arrays)).max()))
        if not worst <= tolerance:
            raise LspeError(f"{out_file}: exported actions differ from Policy.act by {worst:.2e} "
                            f"(> {tolerance:.0e}); not written")
    info = {"format": fmt, "file": str(out_file), "policy": str(policy_dir),
            "image_size": policy.image_size, "max_abs_diff": worst,
            "inputs": "image uint8 [B,H,W,3], goal float32 [B,2], state float32 [B,2], "
                      "command float32 [B,2]",
            "outputs": "actions float32 [B,2] = (vx m/s, wz rad/s)"}
    write_json(out_file.with_suffix(out_file.suffix + ".json"), info)
    return info
