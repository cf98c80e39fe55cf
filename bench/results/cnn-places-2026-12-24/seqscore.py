"""Scratch: sequence map-matching localisation, offline on recorded driven steps with descriptors.

Hypothesis P for the current pose; the last keyframes' DR poses relative to now put each keyframe at
P ⊕ R_k; its score there is the best standardised similarity of its descriptor to bank frames near
that pose (a grid, max-pooled). Score(P) = mean over keyframes. Reports steps > 1 m off."""
import argparse, json, math, sys
from pathlib import Path
import numpy as np, torch
import torch.nn.functional as F
sys.path.insert(0, "/work/main/bench")
from lspe_offline.se2 import compose, inverse, wrap
from seqgrid import Grid, dr

ap = argparse.ArgumentParser()
ap.add_argument("--bench", type=Path, default=Path("/work/bench-runs/target-days"))
ap.add_argument("--rec", type=Path, default=Path("/work/diag/seq/rec"))
ap.add_argument("--name", default="medium-0-changed")
ap.add_argument("--every", type=int, default=5)
ap.add_argument("--horizon", type=int, default=120)
ap.add_argument("--cell", type=float, default=0.25)
ap.add_argument("--pool", type=int, default=2, help="cells either side")
ap.add_argument("--bins", type=int, default=16)
ap.add_argument("--hpool", type=int, default=1)
ap.add_argument("--top", type=int, default=8)
ap.add_argument("--empty", type=float, default=0.0)
ap.add_argument("--refine", type=int, default=1)
ap.add_argument("--episodes", type=int, default=50)
ap.add_argument("--margin", type=float, default=-1.0, help="<0: always the best")
ap.add_argument("--small", type=int, default=1)
ap.add_argument("--start", default="", help="truth or offset:R:DEG (local refinement only, no global hypotheses)")
ap.add_argument("--sr", type=float, default=0.05); ap.add_argument("--sa", type=float, default=2.0)
ap.add_argument("--wmove", type=float, default=1.0, help="weight of keyframes not driving straight")
ap.add_argument("--wmax", type=float, default=0.0, help="weight by (grid max - this), 0 off")
args = ap.parse_args()

level, seed, day = args.name.split("-")
from lspe_offline.policy.inference import Policy
pdir = max((args.bench / level / f"seed-{seed}" / "lspe" / "train" / "policies").glob("step-*"))
planner = Policy.load(pdir).module.planner
bank = planner.bank.float()
bpose = planner.bank_pose.double().numpy()
rec = np.load(args.rec / f"{args.name}.npz")
n_ep = len({k.split("/")[0] for k in rec.files if "/" in k})

grid = Grid(bank, bpose, args.cell, args.pool, args.bins, args.hpool, args.empty)
grids, lookup = grid.grids, grid.lookup

pert = np.array([[dx, dy, dh] for dx in (-0.2, 0, 0.2) for dy in (-0.2, 0, 0.2)
                 for dh in np.deg2rad([-10, -5, 0, 5, 10])])
