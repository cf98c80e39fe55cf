"""Scratch (shared by cnnplace.py and drive_cnn.py): the first version's network and input."""
import torch.nn as nn
import torch.nn.functional as F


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
