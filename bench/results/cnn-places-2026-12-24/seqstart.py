"""Scratch: the survey turn's start estimate by full-similarity sequence scoring."""
import argparse, json, math, sys
from pathlib import Path
import numpy as np, torch
import torch.nn.functional as F
from lspe_offline.se2 import compose, inverse, wrap
from seqgrid import Grid, dr
from lspe_offline.policy.planner import unit_rows

ap = argparse.ArgumentParser()
ap.add_argument("--bench", type=Path, default=Path("/work/bench-runs/target-days"))
ap.add_argument("--level", default="medium"); ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--every", type=int, default=3)
ap.add_argument("--cell", type=float, default=0.25)
ap.add_argument("--pool", type=int, default=2)
ap.add_argument("--bins", type=int, default=16)
ap.add_argument("--hpool", type=int, default=1)
ap.add_argument("--top", type=int, default=8)
ap.add_argument("--empty", type=float, default=0.0)
ap.add_argument("--refine", type=int, default=2)
ap.add_argument("--steps", type=int, default=64)
args = ap.parse_args()
from lspe_offline.policy.inference import Policy
pdir = max((args.bench / args.level / f"seed-{args.seed}" / "lspe" / "train" / "policies").glob("step-*"))
planner = Policy.load(pdir).module.planner
bank = planner.bank.float(); bpose = planner.bank_pose.double().numpy()
rec = np.load(f"/work/diag/survey/rec-{args.level}-{args.seed}-1000.npz")
Z, V, TR = rec["z"], rec["v"].astype(np.float64), rec["truth"]
grid = Grid(bank, bpose, args.cell, args.pool, args.bins, args.hpool, args.empty)
grids, lookup = grid.grids, grid.lookup

perts = [np.array([[dx, dy, dh] for dx in (-r, 0, r) for dy in (-r, 0, r) for dh in np.deg2rad([-a, -a/2, 0, a/2, a])])
         for r, a in [(0.3, 16), (0.15, 8), (0.08, 4), (0.04, 2)]]
res = []
for e in range(len(Z)):
    T = args.steps
    desc = unit_rows(torch.from_numpy(Z[e, :T]).float(), planner.feature_mean, planner.feature_std)
    o = dr(V[e, :T]); t = T - 1
    kf = np.arange(t, -1, -args.every)[::-1].copy()
    G = grids(desc[kf]); top = (desc[kf] @ bank.T).topk(args.top, dim=1).indices.numpy()
    rel = np.stack([compose(inverse(o[t]), o[k]) for k in kf])
    hyp = np.concatenate([compose(bpose[top[m]], compose(inverse(o[k]), o[t])[None]) for m, k in enumerate(kf)])
    def score(h):
        q = compose(h[:, None, :], rel[None])
        return np.mean(np.stack([lookup(G[n], q[:, n]) for n in range(len(kf))], 1), 1)
    sc = score(hyp)
    for p in perts[:args.refine + 1]:
        best = hyp[np.argsort(-sc)[:5]]
        cand = compose(best[:, None], p[None]).reshape(-1, 3)
        hyp = np.concatenate([hyp, cand]); sc = np.concatenate([sc, score(cand)])
    est = hyp[np.argmax(sc)]; tr = TR[e, t]
    tsc = score(compose(tr[None], perts[-1])).max()
    res.append((np.hypot(*(est[:2] - tr[:2])), abs(wrap(est[2] - tr[2])), sc.max(), tsc,
                np.hypot(*(bpose[top[-1, 0], :2] - tr[:2]))))
r = np.array(res)
print(json.dumps({**{k: v for k, v in vars(args).items() if k != "bench"},
       "median_m": round(float(np.median(r[:, 0])), 2), "off_share": round(float(np.mean(r[:, 0] > 1)), 2),
       "within_0.3": round(float(np.mean(r[:, 0] < 0.3)), 2),
       "heading_median_deg": round(float(np.degrees(np.median(r[:, 1]))), 1),
       "truth_better_when_off": round(float(np.mean((r[:, 3] > r[:, 2])[r[:, 0] > 1])), 2) if (r[:, 0] > 1).any() else None,
       "first_frame_off": round(float(np.mean(r[:, 4] > 1)), 2)}))
