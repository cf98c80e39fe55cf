"""The ERF driver for a robot: its bonus network exported like the navigation policy, one file.

``lspe-offline export --checkpoint PRETRAIN --out erf_bonus.onnx`` (``.pt2``: torch.export, ``.pt``:
TorchScript; ``--camera 640x480``: the file takes that camera's frames as they come) writes
:class:`BonusModule`, the learned half of the ``erf`` driver: ``bonus, next_memory = module(image,
memory)`` with image uint8 [B, H, W, 3], memory float32 [B, d + d² + 1] (zeros at a run's start;
then the module's previous ``next_memory``: the last frame's u, its Σ and a has-a-frame flag) and
bonus float32 [B]: Eq. 11's E_z[F] = (‖Δ‖²·tr Σ + 2·ΔᵀΣΔ) / (d(d+2)) of the transition from the
last frame to this one (0 on a run's first frame), u and Σ under the D-SPN's fixed start noise,
exactly as :class:`~lspe_offline.explore.bonus.ERFBonus` scores it in the simulator.

The other half, the frontier planner (:class:`~lspe_offline.explore.drivers.FrontierDriver`), is a
few hundred lines of numpy over odometry and bump sensing, not a network: on the robot it runs as
it does in the simulator, with :class:`ExportedBonus` (ONNX Runtime or torch) where the simulator
has the checkpoint, and the settings the file's sidecar (``<out>.json``) names::

    driver = load_driver("erf_bonus.onnx")   # FrontierDriver(ExportedBonus(...), FrontierConfig(...))
    # or load_driver("erf_bonus.onnx", policy="runs/policy/policy"): erf-map, carried by that policy
    driver.start_run(seed)                   # at power-up: odometry, and so the map, restart
    every 0.1 s:  driver.see(frame, odom_pose, twist); vx, wz = driver.command(odom_pose, bumped)

After writing, the file is run on a sequence of random frames and checked against
:class:`ERFBonus` (or, for a ``camera`` file, the module it was exported from); a file whose bonus
differs by more than the tolerance is not written.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from lspe_offline.checkpoint import atomic_path, read_json, write_json
from lspe_offline.errors import LspeError
from lspe_offline.explore.drivers import FrontierConfig, FrontierDriver
from lspe_offline.model.dspn import fixed_start_noise
from lspe_offline.policy.camera import CameraFit
from lspe_offline.rewards.erf import expected_directional_variance_reward, predictive_covariance

INPUT_NAMES = ("image", "memory")
OUTPUT_NAMES = ("bonus", "next_memory")
RELATIVE_TOLERANCE = 1e-4
"""Largest |exported − reference| bonus, relative to the sequence's largest bonus (the bonus is a
product of squared latent differences, so its scale is the checkpoint's)."""


def memory_dim(latent_dim: int) -> int:
    """u [d], Σ [d²] and the has-a-frame flag."""
    return latent_dim + latent_dim * latent_dim + 1


