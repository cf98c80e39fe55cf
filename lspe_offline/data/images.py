"""Camera frames to the encoder's square input: one rule for conversion and for the deployed policy.

The encoder takes ``size x size`` frames, and cameras are rarely square (a
640x480 camera is 4:3). :func:`fit_image` makes a frame square in one of
three ways (``IMAGE_FITS``):

- ``crop`` (the default): cut the centred square of the short side's length,
  then resize; nothing is distorted, the long side's edges are lost;
- ``pad``: resize so that the long side is ``size``, then pad the short side
  with black, centred; nothing is lost or distorted, part of the frame is border;
- ``stretch``: resize the whole frame to ``size x size``, squashing the long
  side (what ``convert`` did before the choice existed).

Every resize is ``cv2.INTER_AREA``, and a square frame comes out the same in
all three. The channel order is the caller's (RGB or BGR alike): nothing here
looks at colours. No torch, so the deployed policy's image path can import it.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

ImageFit = Literal["crop", "pad", "stretch"]
IMAGE_FITS: tuple[str, ...] = ("crop", "pad", "stretch")

FIT_DESCRIPTIONS = {
    "crop": "centre-cropped to a square of the short side, then resized to {size}x{size}",
    "pad": "resized to {size} px on the long side, then padded with black to {size}x{size}",
    "stretch": "resized to {size}x{size} whatever the aspect ratio (a non-square camera is squashed)",
}
"""What each fit does, in the words ``meta/lspe_conversion.json`` records."""


def _resize(image: np.ndarray, width: int, height: int) -> np.ndarray:
    if image.shape[1] == width and image.shape[0] == height:
        return image
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)


def fit_image(image: np.ndarray, size: int, mode: ImageFit = "crop") -> np.ndarray:
    """A ``[H, W(, C)]`` uint8 frame as ``[size, size(, C)]`` by ``mode`` (module docstring)."""
    if mode not in IMAGE_FITS:
        raise ValueError(f"image fit must be one of {', '.join(IMAGE_FITS)}, got {mode!r}")
    h, w = image.shape[:2]
    if mode == "stretch" or h == w:
        return _resize(image, size, size)
    if mode == "crop":
        side = min(h, w)
        top, left = (h - side) // 2, (w - side) // 2
        return np.ascontiguousarray(_resize(image[top:top + side, left:left + side], size, size))
    scale = size / max(h, w)
    new_h, new_w = max(1, round(h * scale)), max(1, round(w * scale))
    inner = _resize(image, new_w, new_h)
    out = np.zeros((size, size, *image.shape[2:]), dtype=image.dtype)
    top, left = (size - new_h) // 2, (size - new_w) // 2
    out[top:top + new_h, left:left + new_w] = inner
    return out
