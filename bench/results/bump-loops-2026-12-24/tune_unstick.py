"""Success of hard policies on tuning pairs (seed 1000+s) under tracker settings."""
import argparse, dataclasses, json, sys, time
from pathlib import Path
def main():
    from lspe_offline.benchmark import BenchmarkConfig
    from lspe_offline.config import from_dict, load_yaml
    from lspe_offline.evaluation.agents import PolicyAgent
    from lspe_offline.evaluation.rollout import rollout
    from lspe_offline.pipeline import evaluate_config
    from lspe_offline.policy.inference import Policy
    ap = argparse.ArgumentParser()
    ap.add_argument("--bench", type=Path, default=Path("/work/bench-runs/target-days"))
    ap.add_argument("--level", default="hard")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--days", nargs="+", default=["changed"])
    ap.add_argument("--settings", nargs="+", type=json.loads, required=True)
    ap.add_argument("--pair-seed", type=int, default=1000, help="-1: the benchmark's pairs")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    bench_cfg = from_dict(BenchmarkConfig, load_yaml(a.bench / "config.yaml"), "config.yaml")
    for s in a.seeds:
        root = a.bench / a.level / f"seed-{s}"
        pol = max((root / "lspe" / "train" / "policies").glob("step-*"))
        for day in a.days:
            for st in a.settings:
                t = time.time()
                cfg = evaluate_config(bench_cfg, root, a.level, s)
                cfg = dataclasses.replace(cfg, policy=str(pol), deploy_day=day, progress=False,
                                          seed=cfg.seed if a.pair_seed < 0 else a.pair_seed + s)
                st = dict(st); jump = st.pop("jump", True); escape = st.pop("escape", 0)
                policy = Policy.load(pol, tracker=st)
                policy.module.planner.unstick_jump, policy.module.planner.unstick_escape = bool(jump), int(escape)
                ev = rollout(cfg, PolicyAgent(policy, str(pol)))
                st = {**st, "jump": jump, "escape": escape}
                line = {"level": a.level, "seed": s, "day": day, "setting": st, "pair_seed": a.pair_seed,
                        "success": ev.summary["success_rate"], "collision_rate": round(ev.summary["collision_rate"], 4),
                        "ok": [int(e.success) for e in ev.episodes], "s": round(time.time() - t)}
                print(json.dumps(line), flush=True)
                if a.out:
                    with open(a.out, "a") as f: f.write(json.dumps(line) + "\n")
main()
