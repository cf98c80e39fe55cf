"""``export``: a policy folder → one TorchScript, torch.export or ONNX file for on-robot inference.

The file holds :class:`~lspe_offline.policy.inference.PolicyModule`: encoder,
D-SPN DDIM chains (unrolled, starting from the policy's stored noise), fusion
head, feature normalisation, the graph learner's planner and the actor. Its
signature is ``actions, next_memory = module(image, goal, state, command,
memory)`` with image uint8 [B, H, W, 3], goal float32 [B, 2] (robot frame),
state float32 [B, 2] (vx, wz achieved over the last step), command float32
[B, 2] (that step's command, the module's previous ``actions``), memory
float32 [B, 7] (the module's previous ``next_memory``; zeros at the start of a
run: a tracking planner's pose estimate and its backing-off after a bump,
passed through unchanged by other policies) and actions float32 [B, 2] (vx m/s, wz rad/s) within the robot's
limits; the batch size B is free. It is deterministic. ONNX files are one
self-contained file (no external ``.data`` weights).

- ``*.onnx``: ``torch.onnx.export`` (the dynamo exporter, opset of the
  installed onnxscript), for ONNX Runtime, TensorRT and the like; needs the
  ``onnx`` extra (``pip install 'lspe-offline[onnx]'``), and is checked with
  ONNX Runtime.
- ``*.pt2``: ``torch.export`` (an ``ExportedProgram``, free batch size), the
  format PyTorch is moving to: ``torch.export.load(f).module()`` in Python, or
  AOTInductor for a compiled C++ artifact;
- ``*.pt``: ``torch.jit.trace``, for libtorch
  (``torch.jit.load`` in Python, ``torch::jit::load`` in C++; torch 2.11
  marks TorchScript deprecated). The command line refuses any other suffix
  (``export --out p.txt``; :mod:`lspe_offline.outputs`).

After writing, the file is loaded back and checked against
:meth:`Policy.act_batch` on random inputs of two batch sizes; one that
differs by more than the tolerance is not written.
"""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lspe_offline.checkpoint import atomic_path, write_json
from lspe_offline.errors import LspeError
from lspe_offline.policy.inference import TRACKER_SETTINGS, Policy
from lspe_offline.policy.planner import MEMORY_DIM


@dataclass
class ExportConfig:
    """What ``lspe-offline export`` writes."""

    policy: Path | None = None
    """Policy folder (<train-policy out>/policy, or the train-policy out itself)."""
    checkpoint: Path | None = None
    """Instead of --policy: a pretrained checkpoint, whose ERF driver (explore --driver erf) is written
    for a robot (lspe_offline.explore.export)."""
    out: Path | None = None
    """Output file: policy.pt (TorchScript), policy.pt2 (torch.export) or policy.onnx."""
    camera: str = ""
    """WIDTHxHEIGHT (e.g. 640x480): the file takes this camera's RGB frames as they come and crops (or
    pads) and resizes them inside as convert did; default: frames of the policy's own square size."""
    camera_fit: str = "crop"
    """--checkpoint with --camera: how the camera's frames are made square (convert's image_fit; a
    policy knows its own)."""
    num_samples: int = 8
    """--checkpoint: D-SPN samples per frame for the ERF's Σ (explore's --num-samples)."""
    ddim_steps: int = 10
    """--checkpoint: DDIM steps per sample (explore's --ddim-steps)."""
    feature_seed: int = 0
    """--checkpoint: seed of the D-SPN's fixed start noise (explore's --feature-seed)."""
    tracker: dict = field(default_factory=dict)
    """--policy: tracker settings that replace the folder's in the file, as ``evaluate --tracker``
    (JSON, such as ``{"window": 240, "votes": 2}``): the file drives as that evaluation did."""


