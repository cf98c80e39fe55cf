"""Scratch: precision of the best match against its distinctiveness (ratio-test margin)."""
import sys, numpy as np
sys.path.insert(0, "/work/main/bench")
from pathlib import Path
from lspe_offline.policy.inference import Policy
rec_dir = sys.argv[1]
for level in sys.argv[2:]:
    train = Path(f"/work/bench-runs/target-days/{level}/seed-0/lspe/train")
    pl = Policy.load(max((train / "policies").glob("step-*"))).module.planner
    bp = pl.bank_pose.numpy().astype(np.float64)
    rec = np.load(f"{rec_dir}/{level}-0-changed.npz")
    n = len({k.split('/')[0] for k in rec.files if '/' in k})
    M, E, S, Y = [], [], [], []
    for i in range(n):
        idx, sim, tr, v = rec[f"{i}/index"], rec[f"{i}/sim"], rec[f"{i}/truth"], rec[f"{i}/velocity"]
        p = bp[idx]  # [T,64,3]
        d = np.hypot(p[..., 0] - p[:, :1, 0], p[..., 1] - p[:, :1, 1])
        far = d > 1.5
        s_far = np.where(far, sim, -np.inf).max(1)
        s_far = np.where(np.isfinite(s_far), s_far, sim[:, -1])
        M.append(sim[:, 0] - s_far)
        E.append(np.hypot(*(p[:, 0, :2] - tr[:, :2]).T))
        Y.append(np.abs((p[:, 0, 2] - tr[:, 2] + np.pi) % (2 * np.pi) - np.pi))
        S.append(sim[:, 0])
    M, E, S, Y = map(np.concatenate, (M, E, S, Y))
    right = (E < 1) & (Y < np.pi / 4)
    print(level, rec_dir.split('/')[-1], "steps", len(M), "top1 right %.3f" % right.mean(), "sim range", np.percentile(S, [5, 50, 95]).round(3), "margin pct", np.percentile(M, [50, 90, 99]).round(3))
    for q in (0.5, 0.7, 0.8, 0.9, 0.95, 0.98):
        t = np.quantile(M, q)
        sel = M >= t
        print("   margin >= %.4f (top %.0f%% of steps): precision %.3f, median err %.2f" % (t, 100 * (1 - q), right[sel].mean(), np.median(E[sel])))
    for q in (0.5, 0.8, 0.9, 0.95):
        t = np.quantile(S, q); sel = S >= t
        print("   sim >= %.4f (top %.0f%%): precision %.3f" % (t, 100 * (1 - q), right[sel].mean()))
