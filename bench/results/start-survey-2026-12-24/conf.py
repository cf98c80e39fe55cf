import sys
from pathlib import Path
import numpy as np, torch
sys.path.insert(0, "/work/scratch-survey/bench")
from tune_planner import setting
from lspe_offline.policy.inference import Policy
bench = Path("/work/bench-runs/target-days")
for level in ("medium", "hard"):
    train = bench / level / "seed-0" / "lspe" / "train"
    pl = Policy.load(max((train / "policies").glob("step-*"))).module.planner
    rec = np.load(f"/work/diag/survey/rec-{level}-0-1000.npz")
    z, v, truth = (torch.from_numpy(rec[k]).float() for k in ("z", "v", "truth"))
    E, T = z.shape[:2]
    for k, val in setting(f"win:w={T},v=2,g=0,p=100000,l={T-1}").items():
        setattr(pl, k, val)
    with torch.no_grad():
        mem = torch.zeros(E, pl.memory_dim)
        for t in range(T):
            est, mem = pl.track(z[:, t], v[:, t], mem)
        window = mem[:, 7:7 + 4 * T * 2].reshape(E, -1, 4)
        sup = pl.support(window[..., :3], window)  # [E, n]
        total = window[..., 3].sum(1)
        best = sup.max(1).values
        # runner-up: best support among votes farther than 1 m from the consensus
        far = torch.linalg.norm(window[..., :2] - est[:, None, :2], dim=-1) > 1.0
        second = torch.where(far, sup, torch.zeros_like(sup)).max(1).values
    err = torch.linalg.norm(est[:, :2] - truth[:, T - 1, :2], dim=1).numpy()
    share = (best / total).numpy(); ratio = (best / second.clamp_min(1e-6)).numpy()
    order = np.argsort(-ratio)
    print(level)
    for i in order:
        print(f"  err {err[i]:5.2f}  share {share[i]:.2f}  ratio {ratio[i]:6.2f}")
