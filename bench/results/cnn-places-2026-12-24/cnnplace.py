"""Scratch: a small CNN place descriptor trained contrastively on the map's poses (never the truth),
evaluated on the driven changed-day frames against the policy's learned head."""
import argparse, json, math, sys, time
from pathlib import Path
import numpy as np, torch, torch.nn as nn, torch.nn.functional as F
sys.path.insert(0, "/work/main/bench")
from oracle_localisation import bank_frames, map_alignment
from lspe_offline.se2 import compose, wrap
from lspe_offline.policy.inference import Policy
from lspe_offline.config import from_dict, load_yaml
from lspe_offline.policy.train import PolicyTrainConfig
from lspe_offline.data.sources import open_dataset
from scratch_cnn import Net, norm

ap = argparse.ArgumentParser()
ap.add_argument("--level", default="medium"); ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--steps", type=int, default=1500); ap.add_argument("--batch", type=int, default=192)
ap.add_argument("--pos-xy", type=float, default=0.5); ap.add_argument("--pos-yaw", type=float, default=30.0)
ap.add_argument("--tau", type=float, default=0.07); ap.add_argument("--dim", type=int, default=256)
ap.add_argument("--erase", type=float, default=0.5); ap.add_argument("--cross", type=int, default=1)
ap.add_argument("--width", type=int, default=32)
args = ap.parse_args()
torch.manual_seed(0); rng = np.random.default_rng(0); torch.set_num_threads(2)
train = Path(f"/work/bench-runs/target-days/{args.level}/seed-{args.seed}/lspe/train")
cfg = from_dict(PolicyTrainConfig, load_yaml(train / "config.yaml"), "config.yaml")
policy = Policy.load(max((train / "policies").glob("step-*"))); pl = policy.module.planner
data = open_dataset(cfg.data, policy.image_size, cfg.cache_dir)
keep = bank_frames(train, data, len(pl.bank))
imgs = torch.from_numpy(np.asarray(data.images)[keep]).permute(0, 3, 1, 2).contiguous()  # uint8 [N,3,64,64]
runs = np.asarray(data.episode_index)[keep]
bp = pl.bank_pose.numpy().astype(np.float64)
N = len(bp)
# positives by map pose
d = np.hypot(bp[:, None, 0] - bp[None, :, 0], bp[:, None, 1] - bp[None, :, 1])
dy = np.abs(wrap(bp[:, None, 2] - bp[None, :, 2]))
pos = (d < args.pos_xy) & (dy < np.deg2rad(args.pos_yaw))
np.fill_diagonal(pos, False)
if args.cross:
    cross = pos & (runs[:, None] != runs[None, :])
    has = cross.any(1)
else:
    cross = pos; has = pos.any(1)
pos_lists = [np.flatnonzero(cross[i]) for i in range(N)]
anchors = np.flatnonzero(has)
print(f"{args.level}: {N} frames, {len(anchors)} with a positive", flush=True)
pos_t = torch.from_numpy(pos | np.eye(N, dtype=bool))

def augment(x):
    x = x.float() / 255.0; b = len(x)
    gain = torch.empty(b, 3, 1, 1).uniform_(0.5, 1.6) * torch.empty(b, 1, 1, 1).uniform_(0.6, 1.4)
    x = (x * gain + torch.empty(b, 3, 1, 1).uniform_(-0.1, 0.1)).clamp(0, 1)
    pad = 4; xp = F.pad(x, (pad,) * 4, mode="replicate")
    ox, oy = rng.integers(0, 2 * pad + 1, size=2)
    x = xp[:, :, oy:oy + 64, ox:ox + 64]
    for i in range(b):
        if rng.random() < args.erase:
            h, w = rng.integers(12, 48), rng.integers(8, 28); y0, x0 = rng.integers(0, 64 - h), rng.integers(0, 64 - w)
            x[i, :, y0:y0 + h, x0:x0 + w] = torch.rand(3, 1, 1)
    x = x + 0.02 * torch.randn_like(x)
    return norm((x.clamp(0, 1) * 255))

