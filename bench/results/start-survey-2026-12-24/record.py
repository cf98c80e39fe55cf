"""Record the planner's inputs (place descriptor, velocity) and the truth in the map's frame over a
survey's turn on the spot, for offline estimators."""
import dataclasses, sys
from pathlib import Path
import numpy as np, torch
sys.path.insert(0, "/work/main/bench")
from oracle_localisation import truth_in_map
from tune_planner import setting
from lspe_offline.benchmark import BenchmarkConfig
from lspe_offline.config import from_dict, load_yaml
from lspe_offline.evaluation.agents import PolicyAgent
from lspe_offline.evaluation.rollout import rollout
from lspe_offline.pipeline import evaluate_config
from lspe_offline.policy.inference import Policy
from lspe_offline.policy.train import PolicyTrainConfig

bench = Path("/work/bench-runs/target-days")
level, seed, episodes, steps, pair_seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
bench_cfg = from_dict(BenchmarkConfig, load_yaml(bench / "config.yaml"), "config.yaml")
root = bench / level / f"seed-{seed}"
train = root / "lspe" / "train"
cfg = from_dict(PolicyTrainConfig, load_yaml(train / "config.yaml"), "config.yaml")
policy_dir = max((train / "policies").glob("step-*"))
policy = Policy.load(policy_dir)
planner = policy.module.planner
in_map, fit = truth_in_map(policy, train, cfg)
for k, v in setting(f"win:w={steps},v=2,g=0,p=100000,l={steps - 1}").items():
    setattr(planner, k, v)
ecfg = dataclasses.replace(evaluate_config(bench_cfg, root, level, seed), policy=str(policy_dir),
                           deploy_day="changed", progress=False, seed=pair_seed + seed, episodes=episodes,
                           max_steps=steps)
log = {}
current = {}
orig = planner.track
def track(z, velocity, memory):
    for i, s in enumerate(current["slots"]):
        log.setdefault(current["ep"][s], []).append((z[i].numpy().copy(), velocity[i].numpy().copy(), current["truth"][s]))
    return orig(z, velocity, memory)
planner.track = track

class Rec:
    def __init__(self):
        self.inner = PolicyAgent(policy, str(policy_dir)); self.name = self.inner.name; self.n = 0; self.ep = {}
    def begin(self, slot, env, info):
        self.inner.begin(slot, env, info); self.ep[slot] = self.n; self.n += 1
    def act(self, slots, images, goals, states, infos):
        current["slots"] = slots; current["ep"] = self.ep
        current["truth"] = {s: in_map(np.asarray(i["pose"], np.float64)) for s, i in zip(slots, infos)}
        return self.inner.act(slots, images, goals, states, infos)
ev = rollout(ecfg, Rec())
z = np.stack([np.stack([a for a, _, _ in log[e]]) for e in sorted(log)])
v = np.stack([np.stack([b for _, b, _ in log[e]]) for e in sorted(log)])
t = np.stack([np.stack([c for _, _, c in log[e]]) for e in sorted(log)])
np.savez(f"/work/diag/survey/rec-{level}-{seed}-{pair_seed}.npz", z=z, v=v, truth=t)
print(z.shape, v.shape, t.shape)
