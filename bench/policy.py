"""Benchmark: IQL updates/s of train-policy's loop against d3rlpy's IQL, same features and sizes.

Both learn from one feature file: N transitions of [u ; goal ; state]
(36 dimensions: the default LSPE latent d = 32 plus goal and body velocity),
(vx, wz) actions scaled to [−1, 1], a sparse reward and terminals. Both use
twin Q, V and a Gaussian actor with two hidden layers of 256, batch 256,
expectile 0.9, inverse temperature 10, weights clipped at 100, γ = 0.99,
Adam 3e-4, one torch thread, CPU.

- ours: the body of :func:`lspe_offline.policy.train.train_policy`'s loop,
  ``TransitionSet.sample`` + ``IQL.update`` (one fused Adam step over all
  three networks, batched twin Q);
- d3rlpy 2.8: ``IQL.fit`` for the same number of steps, without logging or
  evaluators. d3rlpy pins gymnasium 1.0.0, which lerobot refuses, so it lives
  in a venv of its own (made on first use in the cache: the base interpreter's
  venv, with this venv's site-packages appended through a ``.pth`` file so that
  torch is shared; its own gymnasium 1.0.0 shadows ours) and is run as a
  subprocess on the features written to an ``.npz``.

    python bench/policy.py [--steps 2000] [--threads 1] [--d3rlpy-venv DIR]

Prints ``RESULT iql_speedup_vs_d3rlpy value=<ratio> target=5 ok|short`` (or
``value=nan ... short`` with the reason when d3rlpy cannot be installed), the
same for ``--precision bf16``, and the roofline: the matmul GFLOP of one
update, this CPU's measured fp32 matmul peak on the same threads, the share of
it that ours reaches, and the ceiling ratio (peak-bound updates/s over
d3rlpy's): a target above that ceiling cannot be met in fp32; the same for the
bf16 matmul peak, with the share of it a 5x update would need.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

import numpy as np

TARGET = 5.0
OBS_DIM = 36

D3RLPY_SCRIPT = r"""
import json, sys, time
import numpy as np
import torch
torch.set_num_threads(1)
import d3rlpy
from d3rlpy.models.encoders import VectorEncoderFactory
data = np.load(sys.argv[1])
steps, seed = int(sys.argv[2]), int(sys.argv[3])
d3rlpy.seed(seed)
dataset = d3rlpy.dataset.MDPDataset(
    observations=data["observations"], actions=data["actions"], rewards=data["rewards"],
    terminals=data["terminals"], timeouts=data["timeouts"],
    action_space=d3rlpy.constants.ActionSpace.CONTINUOUS)
enc = VectorEncoderFactory([256, 256])
iql = d3rlpy.algos.IQLConfig(
    batch_size=256, gamma=0.99, tau=0.005, n_critics=2, expectile=0.9, weight_temp=10.0,
    max_weight=100.0, actor_learning_rate=3e-4, critic_learning_rate=3e-4,
    actor_encoder_factory=enc, critic_encoder_factory=enc, value_encoder_factory=enc,
).create(device="cpu:0")
kw = dict(show_progress=False, save_interval=10**9, logger_adapter=d3rlpy.logging.NoopAdapterFactory(),
          with_timestamp=False, experiment_name="bench")
iql.fit(dataset, n_steps=50, n_steps_per_epoch=50, **kw)
t = time.perf_counter()
iql.fit(dataset, n_steps=steps, n_steps_per_epoch=steps, **kw)
print(json.dumps({"updates_per_second": steps / (time.perf_counter() - t),
                  "d3rlpy": d3rlpy.__version__}))
