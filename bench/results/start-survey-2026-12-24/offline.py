import sys, itertools
from pathlib import Path
import numpy as np, torch
sys.path.insert(0, "/work/scratch-survey/bench")
from tune_planner import setting
from lspe_offline.policy.inference import Policy
from lspe_offline.policy.planner import wrap_angle

bench = Path("/work/bench-runs/target-days")
level, seed = sys.argv[1], int(sys.argv[2])
train = bench / level / f"seed-{seed}" / "lspe" / "train"
policy = Policy.load(max((train / "policies").glob("step-*")))
planner = policy.module.planner
rec = np.load(f"/work/diag/survey/rec-{level}-{seed}-1000.npz")
z, v, truth = (torch.from_numpy(rec[k]).float() for k in ("z", "v", "truth"))
E, T = z.shape[:2]

def errs(est, tr):
    d = np.hypot(*(est[:, :2] - tr[:, :2]).T)
    y = np.abs(np.angle(np.exp(1j * (est[:, 2] - tr[:, 2])))) * 180 / np.pi
    return d, y

def report(name, est, tr):
    d, y = errs(np.asarray(est), np.asarray(tr))
    print(f"{name:40s} med {np.median(d):.2f} m  >1m {100*(d>1).mean():4.0f}%  >0.5m {100*(d>0.5).mean():4.0f}%  yaw med {np.median(y):4.1f}  >10deg {100*(y>10).mean():3.0f}%")

with torch.no_grad():
    for votes, temp in [(2, 0.05), (1, 0.05), (4, 0.05), (8, 0.05), (8, 0.02), (8, 0.1)]:
        for k, val in setting(f"win:w={T},v={votes},g=0,p=100000,l={T-1},t={temp}").items():
            setattr(planner, k, val)
        mem = torch.zeros(E, planner.memory_dim)
        for t in range(T):
            est, mem = planner.track(z[:, t], v[:, t], mem)
        report(f"consensus v={votes} t={temp}", est, truth[:, T - 1])
    # first frame's best match
    report("first frame best match", planner.localise(z[:, 0]), truth[:, 0])
