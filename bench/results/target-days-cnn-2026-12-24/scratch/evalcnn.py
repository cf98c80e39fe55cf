"""Scratch: a place descriptor's best matches on the frames medium/hard seed 0 drove (rec2), against
the truth in the map frame: top-1 right (1 m, 45 deg), a right one among the 8 best, top-1 > 1 m off."""
import sys, numpy as np, torch
sys.path.insert(0, "/work/main/bench")
from pathlib import Path
from oracle_localisation import bank_frames
from lspe_offline.policy.inference import Policy
from lspe_offline.config import from_dict, load_yaml
from lspe_offline.policy.train import PolicyTrainConfig
from lspe_offline.data.sources import open_dataset
from lspe_offline.policy.place_head import PlaceCNN
torch.set_num_threads(1)

def setup(level, seed=0):
    train = Path(f"/work/bench-runs/target-days/{level}/seed-{seed}/lspe/train")
    cfg = from_dict(PolicyTrainConfig, load_yaml(train / "config.yaml"), "config.yaml")
    pl = Policy.load(max((train / "policies").glob("step-*"))).module.planner
    data = open_dataset(cfg.data, 64, cfg.cache_dir)
    keep = bank_frames(train, data, len(pl.bank))
    return cfg, pl, data, keep

def queries(level, every=1):
    rec = np.load(f"/work/diag/seq/rec2/{level}-0-changed.npz")
    n = len({k.split('/')[0] for k in rec.files if '/' in k})
    obs = np.concatenate([rec[f"{i}/obs"][::every] for i in range(n)])
    truth = np.concatenate([rec[f"{i}/truth"][::every] for i in range(n)])
    vel = np.concatenate([rec[f"{i}/velocity"][::every] for i in range(n)])
    return obs, truth, vel

def score(bank_desc, bank_pose, q_desc, truth, vel, label):
    sims = torch.as_tensor(q_desc) @ torch.as_tensor(bank_desc).T
    top = sims.topk(8, dim=1).indices.numpy()
    p = bank_pose[top]
    d = np.hypot(p[..., 0] - truth[:, None, 0], p[..., 1] - truth[:, None, 1])
    y = np.abs((p[..., 2] - truth[:, None, 2] + np.pi) % (2 * np.pi) - np.pi)
    ok = (d < 1) & (y < np.pi / 4)
    straight = (vel[:, 0] >= 0.3) & (np.abs(vel[:, 1]) < 0.2)
    print(f"{label}: top1 right {ok[:, 0].mean():.3f} | right in 8 {ok.any(1).mean():.3f} | top1 >1 m off {(d[:, 0] > 1).mean():.3f}"
          f" | straight top1 >1m {(d[straight, 0] > 1).mean():.3f} (n={len(truth)})", flush=True)
    return ok, d

if __name__ == "__main__":
    level, path = sys.argv[1], sys.argv[2]
    cfg, pl, data, keep = setup(level)
    net = PlaceCNN.from_tensors(torch.load(path))
    images = np.asarray(data.images)[keep]
    bd = net.embed(images)
    obs, truth, vel = queries(level)
    with torch.no_grad():
        qd = torch.cat([net(torch.as_tensor(obs[i:i + 512])) for i in range(0, len(obs), 512)]).numpy()
    score(bd, pl.bank_pose.numpy().astype(np.float64), qd, truth, vel, f"{level} {path}")
