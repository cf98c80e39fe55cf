"""Scratch: record driven steps with each step's place descriptor (unit rows) for sequence scoring."""
import sys
from pathlib import Path
import numpy as np, torch
sys.path.insert(0, "/work/main/bench")
from oracle_localisation import building_args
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
    """bench/localisation_replay.py's record, its recorder keeping the descriptors and frames too."""
    import localisation_replay
    ap = building_args("record")
    ap.add_argument("--rec", type=Path, required=True)
    args = ap.parse_args()
    args.keep = 64
    localisation_replay.Recorder = DescRecorder
    localisation_replay.record(args)

main()
