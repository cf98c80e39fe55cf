exec(open("seqscore.py").read().split("pert = np.array")[0])
rng = np.random.default_rng(0)
tz, rz, mz, tmax = [], [], [], []
for i in range(50):
    desc = torch.from_numpy(rec[f"{i}/desc"].astype(np.float32)); truth = rec[f"{i}/truth"]
    kf = np.arange(0, len(desc), 5); G = grids(desc[kf])
    for n, t in enumerate(kf):
        tz.append(lookup(G[n], truth[t][None])[0])
        r = bpose[rng.integers(len(bpose), size=20)]
        rz.append(lookup(G[n], r).mean()); mz.append(G[n].max().item())
tz, rz, mz = map(np.array, (tz, rz, mz))
print("truth pooled z: mean %.2f med %.2f | random bank pose pooled z mean %.2f | grid max %.2f" % (tz.mean(), np.median(tz), rz.mean(), mz.mean()))
print("share truth z > 3:", np.mean(tz > 3), " truth within 0.5 of max:", np.mean(tz > mz - 0.5))
vel_all = []
for i in range(50):
    v = rec[f"{i}/velocity"]; kf = np.arange(0, len(v), 5); vel_all.append(v[kf])
v = np.concatenate(vel_all)
print("corr(truth z, grid max) %.2f" % np.corrcoef(tz, mz)[0, 1])
for lo_, hi_ in [(0, 3), (3, 3.5), (3.5, 4), (4, 4.5), (4.5, 9)]:
    m = (mz >= lo_) & (mz < hi_)
    print(f"grid max in [{lo_},{hi_}): share {m.mean():.2f}, truth z mean {tz[m].mean():.2f}, truth within 0.5 of max {np.mean(tz[m] > mz[m]-0.5):.2f}")
kinds = {"backing": v[:, 0] < -0.05, "turning": np.abs(v[:, 1]) >= 0.6, "straight": (v[:, 0] >= 0.3) & (np.abs(v[:, 1]) < 0.2)}
for k, m in kinds.items():
    print(k, f"share {m.mean():.2f} truth z {tz[m].mean():.2f} near-max {np.mean(tz[m] > mz[m]-0.5):.2f}")
