"""Shared test set-up: nothing reaches for the Hub, rendering is headless, runs are seeded."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("PYGLET_HEADLESS", "true")

from types import SimpleNamespace

import numpy as np
import pytest


@pytest.fixture(scope="session")
def sim_bag(tmp_path_factory):
    """SimResult of a small easy-level recording (3 runs of at most 20 s, 64x64), made once per session.

    ``sim_bag.path`` is the .mcap file; ``sim_bag.runs`` the ground truth of each run.
    """
    from lspe_offline.sim import SimConfig, simulate

    out = tmp_path_factory.mktemp("sim_bag") / "go2_runs.mcap"
    return simulate(SimConfig(level="easy", runs=3, seed=0, out=out, max_run_seconds=20.0, layouts=1),
                    progress=False)


@pytest.fixture(scope="session")
def easy_bag():
    """``easy_bag(path, runs, seed, seconds)``: record that many runs of at most ``seconds`` through one
    easy layout at 32x32 into ``path`` (the small bags the suites train and convert on)."""
    from lspe_offline.sim import SimConfig, simulate

    def record(path, runs: int, seed: int, seconds: float):
        return simulate(SimConfig(level="easy", runs=runs, seed=seed, out=path, max_run_seconds=seconds,
                                  layouts=1, image_width=32, image_height=32), progress=False)

    return record


@pytest.fixture(scope="session")
def tiny_sim_bag(tmp_path_factory, easy_bag):
    """Three short runs (at most 6 s) through one easy layout at 32x32, converted once into ``cache``.

    ``.path`` is the .mcap file, ``.cache`` the folder to pass as ``--cache-dir``.
    """
    from lspe_offline.data.convert import ConvertConfig
    from lspe_offline.data.sources import open_training_data

    root = tmp_path_factory.mktemp("tiny_sim_bag")
    path = root / "runs.mcap"
    easy_bag(path, runs=3, seed=2, seconds=6.0)
    open_training_data(path, cache_dir=root / "cache", convert_cfg=ConvertConfig(image_size=32))
    return SimpleNamespace(path=path, cache=root / "cache")


def _tiny_dataset(episodes: int = 4, length: int = 10, hw: int = 32, seed: int = 0) -> SimpleNamespace:
    from lspe_offline.robot import VX_LIMITS, WZ_LIMITS

    rng = np.random.default_rng(seed)
    n = episodes * length
    frame = np.tile(np.arange(length), episodes)
    reward = np.zeros(n, np.float32)
    reward[length - 1::2 * length] = 1.0
    return SimpleNamespace(
        images=rng.integers(0, 256, (n, hw, hw, 3), dtype=np.uint8),
        action=np.stack([rng.uniform(*VX_LIMITS, n), rng.uniform(*WZ_LIMITS, n)], 1).astype(np.float32),
        reward=reward, done=frame == length - 1, goal=rng.normal(size=(n, 2)).astype(np.float32),
        state=rng.normal(size=(n, 2)).astype(np.float32), pose=rng.normal(size=(n, 3)).astype(np.float32),
        truth_pose=np.full((n, 3), np.nan, np.float32),
        episode_index=np.repeat(np.arange(episodes), length), frame_index=frame, fps=10.0, root=None)


@pytest.fixture(scope="session")
def tiny_dataset():
    """``tiny_dataset(episodes=4, length=10, hw=32, seed=0)``: an in-memory stand-in for a
    ``DecodedDataset`` (random frames, actions within the robot's limits, every other episode
    ending on reward 1). Its attributes are the real class's (``test_loader`` holds them so)."""
    return _tiny_dataset


def _tiny_model():
    from lspe_offline.model.lspe import LSPEModel, ModelConfig

    cfg = ModelConfig(image_size=32, conv_channels=8, conv_layers=2, trunk_dim=8, latent_dim=6,
                      fusion_hidden=16, dspn_hidden=32, dspn_layers=2, time_embed_dim=16,
                      num_samples=4, ddim_steps=3, inverse_hidden=16)
    return LSPEModel(cfg, seed=0).eval()


@pytest.fixture(scope="session")
def tiny_model():
    """``tiny_model()``: a fresh, untrained LSPEModel for 32x32 frames, seeded, in eval mode."""
    return _tiny_model


@pytest.fixture(scope="session")
def train_tiny(tiny_model, tiny_dataset):
    """``train_tiny(root, steps=40, save_every=20, **fields)``: a tiny policy trained under ``root`` on
    ``tiny_dataset()`` with ``tiny_model()`` (any PolicyTrainConfig field can be overridden: the
    learner, the features, ...). Returns root, cfg, result, data and model."""
    from lspe_offline.policy.train import PolicyTrainConfig, train_policy

    def train(root, steps: int = 40, save_every: int = 20, **fields) -> SimpleNamespace:
        model, data = tiny_model(), tiny_dataset()
        model.save(root / "lspe")
        cfg = PolicyTrainConfig(out=root / "run", checkpoint=root / "lspe", steps=steps, batch_size=16,
                                hidden_dim=32, num_samples=4, ddim_steps=3, log_every=10,
                                save_every=save_every, feature_cache_dir=root / "cache", progress=False,
                                device="cpu", **fields)
        result = train_policy(cfg, dataset=data, model=model)
        return SimpleNamespace(root=root, cfg=cfg, result=result, data=data, model=model)

    return train


@pytest.fixture(scope="session")
def same_tensors():
    """``same_tensors(a, b)``: two safetensors files hold the same keys and bit-identical tensors."""
    from safetensors.torch import load_file

    def check(a_file, b_file) -> None:
        import torch

        a, b = load_file(str(a_file)), load_file(str(b_file))
        assert a.keys() == b.keys()
        for key in a:
            assert torch.equal(a[key], b[key]), key

    return check


def _duck_typed(double, real) -> None:
    """Every public attribute of ``double`` is one of ``real``'s (an instance or a dataclass), and
    every method it defines takes the real method's parameters: a subset, in order, with every
    parameter the real one requires. A namespace attribute is checked against the real one's."""
    import dataclasses
    import inspect

    real_names = set(dir(real))
    if dataclasses.is_dataclass(real):
        real_names |= {f.name for f in dataclasses.fields(real)}
    own = {} if type(double) is SimpleNamespace else dict(vars(type(double)))
    names = {n for n in [*vars(double), *own] if not n.startswith("_") or n == "__len__"}
    real_name = real.__name__ if isinstance(real, type) else type(real).__name__
    assert names <= real_names, f"{type(double).__name__} has {sorted(names - real_names)}; {real_name} has not"
    for name in sorted(names):
        mine = own.get(name, getattr(double, name))
        if isinstance(mine, SimpleNamespace) and not isinstance(real, type):
            _duck_typed(mine, getattr(real, name))
        if not inspect.isfunction(mine):
            continue
        theirs = inspect.signature(getattr(real, name)).parameters
        ours = [p for p in inspect.signature(mine).parameters if p != "self"]
        assert ours == [p for p in theirs if p in ours], (name, ours, list(theirs))
        required = [p for p, v in theirs.items() if v.default is inspect.Parameter.empty
                    and v.kind not in (v.VAR_POSITIONAL, v.VAR_KEYWORD) and p != "self"]
        assert set(required) <= set(ours), (name, required, ours)


@pytest.fixture(scope="session")
def duck_typed():
    """``duck_typed(double, real)``: a test double offers nothing the real class lacks (see ``_duck_typed``)."""
    return _duck_typed