small = np.array([[dx, dy, dh] for dx in (-args.sr, 0, args.sr) for dy in (-args.sr, 0, args.sr) for dh in np.deg2rad([-args.sa, 0, args.sa])])
rng = np.random.default_rng(0)
errs, errs_top1, succ, tt, truth_better, gaps = [], [], [], [], [], []
for i in range(min(n_ep, args.episodes)):
    desc = torch.from_numpy(rec[f"{i}/desc"].astype(np.float32))
    vel = rec[f"{i}/velocity"].astype(np.float64)
    truth = rec[f"{i}/truth"]
    T = len(vel)
    o = dr(vel)
    kf = np.arange(0, T, args.every)
    G = grids(desc[kf])
    vk = vel[kf]
    W = np.where((vk[:, 0] >= 0.15) & (np.abs(vk[:, 1]) < 0.4), 1.0, args.wmove)
    if args.wmax > 0:
        W = W * np.clip(G.flatten(1).max(1).values.numpy() - args.wmax, 0.05, None)
    top = (desc[kf].float() @ bank.T).topk(args.top, dim=1).indices.numpy()
    prev = None
    for j, t in enumerate(kf):
        ks = [m for m in range(j + 1) if t - kf[m] <= args.horizon]
        rel = np.stack([compose(inverse(o[t]), o[kf[m]]) for m in ks])  # keyframe in the frame of now
        # hypotheses: each keyframe's top matches carried to now
        hyp = [compose(bpose[top[m]], compose(inverse(o[kf[m]]), o[t])[None]) for m in ks[-10:]]
        if prev is not None:
            hyp.append(compose(prev, compose(inverse(o[kf[j - 1]]), o[t]))[None])
        hyp = np.concatenate(hyp)
        def score(h):
            q = compose(h[:, None, :], rel[None])  # [H, K, 3]
            w = W[ks]
            return np.stack([lookup(G[m], q[:, n]) for n, m in enumerate(ks)], 1) @ w / max(w.sum(), 1e-6)
        if args.start:
            if prev is None:
                est = truth[t].copy()
                if args.start.startswith("offset"):
                    _, r_, a_ = args.start.split(":"); ang = rng.uniform(0, 2 * np.pi)
                    est = est + [float(r_) * np.cos(ang), float(r_) * np.sin(ang), np.deg2rad(float(a_)) * rng.choice([-1, 1])]
            else:
                keep = compose(prev, compose(inverse(o[kf[j - 1]]), o[t]))
                if args.small:
                    ks_ = compose(keep[None], small); est = ks_[np.argmax(score(ks_))]
                else:
                    est = keep
            prev = est
            errs.append(np.hypot(*(est[:2] - truth[t, :2]))); tt.append(t); truth_better.append(False); gaps.append((0, 0, 0))
            errs_top1.append(0.0)
            continue
        sc = score(hyp)
        for _ in range(args.refine):
            best = hyp[np.argsort(-sc)[:5]]
            cand = compose(best[:, None], pert[None]).reshape(-1, 3)
            hyp = np.concatenate([hyp, cand]); sc = np.concatenate([sc, score(cand)])
        est = hyp[np.argmax(sc)]
        if args.margin >= 0 and prev is not None:
            keep = compose(prev, compose(inverse(o[kf[j - 1]]), o[t]))
            ks_ = compose(keep[None], small) if args.small else keep[None]
            ksc = score(ks_)
            if sc.max() - ksc.max() <= args.margin:
                est = ks_[np.argmax(ksc)]
        tsc = score(compose(truth[t][None], pert)).max(); truth_better.append(tsc > sc.max()); gaps.append((sc.max(), tsc, abs(wrap(est[2]-truth[t,2]))))
        prev = est
        errs.append(np.hypot(*(est[:2] - truth[t, :2]))); tt.append(t)
        errs_top1.append(np.hypot(*(bpose[top[j, 0], :2] - truth[t, :2])))
errs, errs_top1, tt = np.array(errs), np.array(errs_top1), np.array(tt)
print(json.dumps({"name": args.name, **{k: v for k, v in vars(args).items() if k not in ("bench", "rec", "name")},
                  "keyframes": len(errs), "off_share": round(float(np.mean(errs > 1)), 3),
                  "median_m": round(float(np.median(errs)), 2),
                  "off_t<60": round(float(np.mean(errs[tt < 60] > 1)), 3), "off_t>=120": round(float(np.mean(errs[tt >= 120] > 1)), 3),
                  "top1_off_share": round(float(np.mean(errs_top1 > 1)), 3)}), flush=True)

raise SystemExit
g = np.array(gaps); off = errs > 1
print("off: chosen score %.2f truth score %.2f | heading diff median %.0f deg, share >90: %.2f | err median %.2f" % (
    g[off,0].mean(), g[off,1].mean(), np.degrees(np.median(g[off,2])), np.mean(g[off,2] > np.pi/2), np.median(errs[off])))
print("on: chosen score %.2f truth score %.2f" % (g[~off,0].mean(), g[~off,1].mean()))
