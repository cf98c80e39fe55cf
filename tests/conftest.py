"""Shared test set-up: nothing reaches for the Hub, rendering is headless, runs are seeded."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("PYGLET_HEADLESS", "true")

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def sim_bag(tmp_path_factory):
    """SimResult of a small easy-level recording (3 runs of at most 20 s, 64x64), made once per session.

    ``sim_bag.path`` is the .mcap file; ``sim_bag.runs`` the ground truth of each run.
    """
    from lspe_offline.sim import SimConfig, simulate

    out = tmp_path_factory.mktemp("sim_bag") / "go2_runs.mcap"
    return simulate(SimConfig(level="easy", runs=3, seed=0, out=out, max_run_seconds=20.0, layouts=1),
                    progress=False)