"""


def synthetic_features(n: int, episode_length: int, seed: int) -> dict[str, np.ndarray]:
    """Normalised features in episodes; reward 1 and terminal at the end of every other episode."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, OBS_DIM)).astype(np.float32)
    actions = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
    last = (np.arange(n) % episode_length) == episode_length - 1
    success = last & ((np.arange(n) // episode_length) % 2 == 0)
    return {"observations": obs, "actions": actions, "rewards": success.astype(np.float32),
            "terminals": success.astype(np.float32), "timeouts": (last & ~success).astype(np.float32)}


def ours_updates_per_second(features: dict[str, np.ndarray], steps: int, seed: int,
                            precision: str = "fp32", threads: int = 1) -> float:
    import torch

    from lspe_offline.policy.iql import IQL, IQLConfig
    from lspe_offline.policy.train import TransitionSet

    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    obs = torch.from_numpy(features["observations"])
    end = (features["terminals"] + features["timeouts"]) > 0
    keep = np.flatnonzero(~end | (features["terminals"] > 0))
    next_rows = np.where(end[keep], keep, np.minimum(keep + 1, len(obs) - 1))
    data = TransitionSet(obs[keep], torch.from_numpy(features["actions"][keep]),
                         torch.from_numpy(features["rewards"][keep]), obs[next_rows],
                         torch.from_numpy(features["terminals"][keep]), obs[:1])
    algo = IQL(IQLConfig(obs_dim=OBS_DIM, hidden_dim=256, num_layers=2, expectile=0.9, temperature=10.0,
                         precision=precision))
    generator = torch.Generator().manual_seed(seed)
    for _ in range(50):
        algo.step(data.sample(256, generator))
    t = time.perf_counter()
    for _ in range(steps):
        algo.step(data.sample(256, generator))
    return steps / (time.perf_counter() - t)


def macs_per_update(batch: int = 256, obs: int = OBS_DIM, act: int = 2, hidden: int = 256) -> int:
    """Multiply-accumulates of one IQL update's matmuls (two hidden layers everywhere).

    Trained: twin Q(s, a), V(s), π(s): forward, then backward (weight gradients, and input gradients
    of every layer but the first). Not trained: the target twin Q(s, a) and V(s').
    """
    def net(inp: int, out: int) -> int:
        return inp * hidden + hidden * hidden + hidden * out

    q, v, pi = 2 * net(obs + act, 1), net(obs, 1), net(obs, act)
    trained = q + v + pi
    first_inputs = 2 * (obs + act) * hidden + obs * hidden + obs * hidden
    return batch * (trained + (2 * trained - first_inputs) + q + v)


def matmul_peak_gflops(dtype: str = "float32", size: int = 256, reps: int = 400, threads: int = 1) -> float:
    """Measured GFLOP/s of a [size, size] @ [size, size] matmul on ``threads`` threads: this CPU's
    practical peak."""
    import torch

    torch.set_num_threads(threads)
    a = torch.randn(size, size, dtype=getattr(torch, dtype))
    b = torch.randn(size, size, dtype=getattr(torch, dtype))
    for _ in range(20):
        a @ b
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * size**3 * reps / (time.perf_counter() - t) / 1e9


def venv_python(venv: Path) -> Path:
    return venv / "bin" / "python"


def ensure_d3rlpy_venv(venv: Path) -> str | None:
    """Make the d3rlpy venv if it is missing; returns an error message or None."""
    python = venv_python(venv)
    if python.is_file():
        ok = subprocess.run([str(python), "-c", "import d3rlpy"], capture_output=True)
        if ok.returncode == 0:
            return None
    base = getattr(sys, "_base_executable", sys.executable)
    print(f"creating the d3rlpy venv in {venv} (one-off)", flush=True)
    made = subprocess.run([base, "-m", "venv", str(venv)], capture_output=True, text=True)
    if made.returncode != 0:
        return f"venv creation failed: {made.stderr.strip().splitlines()[-1:]}"
    ours = sysconfig.get_paths()["purelib"]
    theirs = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                            capture_output=True, text=True).stdout.strip()
    # Appended after the venv's own site-packages: torch is shared, d3rlpy's pins shadow ours.
    Path(theirs, "zz_lspe_main_venv.pth").write_text(ours + "\n")
    pip = subprocess.run([str(python), "-m", "pip", "install", "-q", "d3rlpy"], capture_output=True,
                         text=True)
    if pip.returncode != 0:
        return "pip install d3rlpy failed: " + " ".join(pip.stderr.strip().splitlines()[-2:])
    return None


def d3rlpy_updates_per_second(features: dict[str, np.ndarray], steps: int, seed: int,
                              venv: Path, threads: int = 1) -> tuple[float | None, str]:
    error = ensure_d3rlpy_venv(venv)
    if error:
        return None, error
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "features.npz"
        np.savez(path, **features)
        script = D3RLPY_SCRIPT.replace("torch.set_num_threads(1)", f"torch.set_num_threads({threads})")
        run = subprocess.run([str(venv_python(venv)), "-c", script, str(path), str(steps), str(seed)],
                             capture_output=True, text=True, cwd=tmp, check=False,
                             env={**os.environ, "OMP_NUM_THREADS": str(threads)})
    if run.returncode != 0:
        return None, "d3rlpy run failed: " + " ".join(run.stderr.strip().splitlines()[-2:])
    result = json.loads(run.stdout.strip().splitlines()[-1])
    return result["updates_per_second"], f"d3rlpy {result['d3rlpy']}"


def main() -> None:
    from lspe_offline.data.cache import default_cache_dir

    cache = default_cache_dir()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="timed updates for each")
    parser.add_argument("--transitions", type=int, default=20000)
    parser.add_argument("--d3rlpy-venv", type=Path, default=cache / "d3rlpy-venv")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads, the same on both sides")
    args = parser.parse_args()

    features = synthetic_features(args.transitions, 100, args.seed)
    ours = ours_updates_per_second(features, args.steps, args.seed, threads=args.threads)
    print(f"ours:   {ours:.0f} IQL updates/s (batch 256, 2x256 MLPs, {args.threads} thread(s))", flush=True)
    ours_bf16 = ours_updates_per_second(features, args.steps, args.seed, precision="bf16",
                                        threads=args.threads)
    print(f"ours, --precision bf16: {ours_bf16:.0f} IQL updates/s", flush=True)
    # The roofline: an update's matmuls at this CPU's measured single-thread matmul peak.
    gflop = 2 * macs_per_update() / 1e9
    peak = matmul_peak_gflops(threads=args.threads)
    ceiling = peak / gflop
    print(f"one update = {gflop:.3f} GFLOP of matmuls; fp32 matmul peak {peak:.0f} GFLOP/s -> at most "
          f"{ceiling:.0f} fp32 updates/s; ours runs at {ours / ceiling:.0%} of that", flush=True)
    ceiling_bf16 = matmul_peak_gflops("bfloat16", threads=args.threads) / gflop
    print(f"bf16 matmul peak {ceiling_bf16 * gflop:.0f} GFLOP/s -> at most {ceiling_bf16:.0f} bf16 "
          f"updates/s; ours runs at {ours_bf16 / ceiling_bf16:.0%} of that", flush=True)
    theirs, note = d3rlpy_updates_per_second(features, args.steps, args.seed, args.d3rlpy_venv,
                                             args.threads)
    if theirs is None:
        print(f"d3rlpy: unavailable ({note})")
        print(f"RESULT iql_speedup_vs_d3rlpy value=nan target={TARGET:.0f} short ({note})")
        return
    ratio, ratio_bf16 = ours / theirs, ours_bf16 / theirs
    print(f"{note}: {theirs:.0f} IQL updates/s (same sizes and features)")
    print(f"RESULT iql_updates_per_s value={ours:.0f} target=none ok")
    print(f"RESULT iql_fp32_share_of_matmul_peak value={ours / ceiling:.2f} target=none ok")
    print(f"RESULT iql_fp32_ceiling_vs_d3rlpy value={ceiling / theirs:.2f} target=none ok "
          f"(the most any fp32 update could reach on this CPU)")
    print(f"RESULT iql_bf16_ceiling_vs_d3rlpy value={ceiling_bf16 / theirs:.2f} target=none ok "
          f"(the same for bf16 matmuls; reaching {TARGET:.0f}x needs {TARGET * theirs / ceiling_bf16:.0%} "
          f"of the bf16 peak over the whole update)")
    print(f"RESULT iql_speedup_vs_d3rlpy value={ratio:.2f} target={TARGET:.0f} "
          f"{'ok' if ratio >= TARGET else 'short'}")
    print(f"RESULT iql_bf16_speedup_vs_d3rlpy value={ratio_bf16:.2f} target={TARGET:.0f} "
          f"{'ok' if ratio_bf16 >= TARGET else 'short'}")


if __name__ == "__main__":
    main()