def example_inputs(size: int | tuple[int, int], batch: int, seed: int,
                   state_dim: int = 2, memory_dim: int = MEMORY_DIM) -> tuple[np.ndarray, ...]:
    """Random (image uint8, goal, state, command, memory) inputs for tracing and parity checks; the
    memories mix first steps (zeros) with carried estimates, so both paths of a tracking planner run.
    Past :data:`MEMORY_DIM` (a tracker's window): remembered hypotheses, (x, y, yaw, weight) each."""
    rng = np.random.default_rng(seed)
    memory = np.concatenate([rng.uniform(0, 8, (batch, 2)), rng.uniform(-np.pi, np.pi, (batch, 1)),
                             (np.arange(batch) % 2)[:, None], rng.integers(0, 12, (batch, 1)),
                             rng.integers(0, 8, (batch, 1)), rng.choice([-1.0, 1.0], (batch, 1))], axis=1)
    extra = memory_dim - MEMORY_DIM
    window = np.stack([rng.uniform(0, 8, (batch, extra // 4)), rng.uniform(0, 8, (batch, extra // 4)),
                       rng.uniform(-np.pi, np.pi, (batch, extra // 4)), rng.uniform(0, 1, (batch, extra // 4))],
                      axis=2).reshape(batch, extra)
    memory = np.concatenate([memory, window], axis=1)
    memory[memory[:, 3] == 0] = 0.0
    height, width = (size, size) if isinstance(size, int) else size
    return (rng.integers(0, 256, (batch, height, width, 3), dtype=np.uint8),
            rng.normal(0, 2, (batch, 2)).astype(np.float32),
            rng.normal(0, 0.5, (batch, state_dim)).astype(np.float32),
            rng.normal(0, 0.5, (batch, 2)).astype(np.float32),
            memory.astype(np.float32))


INPUT_NAMES = ("image", "goal", "state", "command", "memory")
OUTPUT_NAMES = ("actions", "next_memory")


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

    def run(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
        with torch.inference_mode():
            return tuple(o.numpy() for o in loaded(*(torch.from_numpy(a) for a in arrays)))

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


def _onnx(module: torch.nn.Module, inputs: tuple[torch.Tensor, ...], path: Path,
          input_names: tuple[str, ...] = INPUT_NAMES, output_names: tuple[str, ...] = OUTPUT_NAMES):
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
        # One self-contained file: weights inside the model, not in a .data file beside it (which
        # would be named after the temporary file and lost when the file alone is copied).
        torch.onnx.export(module, inputs, str(path), dynamo=True, input_names=list(input_names),
                          output_names=list(output_names), dynamic_shapes=_free_batch(inputs),
                          external_data=False, verbose=False)
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])

    def run(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
        return tuple(session.run(None, dict(zip(input_names, arrays, strict=True))))

    return run


FORMATS = {".onnx": "onnx", ".pt2": "torch.export"}
"""The format each suffix writes (any other: TorchScript)."""


def write_module(module: torch.nn.Module, inputs: tuple[torch.Tensor, ...], path: Path, fmt: str,
                 input_names: tuple[str, ...] = INPUT_NAMES, output_names: tuple[str, ...] = OUTPUT_NAMES):
    """Write ``module`` traced on ``inputs`` (first dimension a free batch size) to ``path`` as ``fmt``
    ("onnx", "torch.export" or "torchscript"); returns a function of numpy inputs that runs the file
    loaded back."""
    if fmt == "onnx":
        return _onnx(module, inputs, path, input_names, output_names)
    return (_exported_program if fmt == "torch.export" else _torchscript)(module, inputs, path)


def parse_camera(text: str | None) -> tuple[int, int] | None:
    """``"640x480"`` (width x height) → (480, 640); None or empty → None."""
    if not text:
        return None
    try:
        width, height = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise LspeError(f"camera: WIDTHxHEIGHT such as 640x480, got {text!r}") from None
    if width < 1 or height < 1:
        raise LspeError(f"camera: WIDTHxHEIGHT with both at least 1, got {text!r}")
    return height, width


TOLERANCE = 1e-5
"""Largest |exported − Policy.act| action (m/s, rad/s) a file may show on frames of the encoder's size."""
CAMERA_TOLERANCE = 1e-4
"""The same for a ``camera`` file: its two matrix products sum hundreds of pixels per output, in another
order in ONNX Runtime than in torch, and the float differences that leaves (1.2e-5 measured on a
640x480 export) pass through the whole network."""


def export_policy(policy_dir: str | Path, out_file: str | Path, tolerance: float | None = None,
                  camera: tuple[int, int] | None = None, tracker: dict | None = None) -> dict:
    """Write the policy to ``out_file`` (ONNX for ``*.onnx``, torch.export for ``*.pt2``, else
    TorchScript); returns the parity check's numbers. ``camera`` (height, width): the file takes that
    camera's frames as they come and makes the encoder's square of them inside
    (:mod:`lspe_offline.policy.camera`); None: frames of the encoder's own size. ``tolerance``:
    :data:`TOLERANCE`, or :data:`CAMERA_TOLERANCE` for a camera file. ``tracker``: settings that
    replace the folder's (:meth:`Policy.load`)."""
    if tolerance is None:
        tolerance = CAMERA_TOLERANCE if camera else TOLERANCE
    policy = Policy.load(policy_dir, "cpu", threads=None, tracker=tracker)
    if policy.privileged:
        raise LspeError(f"{policy_dir}: trained on privileged features (the true pose), a diagnostic that "
                        "cannot drive a robot; export a policy trained with features: latent")
    frame = camera or (policy.image_size, policy.image_size)
    policy.use_camera(*frame)
    module = policy.module.eval()
    state_dim = int(policy.config.get("state_dim", 2))
    inputs = tuple(torch.from_numpy(a) for a in example_inputs(frame, 2, 0, state_dim, policy.memory_dim))
    out_file = Path(out_file)
    fmt = FORMATS.get(out_file.suffix.lower(), "torchscript")
    with atomic_path(out_file) as tmp:
        run = write_module(module, inputs, tmp, fmt)
        worst = 0.0
        for batch, seed in ((1, 1), (7, 2)):
            arrays = example_inputs(frame, batch, seed, state_dim, policy.memory_dim)
            for got, want in zip(run(*arrays), policy.step_batch(*arrays), strict=True):
                worst = max(worst, float(np.abs(got - want).max()))
        if not worst <= tolerance:
            raise LspeError(f"{out_file}: exported actions differ from Policy.act by {worst:.2e} "
                            f"(> {tolerance:.0e}); not written")
    info = {"format": fmt, "file": str(out_file), "policy": str(policy_dir),
            "image_size": policy.image_size, "max_abs_diff": worst, "tolerance": tolerance,
            "camera": {"height": frame[0], "width": frame[1],
                       "fit": policy.image_fit if camera else "none"},
            "inputs": f"image uint8 RGB [B,{frame[0]},{frame[1]},3], goal float32 [B,2], state float32 [B,2], "
                      f"command float32 [B,2], memory float32 [B,{policy.memory_dim}] (zeros at a run's start)",
            "outputs": f"actions float32 [B,2] = (vx m/s, wz rad/s), next_memory float32 [B,{policy.memory_dim}]",
            "tracks": policy.tracks}
    if policy.tracks:
        info["tracker"] = {k: getattr(policy.module.planner, k) for k in TRACKER_SETTINGS}
    write_json(out_file.with_suffix(out_file.suffix + ".json"), info)
    return info
