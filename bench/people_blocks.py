"""Diagnostic (issue #22): how do people on a changed deployment day make a trained policy fail?

Evaluates a finished benchmark's ``lspe`` policy of one (level, seed) on changed days (``--deploy-day
changed``) and traces, for every episode, how near the nearest person came and how often the robot ran
into one: the steps spent within 1 m of a person, the bumps into a person (the robot's move blocked
where the same move without people would not be), the longest stretch within 1 m of one, and whether
the episode ended beside a person. One JSON line per episode, then a summary of the failures.

    python bench/people_blocks.py --bench runs/bench-target-days --level medium --seed 0 \\
        --pair-seed 1000 --out people-medium-0.jsonl

``--pair-seed`` other than the benchmark's own seed draws tuning pairs (and their days).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

NEAR = 1.0
"""Centre distance (m) from a person counted as *near* one."""


def main() -> None:
    from lspe_offline.benchmark import BenchmarkConfig
    from lspe_offline.config import from_dict, load_yaml
    from lspe_offline.evaluation.agents import PolicyAgent
    from lspe_offline.evaluation.rollout import rollout
    from lspe_offline.pipeline import evaluate_config
    from lspe_offline.policy.inference import Policy
    from lspe_offline.sim import env as sim_env

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--level", default="medium")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--method", default="lspe")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--pair-seed", type=int, default=None, help="pairs' seed (default: the benchmark's)")
    ap.add_argument("--out", type=Path, default=None, help="append the JSON lines here")
    args = ap.parse_args()
    bench_cfg = from_dict(BenchmarkConfig, load_yaml(args.bench / "config.yaml"), "config.yaml")
    root = args.bench / args.level / f"seed-{args.seed}"
    policy_dir = max((root / args.method / "train" / "policies").glob("step-*"))

    traces: dict[tuple, dict] = {}
    env_cls = sim_env.NavEnv
    plain_reset, plain_step = env_cls.reset, env_cls.step

    def reset(self, *a, **kw):
        out = plain_reset(self, *a, **kw)
        start = tuple(np.round(self.pose[:2], 3))
        self._trace = traces.setdefault((self.layout_seed, start), {"near": [], "person_bumps": 0})
        return out

    def step(self, action):
        before = self.pose.copy()
        out = plain_step(self, action)
        people = [w.position for w in (self.day.people if self.day is not None else [])]
        d = min((float(np.linalg.norm(p - self.pose[:2])) for p in people), default=np.inf)
        self._trace["near"].append(d)
        if out[-1].get("collision") and self.day is not None and self.day.solid_people:
            # Blocked by a person: the same move is free once the people are out of the building.
            saved, self.world._people_xy = self.world._people_xy, np.zeros((0, 2))
            try:
                free = not self.world.blocked(*_intended(before, action, self.dt))
            finally:
                self.world._people_xy = saved
            self._trace["person_bumps"] += int(free)
        return out

    env_cls.reset, env_cls.step = reset, step
    try:
        cfg = evaluate_config(bench_cfg, root, args.level, args.seed)
        cfg = dataclasses.replace(cfg, policy=str(policy_dir), deploy_day="changed", progress=False,
                                  episodes=args.episodes,
                                  seed=cfg.seed if args.pair_seed is None else args.pair_seed + args.seed)
        policy = Policy.load(policy_dir)
        ev = rollout(cfg, PolicyAgent(policy, str(policy_dir)))
    finally:
        env_cls.reset, env_cls.step = plain_reset, plain_step

    lines = []
    for e in ev.episodes:
        t = traces.get((e.layout_seed, tuple(np.round(e.poses[0][:2], 3))), {"near": [], "person_bumps": 0})
        near = np.asarray(t["near"]) < NEAR
        longest, run = 0, 0
        for flag in near:
            run = run + 1 if flag else 0
            longest = max(longest, run)
        lines.append({"level": args.level, "seed": args.seed, "episode": e.index, "success": bool(e.success),
                      "steps": e.steps, "max_steps": e.max_steps, "collisions": e.collisions,
                      "person_bumps": t["person_bumps"], "near_steps": int(near.sum()),
                      "longest_near": longest, "ended_near": bool(len(near) and near[-1]),
                      "goal_left_m": round(float(np.linalg.norm(e.poses[-1][:2] - e.goal)), 2)})
    for line in lines:
        print(json.dumps(line), flush=True)
    if args.out:
        with open(args.out, "a") as f:
            f.writelines(json.dumps(line) + "\n" for line in lines)
    fails = [x for x in lines if not x["success"]]
    wins = [x for x in lines if x["success"]]
    for name, group in (("failed", fails), ("succeeded", wins)):
        if group:
            print(f"RESULT {name} {len(group)}: near a person {np.mean([x['near_steps'] / max(x['steps'], 1) for x in group]):.0%}"
                  f" of steps, person bumps {np.mean([x['person_bumps'] for x in group]):.1f},"
                  f" longest near {np.mean([x['longest_near'] for x in group]):.0f} steps,"
                  f" ended near one {np.mean([x['ended_near'] for x in group]):.0%}")


def _intended(pose: np.ndarray, action, dt: float) -> tuple[float, float]:
    """Where the robot's centre would be after ``action`` for ``dt`` s from ``pose``."""
    from lspe_offline.sim.world import clip_command, unicycle

    return tuple(unicycle(pose, clip_command(np.asarray(action, dtype=np.float64).reshape(2)), dt)[:2])


if __name__ == "__main__":
    main()
