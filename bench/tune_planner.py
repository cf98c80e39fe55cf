"""Tune the graph learner's localisation on policies a benchmark already trained, on tuning pairs.

Loads the ``lspe`` policies of ``--bench`` (a benchmark output folder such as
``runs/bench-target``), switches the planner's tracking settings in memory and
evaluates each setting on target-protocol pairs drawn with ``--pair-seed``
(another seed than the benchmark's own pairs, so the benchmark's numbers stay
untuned). Prints one line per (level, seed, setting) and a mean per setting.

    python bench/tune_planner.py --bench runs/bench-target --levels medium hard --seeds 0 1
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np

from lspe_offline.benchmark import BenchmarkConfig
from lspe_offline.config import from_dict, load_yaml
from lspe_offline.evaluation.agents import PolicyAgent
from lspe_offline.evaluation.rollout import rollout, write_artifacts
from lspe_offline.pipeline import evaluate_config
from lspe_offline.policy.inference import Policy

SETTINGS = {
    "frame": dict(tracking=False, recover_steps=0),
    "frame_r8": dict(tracking=False, recover_steps=8),
    "track_norecover": dict(tracking=True, gain=0.2, gate=1.0, candidates=8, patience=10, recover_steps=0),
    "track": dict(tracking=True, gain=0.2, gate=1.0, candidates=8, patience=10, recover_steps=8),
    "track_r4": dict(tracking=True, gain=0.2, gate=1.0, candidates=8, patience=10, recover_steps=4),
    "track_r15": dict(tracking=True, gain=0.2, gate=1.0, candidates=8, patience=10, recover_steps=15),
    "track_g0.1": dict(tracking=True, gain=0.1, gate=1.0, candidates=8, patience=10),
    "track_g0.4": dict(tracking=True, gain=0.4, gate=1.0, candidates=8, patience=10),
    "track_gate0.6": dict(tracking=True, gain=0.2, gate=0.6, candidates=8, patience=10),
    "track_p30": dict(tracking=True, gain=0.2, gate=1.0, candidates=8, patience=30),
    "track_p60": dict(tracking=True, gain=0.2, gate=1.0, candidates=8, patience=60),
    "track_p1000": dict(tracking=True, gain=0.2, gate=1.0, candidates=8, patience=1000),
    "track_c32": dict(tracking=True, gain=0.2, gate=1.0, candidates=32, patience=10),
    "track_c32_p30": dict(tracking=True, gain=0.2, gate=1.0, candidates=32, patience=30),
    "track_c128_p30": dict(tracking=True, gain=0.2, gate=1.0, candidates=128, patience=30),
}
WINDOW_KEYS = {"w": "window", "v": "votes", "t": "vote_temperature", "p": "patience",
               "c": "candidates", "g": "gain", "s": "switch"}
"""Short names of a ``win:`` setting's parameters (the planner's attributes)."""


def setting(name: str) -> dict:
    """A named setting of :data:`SETTINGS`, or the tracker with a window of hypotheses spelt
    ``win:w=60,v=8,p=10,g=0.2,s=0`` (defaults: window 30, 8 votes, temperature 0.05, patience 10, gain
    0.2, no switch)."""
    if name in SETTINGS:
        return SETTINGS[name]
    if not name.startswith("win"):
        raise SystemExit(f"unknown setting {name!r}: one of {', '.join(SETTINGS)} or win:key=value,...")
    out = dict(SETTINGS["track"], window=30, votes=8, vote_temperature=0.05)
    for item in filter(None, name[4:].split(",")):
        key, value = item.split("=")
        out[WINDOW_KEYS[key]] = int(value) if key in ("w", "v", "p", "c") else float(value)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bench", default="runs/bench-target")
    ap.add_argument("--method", default="lspe")
    ap.add_argument("--levels", nargs="+", default=["medium", "hard"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--settings", nargs="+", default=["frame", "track"])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--pair-seed", type=int, default=1000)
    ap.add_argument("--deploy-day", default="same", choices=["same", "changed"])
    ap.add_argument("--out", default=None, help="append JSON lines here")
    ap.add_argument("--artifacts", default=None, help="write each evaluation's metrics and pictures under here")
    args = ap.parse_args()
    bench_cfg = from_dict(BenchmarkConfig, load_yaml(Path(args.bench) / "config.yaml"), "config.yaml")
    scores: dict[str, list[float]] = {name: [] for name in args.settings}
    for level, seed in itertools.product(args.levels, args.seeds):
        root = Path(args.bench) / level / f"seed-{seed}"
        steps = sorted((root / args.method / "train" / "policies").glob("step-*"))
        policy_dir = steps[-1] if steps else root / args.method / "train" / "policy"
        policy = Policy.load(policy_dir)
        for name in args.settings:
            planner = policy.module.planner
            for key, value in setting(name).items():
                setattr(planner, key, value)
            planner.dt = 0.1
            planner.candidates = min(planner.candidates, len(planner.bank))
            # The benchmark's own evaluation (odometry, appearance, step limits), on tuning pairs.
            cfg = dataclasses.replace(evaluate_config(bench_cfg, root, level, seed), policy=str(policy_dir),
                                      episodes=args.episodes, seed=args.pair_seed + seed,
                                      deploy_day=args.deploy_day, progress=False, threads=1)
            ev = rollout(cfg, PolicyAgent(policy, str(policy_dir)))
            if args.artifacts:
                cfg.out = str(Path(args.artifacts) / f"{level}-{seed}-{name}")
                write_artifacts(cfg, ev, str(policy_dir))
            s = ev.summary
            scores[name].append(s["success_rate"])
            line = {"level": level, "seed": seed, "setting": name, "deploy_day": args.deploy_day, "success": s["success_rate"],
                    "spl": s["spl"], "collision_rate": s["collision_rate"]}
            print(json.dumps(line), flush=True)
            if args.out:
                with open(args.out, "a") as f:
                    f.write(json.dumps(line) + "\n")
    for name, v in scores.items():
        print(f"RESULT {name} success={100 * np.mean(v):.1f}% over {len(v)} (level, seed)")


if __name__ == "__main__":
    main()
