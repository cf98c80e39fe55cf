import sys
from pathlib import Path
import numpy as np, torch
sys.path.insert(0, "/work/main/bench")
from tune_planner import setting
from lspe_offline.policy.inference import Policy
bench = Path("/work/bench-runs/target-days")
level, seed = sys.argv[1], int(sys.argv[2])
train = bench / level / f"seed-{seed}" / "lspe" / "train"
policy = Policy.load(max((train / "policies").glob("step-*")))
pl = policy.module.planner
rec = np.load(f"/work/diag/survey/rec-{level}-{seed}-1000.npz")
z, v, truth = (torch.from_numpy(rec[k]).float() for k in ("z", "v", "truth"))
E, T = z.shape[:2]
for k, val in setting(f"win:w={T},v=2,g=0,p=100000,l={T-1}").items():
    setattr(pl, k, val)
with torch.no_grad():
    mem = torch.zeros(E, pl.memory_dim)
    for t in range(T):
        est, mem = pl.track(z[:, t], v[:, t], mem)
tr = truth[:, T-1]
d = torch.linalg.norm(est[:, :2] - tr[:, :2], dim=1)
near = torch.cdist(tr[:, :2], pl.bank_pose[:, :2]).min(1).values
# best possible: among all frames' top-64 matches, the closest to truth
S = torch.stack([pl.similarity(z[e]) for e in range(E)])
rank_true = []
for e in range(E):
    close = (torch.linalg.norm(pl.bank_pose[:, :2] - tr[e, :2], dim=1) < 0.5)
    best_true = S[e][:, close].max(1).values if close.any() else torch.full((T,), -1.0)
    rank_true.append(float((S[e] > best_true[:, None]).sum(1).float().median()))
for e in range(E):
    print(f"{d[e]:5.2f}  nearest bank {near[e]:4.2f}  median rank of true place {rank_true[e]:6.0f}")
