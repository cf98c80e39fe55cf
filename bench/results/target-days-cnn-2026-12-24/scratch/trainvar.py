"""Scratch: train_place_cnn variants on medium/hard seed 0's map; save; evaluate on the driven frames."""
import sys, time, argparse, numpy as np, torch, torch.nn.functional as F
sys.path.insert(0, "/work/diag/s18")
from evalcnn import setup, queries, score
from lspe_offline.policy import place_head as ph
ap = argparse.ArgumentParser()
ap.add_argument("level"); ap.add_argument("--steps", type=int, default=800); ap.add_argument("--local", type=float, default=0.0)
ap.add_argument("--radius", type=float, default=4.0); ap.add_argument("--width", type=int, default=32)
ap.add_argument("--batch", type=int, default=128); ap.add_argument("--tag", required=True)
args = ap.parse_args()
torch.set_num_threads(1)
cfg, pl, data, keep = setup(args.level)
images = np.asarray(data.images)[keep]
pose = pl.bank_pose.numpy().astype(np.float64)
ep, fr = np.asarray(data.episode_index)[keep], np.asarray(data.frame_index)[keep]

if args.local > 0:  # local batches: anchors drawn near one another (within-room negatives)
    from scipy.spatial import cKDTree
    orig_choice = None
    state = {}
    def patched(module, encode, pose_, episode_index, frame_index, steps, batch_size, lr, temperature, seed, progress, wd, name):
        pos = ph.positives(pose_, episode_index, frame_index)
        anchors = np.flatnonzero([len(p) > 0 for p in pos])
        tree = cKDTree(pose_[anchors, :2])
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x91ACE]))
        gen = torch.Generator().manual_seed(int(seed))
        opt = torch.optim.Adam(module.parameters(), lr=lr, weight_decay=wd)
        xy, yaw = torch.as_tensor(pose_[:, :2], dtype=torch.float32), torch.as_tensor(pose_[:, 2], dtype=torch.float32)
        b = batch_size; labels = torch.arange(b); module.train()
        for step in range(steps):
            if rng.random() < args.local:
                c = anchors[rng.integers(len(anchors))]
                near = anchors[tree.query_ball_point(pose_[c, :2], args.radius)]
                a = rng.choice(near, b, replace=len(near) < b) if len(near) >= b // 2 else rng.choice(anchors, b, replace=False)
                a = np.unique(a)
                if len(a) < b: a = np.concatenate([a, rng.choice(np.setdiff1d(anchors, a), b - len(a), replace=False)])
            else:
                a = rng.choice(anchors, b, replace=False)
            p = np.array([rng.choice(pos[i]) for i in a])
            ea, ep_ = encode(a, gen), encode(p, gen)
            logits = ea @ ep_.T / temperature
            turn = torch.atan2(torch.sin(yaw[a][:, None] - yaw[p][None]), torch.cos(yaw[a][:, None] - yaw[p][None]))
            nr = (torch.cdist(xy[a], xy[p]) < ph.NEGATIVE_XY) & (turn.abs() < ph.NEGATIVE_YAW)
            nr.fill_diagonal_(False)
            logits = logits.masked_fill(nr, -1e9)
            loss = F.cross_entropy(logits, labels) + F.cross_entropy(logits.T, labels)
            opt.zero_grad(); loss.backward(); opt.step()
            if step % 200 == 0: print("step", step, round(loss.item(), 3), flush=True)
        print("final loss", round(loss.item(), 3))
        return module.eval()
    ph.contrastive = patched
t0 = time.time()
net = ph.train_place_cnn(images, pose, ep, fr, steps=args.steps, seed=cfg.seed, width=args.width, batch_size=args.batch)
print("trained", round(time.time() - t0), "s", flush=True)
torch.save(net.tensors(), f"/work/diag/s18/cnn-{args.tag}-{args.level}.pt")
bd = net.embed(images)
obs, truth, vel = queries(args.level)
with torch.no_grad():
    qd = torch.cat([net(torch.as_tensor(obs[i:i + 512])) for i in range(0, len(obs), 512)]).numpy()
score(bd, pose, qd, truth, vel, f"{args.level} {args.tag}")
