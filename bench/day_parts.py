"""Diagnostic (issue #22): what part of a changed deployment day costs a trained policy its success?

Evaluates a finished benchmark's ``lspe`` policy of one (level, seed) on the benchmark's own pairs on
changed days (``evaluate --deploy-day changed``) with one part of the day taken out:

- ``as-is``: the changed day as the benchmark has it;
- ``no-people``: nobody walking;
- ``people-step-aside``: the people walk but make way for the robot, as on a recorded day (seen, never
  in the way);
- ``boxes-in-place``: the boxes where the layout has them;
- ``default-light``: MiniWorld's default light instead of the darker or brighter one;
- ``people-unseen``: the people walk, wait and block as on the changed day, but the camera does not
  see them (what they cost as obstacles alone, not as something in view).

``--tracker '{"window": 240, "votes": 2}'`` drives with other tracker settings than the policy
folder's (``evaluate --tracker``). ``--oracle`` hands the policy's tracker the true pose every step (bench/oracle_localisation.py's
oracle), so that what is left is the actor's and the map's.

    python bench/day_parts.py --bench runs/bench-target-days --level medium --seed 0 \\
        --parts as-is no-people people-step-aside boxes-in-place
    python bench/day_parts.py --bench runs/bench-target-days --level hard --seed 0 --oracle \\
        --parts as-is people-unseen no-people

``--patience S`` gives the people another patience than today's (seconds a person waits for the robot
before turning back; ``inf``: never, as before 2026-12-24).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

PARTS = ("as-is", "no-people", "people-step-aside", "boxes-in-place", "default-light", "people-unseen")


def people_unseen(render_at):
    """``LayoutWorld.render_at`` that draws the frame with the day's people out of sight (they stay
    where they are for the collisions)."""
    import numpy as np

    def render(world, pose):
        parts = [(e, e.pos) for person in world._people for e in person]
        for e, _ in parts:
            e.pos = np.array([0.0, -100.0, 0.0])  # below the floor, as place_people hides one
        try:
            return render_at(world, pose)
        finally:
            for e, pos in parts:
                e.pos = pos

    return render


def main() -> None:
    from lspe_offline.benchmark import BenchmarkConfig
    from lspe_offline.config import from_dict, load_yaml
    from lspe_offline.evaluation.agents import PolicyAgent
    from lspe_offline.evaluation.rollout import rollout
    from lspe_offline.pipeline import evaluate_config
    from lspe_offline.policy.inference import Policy
    from lspe_offline.policy.train import PolicyTrainConfig
    from lspe_offline.sim import appearance
    from lspe_offline.sim.world import LayoutWorld

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--level", default="medium")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--parts", nargs="+", default=list(PARTS), choices=PARTS)
    ap.add_argument("--patience", type=float, default=appearance.PATIENCE,
                    help="seconds a person waits for the robot before turning back (inf: never)")
    ap.add_argument("--oracle", action="store_true", help="the true pose every step instead of the tracker's")
    ap.add_argument("--tracker", type=json.loads, default=None,
                    help='tracker settings in place of the policy folder\'s, as evaluate --tracker: \'{"window": 240}\'')
    args = ap.parse_args()
    if args.oracle and (args.tracker or {}).get("window"):
        raise SystemExit("--oracle hands the pose to the plain tracker: drop --tracker's window")
    appearance.PATIENCE = args.patience  # Walker.advance reads the module's value at each step
    bench_cfg = from_dict(BenchmarkConfig, load_yaml(args.bench / "config.yaml"), "config.yaml")
    root = args.bench / args.level / f"seed-{args.seed}"
    policy_dir = max((root / "lspe" / "train" / "policies").glob("step-*"))
    changed_day, render_at = appearance.deployment_day, LayoutWorld.render_at
    policy = Policy.load(policy_dir, tracker=args.tracker)  # one policy and map fit serve every part
    cfg = dataclasses.replace(evaluate_config(bench_cfg, root, args.level, args.seed),
                              policy=str(policy_dir), deploy_day="changed", progress=False)
    if args.oracle:
        from oracle_localisation import TruthAgent, truth_in_map

        train = root / "lspe" / "train"
        in_map, _ = truth_in_map(policy, train, from_dict(PolicyTrainConfig, load_yaml(train / "config.yaml"),
                                                          "config.yaml"))
        policy.module.planner.gain, policy.module.planner.patience = 0.0, 1e9
    for part in args.parts:
        def day(layout, rng, start, goal, seed, darker, part=part):
            d = changed_day(layout, rng, start, goal, seed, darker)  # the same draws whatever is taken out
            if part == "no-people":
                return dataclasses.replace(d, people=[])
            if part == "people-step-aside":
                return dataclasses.replace(d, solid_people=False)
            if part == "boxes-in-place":
                return dataclasses.replace(d, boxes=None)
            if part == "default-light":
                return dataclasses.replace(d, light=appearance.Light())
            return d

        appearance.deployment_day = day  # the evaluation imports it when it draws each episode's day
        if part == "people-unseen":
            LayoutWorld.render_at = people_unseen(render_at)
        try:
            agent = (TruthAgent(policy, str(policy_dir), in_map, oracle=True) if args.oracle
                     else PolicyAgent(policy, str(policy_dir)))
            summary = rollout(cfg, agent).summary
        finally:
            appearance.deployment_day = changed_day
            LayoutWorld.render_at = render_at
        print(json.dumps({"level": args.level, "seed": args.seed, "part": part, "patience_s": args.patience,
                          "oracle": args.oracle, "tracker": args.tracker, "success": summary["success_rate"],
                          "collision_rate": summary["collision_rate"]}), flush=True)


if __name__ == "__main__":
    main()
