"""Scratch: the product's train_place_cnn on an existing policy's map (its bank poses), saved for drive_cnn."""
import sys, time, numpy as np, torch
sys.path.insert(0, "/work/main/bench")
from pathlib import Path
from oracle_localisation import bank_frames
from lspe_offline.policy.inference import Policy
from lspe_offline.config import from_dict, load_yaml
from lspe_offline.policy.train import PolicyTrainConfig
from lspe_offline.data.sources import open_dataset
from lspe_offline.policy.place_head import train_place_cnn
level, seed = sys.argv[1], int(sys.argv[2])
torch.set_num_threads(1)
train = Path(f"/work/bench-runs/target-days/{level}/seed-{seed}/lspe/train")
cfg = from_dict(PolicyTrainConfig, load_yaml(train / "config.yaml"), "config.yaml")
policy = Policy.load(max((train / "policies").glob("step-*"))); pl = policy.module.planner
data = open_dataset(cfg.data, policy.image_size, cfg.cache_dir)
keep = bank_frames(train, data, len(pl.bank))
images = np.asarray(data.images)[keep]
t0 = time.time()
net = train_place_cnn(images, pl.bank_pose.numpy(), np.asarray(data.episode_index)[keep],
                      np.asarray(data.frame_index)[keep], seed=cfg.seed, progress=False)
torch.save(net.tensors(), f"/work/diag/seq/pcnn-{level}-{seed}.pt")
np.save(f"/work/diag/seq/rec-cnn/pbank-{level}-{seed}.npy", net.embed(images))
print(level, seed, "trained in", round(time.time() - t0), "s", flush=True)
