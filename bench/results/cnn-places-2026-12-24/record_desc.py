"""Scratch: record driven steps with each step's place descriptor (unit rows) for sequence scoring."""
import dataclasses, json, sys
from pathlib import Path
import numpy as np, torch
sys.path.insert(0, "/work/main/bench")
from oracle_localisation import building_args, buildings, truth_in_map
from localisation_replay import Recorder
from lspe_offline.policy.planner import unit_rows

class DescRecorder(Recorder):
    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        inner = self.planner.similarity
        self.zs = []
        def spy(z):
            self.zs.append(unit_rows(z.float(), self.planner.feature_mean, self.planner.feature_std))
            return inner(z)
        self.planner.similarity = spy
        inner_pd = self.planner.place_descriptor
        self.obs = []
        def spy_pd(obs, z):
            self.obs.append(obs.detach().clone())
            return inner_pd(obs, z)
        self.planner.place_descriptor = spy_pd
    def begin(self, slot, env, info):
        super().begin(slot, env, info)
        self.current[slot]["desc"] = []; self.current[slot]["obs"] = []
    def act(self, slots, images, goals, states, infos):
        self.zs.clear(); self.obs.clear()
        out = super().act(slots, images, goals, states, infos)
        d = self.zs[-1]; ob = self.obs[-1]
        if ob.dtype != torch.uint8:
            ob = (ob.float() * (255.0 if float(ob.max()) <= 1.0 else 1.0)).round().clamp(0, 255).to(torch.uint8)
        for row, s in enumerate(slots):
            self.current[s]["desc"].append(d[row].numpy().astype(np.float16))
            self.current[s]["obs"].append(ob[row].numpy())
        return out

def main():
    from lspe_offline.benchmark import BenchmarkConfig
    from lspe_offline.config import from_dict, load_yaml
    from lspe_offline.evaluation.rollout import rollout
    from lspe_offline.pipeline import evaluate_config
    from lspe_offline.policy.inference import Policy
    ap = building_args("record")
    ap.add_argument("--rec", type=Path, required=True)
    args = ap.parse_args()
    bench_cfg = from_dict(BenchmarkConfig, load_yaml(args.bench / "config.yaml"), "config.yaml")
    args.rec.mkdir(parents=True, exist_ok=True)
    for level, seed, root, train, policy_dir, cfg in buildings(args):
        policy = Policy.load(policy_dir)
        in_map, _ = truth_in_map(policy, train, cfg)
        ecfg = dataclasses.replace(evaluate_config(bench_cfg, root, level, seed), policy=str(policy_dir),
                                   deploy_day=args.day, progress=False)
        if args.pair_seed is not None:
            ecfg = dataclasses.replace(ecfg, seed=args.pair_seed + seed)
        agent = DescRecorder(policy, str(policy_dir), in_map, 64)
        ev = rollout(ecfg, agent)
        arrays = {}
        for i, ep in enumerate(agent.episodes):
            for key, rows in ep.items():
                arrays[f"{i}/{key}"] = np.stack(rows)
        arrays["success"] = np.asarray([e.success for e in ev.episodes], bool)
        np.savez_compressed(args.rec / f"{level}-{seed}-{args.day}.npz", **arrays)
        print(json.dumps({"level": level, "seed": seed, "success": ev.summary["success_rate"]}), flush=True)

main()
