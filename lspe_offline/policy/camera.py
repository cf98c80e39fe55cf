"""A camera frame as it comes, to the policy's square input, inside the deployed module.

The encoder was trained on ``size x size`` frames that ``convert`` made with
:func:`lspe_offline.data.images.fit_image` (centre crop, pad or stretch, then
``cv2.INTER_AREA``). A robot's camera gives 640x480 or 1280x720. The policy
makes the same square from it itself, so the frame goes in untouched, in
Python (:meth:`~lspe_offline.policy.inference.Policy.act`) and in an exported
file (``export --camera 640x480``) alike.

Shrinking by area averaging is linear and separable: every output row is a
weighted sum of input rows, the weights being how much of each input pixel
falls under the output pixel (the box overlap ``cv2.INTER_AREA`` uses when it
shrinks). Cropping is weights of zero outside the crop, padding is output rows
of zero weight. So a fit is two constant matrices, ``out = Wy · image · Wxᵀ``
per channel: two matrix multiplies that any exporter (TorchScript,
torch.export, ONNX) carries as they are. The result is handed to the encoder
as the float it expects (``pixel / 255 − 0.5``), not rounded to uint8 first:
rounding at a .5 boundary would let ONNX Runtime and torch, whose matrix
products differ in the last float bit, see frames one level apart. Against
``fit_image`` it differs by less than one intensity level (OpenCV rounds, and
computes in fixed point), measured in the tests on 640x480 and 1280x720
frames.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from lspe_offline.data.images import IMAGE_FITS
from lspe_offline.errors import LspeError


def area_weights(n_in: int, n_out: int) -> np.ndarray:
    """[n_out, n_in]: output pixel i averages the input interval [i·r, (i+1)·r), r = n_in / n_out, each
    input pixel weighted by its overlap (box filter; rows sum to 1)."""
    r = n_in / n_out
    lo = np.arange(n_out)[:, None] * r
    left = np.arange(n_in)[None, :]
    overlap = np.clip(np.minimum(lo + r, left + 1) - np.maximum(lo, left), 0.0, None)
    return overlap / r


def fit_matrices(height: int, width: int, size: int, mode: str = "crop") -> tuple[np.ndarray, np.ndarray]:
    """(Wy [size, height], Wx [size, width]) such that ``Wy · frame · Wxᵀ`` is
    :func:`~lspe_offline.data.images.fit_image` of a ``height x width`` frame (module docstring)."""
    if mode not in IMAGE_FITS:
        raise LspeError(f"image fit must be one of {', '.join(IMAGE_FITS)}, got {mode!r}")
    if height < 1 or width < 1:
        raise LspeError(f"camera frame must be at least 1x1, got {width}x{height}")

    def axis(n: int, keep: int, out: int) -> np.ndarray:
        # ``keep`` centred input pixels (a crop) shrunk onto ``out`` output pixels, centred in ``size``.
        w = np.zeros((size, n))
        first, top = (n - keep) // 2, (size - out) // 2
        w[top:top + out, first:first + keep] = area_weights(keep, out)
        return w

    if mode == "stretch" or height == width:
        return axis(height, height, size), axis(width, width, size)
    if mode == "crop":
        side = min(height, width)
        return axis(height, side, size), axis(width, side, size)
    scale = size / max(height, width)
    return (axis(height, height, max(1, round(height * scale))),
            axis(width, width, max(1, round(width * scale))))


class CameraFit(nn.Module):
    """uint8 frames [B, height, width, 3] → the encoder's float input [B, size, size, 3] (pixel / 255 −
    0.5, what :func:`lspe_offline.model.encoder` makes of uint8), by :func:`fit_matrices`."""

    def __init__(self, height: int, width: int, size: int, mode: str = "crop"):
        super().__init__()
        wy, wx = fit_matrices(height, width, size, mode)
        self.register_buffer("wy", torch.from_numpy(wy).float())
        self.register_buffer("wx_t", torch.from_numpy(wx.T).float().contiguous())
        self.height, self.width, self.size, self.mode = int(height), int(width), int(size), mode

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = image.permute(0, 3, 1, 2).float()  # [B, 3, H, W]
        y = torch.matmul(torch.matmul(self.wy, x), self.wx_t)  # [B, 3, size, size]
        return (y / 255.0 - 0.5).permute(0, 2, 3, 1)
