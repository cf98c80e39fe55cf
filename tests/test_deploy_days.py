"""A changed deployment day in the pipeline: the changed-day row is its same-day row's policy on another day."""

from __future__ import annotations

import json
from pathlib import Path

from lspe_offline import pipeline
from lspe_offline.checkpoint import read_json
from lspe_offline.config import load_yaml

REPO = Path(__file__).resolve().parents[1]
TINY = dict(protocol="target", learner="graph", odometry="go2", odometry_origin="run", appearance="varied",
            image_norm="per_image", augment_color=0.3, runs=3, max_run_seconds=10, image_size=32,
            pretrain_steps=8, pretrain_batch_size=8, bonus_steps=8, num_samples=2, ddim_steps=2,
            policy_steps=40, policy_batch_size=64, eval_episodes=2, eval_max_steps=120, num_envs=2,
            progress=False, level="easy", seed=0)


def test_a_changed_day_row_evaluates_its_same_day_rows_policy_and_a_pixel_bank_trains_its_own(tmp_path):
    cfg = pipeline.PipelineConfig(**TINY, out=tmp_path)
    result = pipeline.run_methods(cfg, ["lspe", "lspe_changed", "pixel_bank"], tmp_path)
    rows = result["methods"]
    assert rows["lspe"]["summary"]["deploy_day"] == "same" and rows["lspe_changed"]["summary"]["deploy_day"] == "changed"
    assert rows["lspe_changed"]["summary"]["appearance"] == "varied"
    assert rows["lspe_changed"]["policy"] == rows["lspe"]["policy"]
    # No second relabelling or training: the changed-day row has an evaluation folder alone.
    assert sorted(p.name for p in (tmp_path / "lspe_changed").iterdir()) == ["evaluate"]
    same = read_json(tmp_path / "lspe" / "evaluate" / "done.json")["key"]["evaluate"]
    changed = read_json(tmp_path / "lspe_changed" / "evaluate" / "done.json")["key"]["evaluate"]
    assert changed["deploy_day"] == "changed" and "deploy_day" not in same  # same is the default
    assert same["appearance"] == changed["appearance"] == "varied"
    # The encoder saw each frame standardised and relit; the pixel bank is the planner's own.
    pre = read_json(tmp_path / "pretrain-lspe" / "done.json")["key"]["pretrain"]
    assert pre["image_norm"] == "per_image" and pre["augment_color"] == 0.3
    planner = json.loads((Path(rows["pixel_bank"]["policy"]) / "config.json").read_text())["planner"]
    assert planner["descriptor"] == "pixels"
    sim = read_json(tmp_path / "sim" / "done.json")["key"]["sim"]
    assert sim["appearance"] == "varied"


def test_the_days_config_lists_every_row_with_its_changed_day_twin():
    cfg = load_yaml(REPO / "bench" / "configs" / "target-days.yaml")
    assert cfg["appearance"] == "varied" and cfg["odometry"] == "go2"
    for name in cfg["methods"]:
        method = pipeline.METHODS[name]
        if method.deploy_day == "changed":
            assert method.trains_as in cfg["methods"]
            twin = pipeline.METHODS[method.trains_as]
            assert (twin.encoder, twin.bonus, twin.place_descriptor) == (method.encoder, method.bonus,
                                                                          method.place_descriptor)
    changed = [n for n in cfg["methods"] if pipeline.METHODS[n].deploy_day == "changed"]
    assert len(changed) * 2 == len(cfg["methods"])
