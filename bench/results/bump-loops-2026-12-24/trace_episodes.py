"""Trace every changed-day episode of one hard building: robot pose, action, people, bumps."""
import argparse, dataclasses, json, sys, pickle
from pathlib import Path
import numpy as np
sys.path.insert(0, "/work/main/bench")

def main():
    from lspe_offline.benchmark import BenchmarkConfig
    from lspe_offline.config import from_dict, load_yaml
    from lspe_offline.evaluation.agents import PolicyAgent
    from lspe_offline.evaluation.rollout import rollout
    from lspe_offline.pipeline import evaluate_config
    from lspe_offline.policy.inference import Policy
    from lspe_offline.policy.train import PolicyTrainConfig
    from lspe_offline.sim import env as sim_env
    from people_blocks import _intended
    ap = argparse.ArgumentParser()
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--level", default="hard")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--oracle", action="store_true")
    ap.add_argument("--tracker", type=json.loads, default=None)
    ap.add_argument("--day", default="changed")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--episodes", type=int, default=50)
    args = ap.parse_args()
    bench_cfg = from_dict(BenchmarkConfig, load_yaml(args.bench / "config.yaml"), "config.yaml")
    root = args.bench / args.level / f"seed-{args.seed}"
    policy_dir = max((root / "lspe" / "train" / "policies").glob("step-*"))
    policy = Policy.load(policy_dir, tracker=args.tracker)
    cfg = dataclasses.replace(evaluate_config(bench_cfg, root, args.level, args.seed),
                              policy=str(policy_dir), deploy_day=args.day, progress=False, episodes=args.episodes)
    traces = {}
    cls = sim_env.NavEnv
    plain_reset, plain_step = cls.reset, cls.step
    def reset(self, *a, **kw):
        out = plain_reset(self, *a, **kw)
        key = (self.layout_seed, tuple(np.round(self.pose[:2], 3)))
        self._tr = traces.setdefault(key, {"pose": [self.pose.copy()], "act": [], "people": [], "coll": [], "pbump": []})
        return out
    def step(self, action):
        before = self.pose.copy()
        out = plain_step(self, action)
        t = self._tr
        t["pose"].append(self.pose.copy()); t["act"].append(np.asarray(action, float).copy())
        t["people"].append(np.array([w.position for w in (self.day.people if self.day else [])]).reshape(-1, 2))
        c = bool(out[-1].get("collision")); t["coll"].append(c)
        pb = False
        if c and self.day is not None and self.day.solid_people:
            saved, self.world._people_xy = self.world._people_xy, np.zeros((0, 2))
            try:
                pb = not self.world.blocked(*_intended(before, action, self.dt))
            finally:
                self.world._people_xy = saved
        t["pbump"].append(pb)
        return out
    cls.reset, cls.step = reset, step
    try:
        if args.oracle:
            from oracle_localisation import TruthAgent, truth_in_map
            train = root / "lspe" / "train"
            in_map, _ = truth_in_map(policy, train, from_dict(PolicyTrainConfig, load_yaml(train / "config.yaml"), "config.yaml"))
            policy.module.planner.gain, policy.module.planner.patience = 0.0, 1e9
            agent = TruthAgent(policy, str(policy_dir), in_map, oracle=True)
        else:
            from oracle_localisation import TruthAgent, truth_in_map
            train = root / "lspe" / "train"
            in_map, _ = truth_in_map(policy, train, from_dict(PolicyTrainConfig, load_yaml(train / "config.yaml"), "config.yaml"))
            agent = TruthAgent(policy, str(policy_dir), in_map, oracle=False)
        ev = rollout(cfg, agent)
    finally:
        cls.reset, cls.step = plain_reset, plain_step
    eps = []
    errs = getattr(agent, "errors", None)
    for k, e in enumerate(ev.episodes):
        t = traces[(e.layout_seed, tuple(np.round(e.poses[0][:2], 3)))]
        eps.append({"index": e.index, "layout_seed": e.layout_seed, "success": bool(e.success), "steps": e.steps,
                    "goal": np.asarray(e.goal), "err": np.asarray(errs[k]) if errs and not args.oracle else None,
                    **{k: np.asarray(v) if k != "people" else v for k, v in t.items()}})
    with open(args.out, "wb") as f:
        pickle.dump({"level": args.level, "seed": args.seed, "episodes": eps}, f)
    print("success", ev.summary["success_rate"], "coll", ev.summary["collision_rate"])

main()
