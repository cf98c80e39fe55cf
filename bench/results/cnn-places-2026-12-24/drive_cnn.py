"""Scratch: drive bench/oracle_localisation.py with the CNN place descriptor swapped into the policy."""
import os, sys, numpy as np, torch, torch.nn as nn, torch.nn.functional as F
sys.path.insert(0, "/work/main/bench")

def norm(x):
    x = x.float() / 255.0
    m = x.mean((2, 3), keepdim=True); s = x.std((2, 3), keepdim=True) + 1e-3
    return (x - m) / s

class Net(nn.Module):
    def __init__(self, w=32, dim=256):
        super().__init__()
        self.f = nn.Sequential(nn.Conv2d(3, w, 5, 2, 2), nn.ReLU(), nn.Conv2d(w, 2 * w, 3, 2, 1), nn.ReLU(),
                               nn.Conv2d(2 * w, 4 * w, 3, 2, 1), nn.ReLU(), nn.Conv2d(4 * w, 4 * w, 3, 1, 1), nn.ReLU(),
                               nn.AdaptiveAvgPool2d((2, 4)))
        self.head = nn.Linear(4 * w * 8, dim)
    def forward(self, x):
        return F.normalize(self.head(self.f(x).flatten(1)), dim=-1)

from lspe_offline.policy.inference import Policy
orig = Policy.load.__func__
def load(cls, path, *a, **k):
    p = orig(cls, path, *a, **k)
    parts = str(path).split("/")
    level, seed = parts[parts.index("target-days") + 1], parts[parts.index("target-days") + 2].split("-")[1]
    pl = p.module.planner
    if os.environ.get("CNN_KIND") == "product":
        from lspe_offline.policy.place_head import PlaceCNN
        cnn = PlaceCNN.from_tensors(torch.load(f"/work/diag/seq/pcnn-{level}-{seed}.pt"))
        net = lambda x: cnn(x)
        norm_ = lambda x: x
        bank = torch.from_numpy(np.load(f"/work/diag/seq/rec-cnn/pbank-{level}-{seed}.npy")).float()
    else:
        m = Net(); m.load_state_dict(torch.load(f"/work/diag/seq/cnn-{level}-{seed}.pt")); m.eval()
        net, norm_ = m, norm
        bank = torch.from_numpy(np.load(f"/work/diag/seq/rec-cnn/bank-{level}-{seed}.npy")).float()
    assert len(bank) == len(pl.bank)
    pl.bank = bank; pl.feature_mean = torch.zeros(bank.shape[1]); pl.feature_std = torch.ones(bank.shape[1])
    pl.place_descriptor = lambda obs, z: net(norm_(obs))
    print(f"cnn descriptor swapped in: {level} {seed}", file=sys.stderr)
    return p
Policy.load = classmethod(load)
import oracle_localisation
oracle_localisation.main()