class BonusModule(nn.Module):
    """(image uint8 [B, H, W, 3], memory [B, d + d² + 1]) → (bonus [B], next memory); see the module
    docstring."""

    def __init__(self, model, noise: torch.Tensor, ddim_steps: int, camera: CameraFit | None = None):
        super().__init__()
        self.model = model
        self.ddim_steps = int(ddim_steps)
        self.camera = camera
        self.register_buffer("noise", noise.float())

    def forward(self, image: torch.Tensor, memory: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        obs = (self.camera(image) if self.camera is not None else image).permute(0, 3, 1, 2)
        z = self.model.encode(obs)
        samples = self.model.dspn.sample(z, self.noise.shape[0], self.ddim_steps, noise=self.noise)
        u = self.model.fuse(z, samples.mean(dim=1)).float()
        sigma = predictive_covariance(self.model.future_latents(z, samples).float())
        d = u.shape[1]
        previous_u, previous_sigma = memory[:, :d], memory[:, d:d + d * d].reshape(-1, d, d)
        seen = memory[:, -1]
        bonus = expected_directional_variance_reward(previous_u - u, previous_sigma) * seen
        next_memory = torch.cat([u, sigma.reshape(-1, d * d), torch.ones_like(seen)[:, None]], dim=1)
        return bonus, next_memory


@dataclasses.dataclass
class DriverExport:
    """What the driver's file holds beside the network: how to run it again."""

    checkpoint: str
    num_samples: int
    ddim_steps: int
    feature_seed: int
    image_size: int
    frontier: dict[str, Any]


def bonus_module(checkpoint: Path, num_samples: int = 8, ddim_steps: int = 10, feature_seed: int = 0,
                 camera: tuple[int, int] | None = None, camera_fit: str = "crop") -> BonusModule:
    """The ERF driver's network for a pretrained checkpoint, on the CPU, in eval mode."""
    from lspe_offline.model.lspe import load_lspe_model

    model = load_lspe_model(checkpoint, "cpu")
    if num_samples < 2:
        raise LspeError(f"num_samples: Eq. 9's covariance needs at least 2 D-SPN samples, got {num_samples}")
    size = model.config.image_size
    fit = CameraFit(*camera, size, camera_fit) if camera and tuple(camera) != (size, size) else None
    noise = fixed_start_noise(model.trunk_dim, num_samples, feature_seed)
    return BonusModule(model, noise, ddim_steps, fit).eval()


def _frames(shape: tuple[int, int], count: int, seed: int) -> np.ndarray:
    """A smooth random walk of frames (consecutive frames alike, as a driving camera's are)."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (*shape, 3)).astype(np.float64)
    steps = rng.normal(0, 12, (count, *shape, 3)).cumsum(0)
    return np.clip(base + steps, 0, 255).astype(np.uint8)


def _sequence_bonus(run, frames: np.ndarray, batch: int, dim: int) -> np.ndarray:
    """Bonuses [T, batch] of ``frames`` [T, H, W, 3] fed one step at a time, carrying the memory
    (the batch holds the same sequence ``batch`` times, so a free batch size is exercised)."""
    memory = np.zeros((batch, dim), np.float32)
    out = []
    for frame in frames:
        bonus, memory = run(np.repeat(frame[None], batch, 0), memory)
        out.append(np.asarray(bonus))
    return np.stack(out)


def export_driver(checkpoint: str | Path, out_file: str | Path, camera: tuple[int, int] | None = None,
                  camera_fit: str = "crop", num_samples: int = 8, ddim_steps: int = 10,
                  feature_seed: int = 0, frontier: FrontierConfig | None = None) -> dict[str, Any]:
    """Write the ERF driver's network to ``out_file`` (format by suffix, as
    :func:`~lspe_offline.policy.export.export_policy`) and its sidecar ``<out>.json``; returns the
    parity check's numbers."""
    from lspe_offline.explore.bonus import ERFBonus
    from lspe_offline.policy.export import FORMATS, write_module

    module = bonus_module(Path(checkpoint), num_samples, ddim_steps, feature_seed, camera, camera_fit)
    size = module.model.config.image_size
    frame = tuple(camera) if camera else (size, size)
    dim = memory_dim(module.model.latent_dim)
    inputs = (torch.from_numpy(_frames(frame, 1, 0).repeat(2, 0)), torch.zeros(2, dim))
    out_file = Path(out_file)
    fmt = FORMATS.get(out_file.suffix.lower(), "torchscript")
    frames = _frames(frame, 12, 1)
    if module.camera is None:  # the simulator's own scorer, frame by frame
        reference = ERFBonus(module.model, "expected", num_samples, ddim_steps, feature_seed)
        reference.start_run(0)
        want = np.array([reference.score(f, np.zeros(2)) for f in frames])
    else:
        def eager(*arrays):
            with torch.inference_mode():
                return tuple(o.numpy() for o in module(*(torch.from_numpy(a) for a in arrays)))

        want = _sequence_bonus(eager, frames, 1, dim)[:, 0]
    with atomic_path(out_file) as tmp:
        run = write_module(module, inputs, tmp, fmt, INPUT_NAMES, OUTPUT_NAMES)
        got = _sequence_bonus(run, frames, 3, dim)
        scale = max(float(np.abs(want).max()), 1e-12)
        worst = float(np.abs(got - want[:, None]).max()) / scale
        if not worst <= RELATIVE_TOLERANCE:
            raise LspeError(f"{out_file}: exported bonus differs from the ERF driver's by {worst:.2e} of "
                            f"its scale (> {RELATIVE_TOLERANCE:.0e}); not written")
    info = {"format": fmt, "file": str(out_file), "driver": "erf", "memory_dim": dim, "max_rel_diff": worst,
            "tolerance": RELATIVE_TOLERANCE, "camera": {"height": frame[0], "width": frame[1],
                                                        "fit": camera_fit if module.camera is not None else "none"},
            "inputs": f"image uint8 RGB [B,{frame[0]},{frame[1]},3], memory float32 [B,{dim}] (zeros at a run's "
                      "start, then the previous next_memory)",
            "outputs": f"bonus float32 [B] (Eq. 11; 0 on a run's first frame), next_memory float32 [B,{dim}]",
            "export": dataclasses.asdict(DriverExport(str(checkpoint), num_samples, ddim_steps, feature_seed,
                                                      size, dataclasses.asdict(frontier or FrontierConfig())))}
    write_json(sidecar(out_file), info)
    return info


