"""Scratch: drive bench/oracle_localisation.py with the CNN place descriptor swapped into the policy."""
import os, sys, numpy as np, torch, torch.nn as nn, torch.nn.functional as F
sys.path.insert(0, "/work/main/bench")

from scratch_cnn import Net, norm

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