net = Net(args.width, args.dim); opt = torch.optim.Adam(net.parameters(), 1e-3)
t0 = time.time()
for step in range(args.steps):
    a = rng.choice(anchors, size=args.batch, replace=False)
    p = np.array([rng.choice(pos_lists[i]) for i in a])
    idx = np.concatenate([a, p])
    e = net(augment(imgs[idx]))
    sim = e @ e.T / args.tau
    lab = pos_t[idx][:, idx].float(); eye = torch.eye(len(idx))
    sim = sim - 1e9 * eye; lab = lab * (1 - eye)
    logp = sim - torch.logsumexp(sim, 1, keepdim=True)
    loss = -(logp * lab).sum(1) / lab.sum(1).clamp_min(1)
    loss = loss.mean(); opt.zero_grad(); loss.backward(); opt.step()
    if step % 50 == 0: print(step, round(loss.item(), 3), round(time.time() - t0), flush=True)
net.eval()
with torch.no_grad():
    bank = torch.cat([net(norm(imgs[i:i + 512])) for i in range(0, N, 512)])
# truth in the map frame for the driven frames
bt = np.asarray(data.truth_pose, np.float64)[keep]
rec = np.load(f"/work/diag/seq/rec2/{args.level}-{args.seed}-changed.npz")
n = len({k.split('/')[0] for k in rec.files if '/' in k})
res = {"cnn": [], "head": []}; right8 = {"cnn": [], "head": []}; straight = []
for i in range(n):
    obs = torch.from_numpy(rec[f"{i}/obs"]); tr = rec[f"{i}/truth"]; v = rec[f"{i}/velocity"]
    with torch.no_grad():
        q = net(norm(obs)); top = (q @ bank.T).topk(8, dim=1).indices.numpy()
    for name, t8 in (("cnn", top), ("head", rec[f"{i}/index"][:, :8])):
        c = bp[t8]
        err = np.hypot(c[..., 0] - tr[:, None, 0], c[..., 1] - tr[:, None, 1])
        ok = (err < 1) & (np.abs(wrap(c[..., 2] - tr[:, None, 2])) < np.pi / 4)
        res[name].append(err[:, 0]); right8[name].append(ok.any(1))
    straight.append((v[:, 0] >= 0.3) & (np.abs(v[:, 1]) < 0.2))
st = np.concatenate(straight)
out = {"level": args.level, **{k: v for k, v in vars(args).items() if k not in ("level",)}, "train_s": round(time.time() - t0)}
for name in res:
    e = np.concatenate(res[name]); r8 = np.concatenate(right8[name])
    out[name] = {"top1_off": round(float(np.mean(e > 1)), 3), "median": round(float(np.median(e)), 2),
                 "straight_top1_off": round(float(np.mean(e[st] > 1)), 3), "right_in_top8": round(float(r8.mean()), 3)}
print(json.dumps(out), flush=True)
torch.save(net.state_dict(), f"/work/diag/seq/cnn-{args.level}-{args.seed}.pt")
arrays = {}
for i in range(n):
    with torch.no_grad():
        q = net(norm(torch.from_numpy(rec[f"{i}/obs"])))
        sim, idx = (q @ bank.T).topk(64, dim=1)
    for key in ("velocity", "truth", "estimate"):
        arrays[f"{i}/{key}"] = rec[f"{i}/{key}"]
    arrays[f"{i}/index"] = idx.numpy(); arrays[f"{i}/sim"] = sim.numpy()
    arrays[f"{i}/desc"] = q.numpy().astype(np.float16)
arrays["success"] = rec["success"]
Path("/work/diag/seq/rec-cnn").mkdir(exist_ok=True)
np.savez_compressed(f"/work/diag/seq/rec-cnn/{args.level}-{args.seed}-changed.npz", **arrays)
np.save(f"/work/diag/seq/rec-cnn/bank-{args.level}-{args.seed}.npy", bank.numpy())