def sidecar(path: Path) -> Path:
    return path.with_suffix(path.suffix + ".json")


class ExportedBonus:
    """:class:`~lspe_offline.explore.bonus.ERFBonus`'s interface over an exported file: ``start_run``,
    ``score(frame, action)``. ONNX files run in ONNX Runtime, ``.pt2`` and ``.pt`` in torch."""

    name = "erf"

    def __init__(self, path: str | Path):
        path = Path(path)
        if not path.is_file():
            raise LspeError(f"{path}: no exported driver file there")
        if not sidecar(path).is_file():
            raise LspeError(f"{sidecar(path)}: missing; export writes it beside the driver's file")
        self.dim = int(read_json(sidecar(path))["memory_dim"])
        suffix = path.suffix.lower()
        if suffix == ".onnx":
            import onnxruntime

            session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
            self._run = lambda image, memory: session.run(None, {"image": image, "memory": memory})
        else:
            loaded = (torch.export.load(str(path)).module() if suffix == ".pt2" else torch.jit.load(str(path)))

            def run(image, memory):
                with torch.inference_mode():
                    return tuple(o.numpy() for o in loaded(torch.from_numpy(image), torch.from_numpy(memory)))

            self._run = run
        self.start_run(0)

    def start_run(self, seed: int) -> None:
        self.memory = np.zeros((1, self.dim), np.float32)

    def score(self, frame: np.ndarray, action: np.ndarray) -> float:
        bonus, self.memory = self._run(np.ascontiguousarray(frame)[None], self.memory)
        return float(np.asarray(bonus)[0])


def load_driver(path: str | Path, dt: float = 0.1, policy: str | Path | None = None, device: str = "cpu",
                map_driver: str = "erf-map"):
    """The ``erf`` driver over an exported file, with the frontier settings its sidecar names; with
    ``policy`` (a graph-learner policy folder: its map, tracker and actor) the ``map_driver`` driver
    (one of :data:`~lspe_offline.explore.drivers.MAP_DRIVERS`: a
    :class:`~lspe_offline.explore.drivers.MapFrontierDriver`),
    which reads that map and the tracker's estimate, so it runs the policy folder rather than an exported
    policy file."""
    path = Path(path)
    if not sidecar(path).is_file():
        raise LspeError(f"{sidecar(path)}: missing; export writes it beside the driver's file")
    frontier = FrontierConfig(**read_json(sidecar(path))["export"]["frontier"])
    local = FrontierDriver(ExportedBonus(path), frontier, dt, name="erf")
    if policy is None:
        return local
    from lspe_offline.explore.drivers import MAP_DRIVERS
    from lspe_offline.explore.drivers import map_driver as make  # the name is this function's argument
    from lspe_offline.policy.inference import Policy

    if map_driver not in MAP_DRIVERS:
        raise LspeError(f"map_driver {map_driver!r}: one of {', '.join(MAP_DRIVERS)}")
    return make(map_driver, Policy.load(policy, device), local, dt)
