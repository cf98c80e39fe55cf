"""Scratch: when the CNN's best match is >1 m off, is it in the truth's room, and how far?"""
import sys, numpy as np
sys.path.insert(0, "/work/main/bench")
from pathlib import Path
from oracle_localisation import bank_frames, map_alignment
from lspe_offline.se2 import compose, inverse
from lspe_offline.policy.inference import Policy
from lspe_offline.config import from_dict, load_yaml
from lspe_offline.policy.train import PolicyTrainConfig
from lspe_offline.data.sources import open_dataset
from lspe_offline.sim.layout import generate_layout
import json
for level in sys.argv[1:]:
    root = Path(f"/work/bench-runs/target-days/{level}/seed-0")
    train = root / "lspe/train"
    cfg = from_dict(PolicyTrainConfig, load_yaml(train / "config.yaml"), "config.yaml")
    policy = Policy.load(max((train / "policies").glob("step-*"))); pl = policy.module.planner
    data = open_dataset(cfg.data, policy.image_size, cfg.cache_dir)
    bp = pl.bank_pose.numpy().astype(np.float64)
    bt = np.asarray(data.truth_pose, np.float64)[bank_frames(train, data, len(pl.bank))]
    A = map_alignment(bt, bp); Ai = inverse(A)
    seed = json.load(open(root / "sim/done.json"))["layout_seeds"][0]
    lay = generate_layout(level, seed)
    broom = np.array([lay.room_at(x, y) if lay.room_at(x, y) is not None else -1 for x, y in bt[:, :2]])
    rec = np.load(f"/work/diag/seq/rec-cnn/{level}-0-changed.npz")
    n = len({k.split('/')[0] for k in rec.files if '/' in k})
    rows = []
    for i in range(n):
        idx = rec[f"{i}/index"]; tr = compose(Ai, rec[f"{i}/truth"]); v = rec[f"{i}/velocity"]
        troom = np.array([lay.room_at(x, y) if lay.room_at(x, y) is not None else -1 for x, y in tr[:, :2]])
        d1 = np.hypot(*(bt[idx[:, 0], :2] - tr[:, :2]).T)
        same = broom[idx[:, 0]] == troom
        # best rank of a right match (within 1 m, 45 deg) among the 64
        dk = np.hypot(bt[idx, 0] - tr[:, None, 0], bt[idx, 1] - tr[:, None, 1])
        yk = np.abs((bt[idx, 2] - tr[:, None, 2] + np.pi) % (2 * np.pi) - np.pi)
        ok = (dk < 1) & (yk < np.pi / 4)
        # room vote among top 8
        rv = broom[idx[:, :8]]
        maj = np.array([np.bincount(r[r >= 0], minlength=20).argmax() for r in rv])
        # is there any bank frame near the truth at all? within 1 m and 45 deg
        rows.append(np.stack([d1, same, ok.any(1), maj == troom, v[:, 0], v[:, 1]], 1))
    r = np.concatenate(rows)
    off = r[:, 0] > 1
    print(level, "steps", len(r), "top1 off %.3f" % off.mean())
    print("  of off: same room %.3f, median dist %.2f; of off in other room: median %.2f" % (r[off, 1].mean(), np.median(r[off, 0]), np.median(r[off & (r[:, 1] == 0), 0])))
    print("  top1 in truth's room overall %.3f; top8 room majority right %.3f" % (r[:, 1].mean(), r[:, 3].mean()))
    print("  a right match in top64: %.3f" % r[:, 2].mean())
    # bank coverage near truth
    from scipy.spatial import cKDTree
    tree = cKDTree(bt[:, :2])
    cov, covs = [], []
    for i in range(n):
        tr = compose(Ai, rec[f"{i}/truth"]); v = rec[f"{i}/velocity"]
        for p, vv in zip(tr, v):
            near = tree.query_ball_point(p[:2], 1.0)
            c = bool(near) and bool((np.abs((bt[near, 2] - p[2] + np.pi) % (2 * np.pi) - np.pi) < np.pi / 4).any())
            cov.append(c); covs.append((vv[0] >= 0.3) & (abs(vv[1]) < 0.2))
    cov, covs = np.array(cov), np.array(covs)
    print("  a bank frame within 1 m and 45 deg exists: %.3f (straight %.3f, other %.3f)" % (cov.mean(), cov[covs].mean(), cov[~covs].mean()))
    print("  right in top64 given coverage: %.3f; top1 right given coverage %.3f" % (r[cov, 2].mean(), (r[cov, 0] <= 1).mean()))
