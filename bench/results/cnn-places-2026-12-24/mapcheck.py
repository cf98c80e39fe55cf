"""Scratch: is a driven frame's best match wrong in the world, or placed wrong by the map?"""
import sys, numpy as np, torch
sys.path.insert(0, "/work/main/bench")
from pathlib import Path
from oracle_localisation import bank_frames, map_alignment
from lspe_offline.se2 import compose, wrap
from lspe_offline.policy.inference import Policy
from lspe_offline.config import from_dict, load_yaml
from lspe_offline.policy.train import PolicyTrainConfig
from lspe_offline.data.sources import open_dataset
for level in sys.argv[1:]:
    train = Path(f"/work/bench-runs/target-days/{level}/seed-0/lspe/train")
    cfg = from_dict(PolicyTrainConfig, load_yaml(train / "config.yaml"), "config.yaml")
    policy = Policy.load(max((train / "policies").glob("step-*"))); pl = policy.module.planner
    data = open_dataset(cfg.data, policy.image_size, cfg.cache_dir)
    bp = pl.bank_pose.numpy().astype(np.float64)
    bt = np.asarray(data.truth_pose, np.float64)[bank_frames(train, data, len(pl.bank))]
    A = map_alignment(bt, bp); btm = compose(A, bt)  # bank frames' truth in the map frame
    resid = np.linalg.norm(btm[:, :2] - bp[:, :2], axis=1)
    print(level, "bank map-vs-truth residual: median %.2f, p90 %.2f, share >0.5 m %.2f" % (np.median(resid), np.percentile(resid, 90), np.mean(resid > 0.5)))
    rec = np.load(f"/work/diag/seq/rec/{level}-0-changed.npz")
    n = len({k.split('/')[0] for k in rec.files if '/' in k})
    em, et, straight = [], [], []
    for i in range(n):
        idx = rec[f"{i}/index"][:, 0]; tr = rec[f"{i}/truth"]; v = rec[f"{i}/velocity"]
        em.append(np.hypot(*(bp[idx, :2] - tr[:, :2]).T)); et.append(np.hypot(*(btm[idx, :2] - tr[:, :2]).T))
        straight.append((v[:, 0] >= 0.3) & (np.abs(v[:, 1]) < 0.2))
    em, et, straight = map(np.concatenate, (em, et, straight))
    for name, m in [("all", np.ones_like(straight)), ("straight", straight)]:
        print(f"  {name}: top1 off (map pose) {np.mean(em[m] > 1):.2f} median {np.median(em[m]):.2f} | top1 off (its true pose) {np.mean(et[m] > 1):.2f} median {np.median(et[m]):.2f}")
