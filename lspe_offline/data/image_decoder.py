"""Camera messages to square RGB frames: the conversion's image decoder."""

from __future__ import annotations

import threading
from typing import Any

import cv2
import numpy as np

from lspe_offline.data.images import ImageFit, fit_image
from lspe_offline.errors import LspeError


class ImageDecoder:
    """Camera message -> RGB uint8 (size, size, 3), or None for an image that will not decode.

    ``fit`` is :func:`~lspe_offline.data.images.fit_image`'s mode; ``camera_sizes``
    collects the cameras' (height, width), before fitting (a JPEG decoded at a
    reduced DCT scale counts at full scale, to within the scale factor).
    """

    _REDUCTIONS = ((8, cv2.IMREAD_REDUCED_COLOR_8), (4, cv2.IMREAD_REDUCED_COLOR_4),
                   (2, cv2.IMREAD_REDUCED_COLOR_2))

    def __init__(self, size: int, fast_jpeg: bool = True, fit: ImageFit = "crop"):
        self.size = size
        self.fast_jpeg = fast_jpeg
        self.fit = fit
        self.camera_sizes: set[tuple[int, int]] = set()
        self.undecodable = 0
        """Compressed images that would not decode (counted across threads, under a lock)."""
        self._lock = threading.Lock()
        self._reduce_flag: int | None = None

    def start_bag(self) -> None:
        """Forget the JPEG scale: each bag's camera settles its own (a fleet's bags come from several
        cameras), so a bag converts the same whichever bags come before it, in one process or a shard."""
        self._reduce_flag = None

    def __call__(self, msg: Any, topic: str) -> np.ndarray | None:
        if hasattr(msg, "format"):
            img = self._decode_compressed(msg)
            if img is None:
                with self._lock:
                    self.undecodable += 1
                return None
        else:
            img = self._raw(msg, topic)
            self.camera_sizes.add((int(img.shape[0]), int(img.shape[1])))
        return np.ascontiguousarray(fit_image(img, self.size, self.fit))

    def _decode_compressed(self, msg: Any) -> np.ndarray | None:
        buf = np.frombuffer(msg.data, dtype=np.uint8)
        if buf.size == 0:
            return None
        flag = self._reduce_flag if self._reduce_flag is not None else cv2.IMREAD_COLOR
        try:
            img = cv2.imdecode(buf, flag)
        except cv2.error:
            return None
        if img is None or img.ndim != 3:
            return None
        scale = next((f for f, fl in self._REDUCTIONS if fl == flag), 1)
        self.camera_sizes.add((int(img.shape[0]) * scale, int(img.shape[1]) * scale))
        if self._reduce_flag is None and self.fast_jpeg and "jp" in str(msg.format).lower():
            self._reduce_flag = self._pick_reduction(img.shape[0], img.shape[1])
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def _pick_reduction(self, h: int, w: int) -> int:
        # The largest DCT scale that still leaves at least the target size, so
        # the final INTER_AREA step only ever shrinks.
        for factor, flag in self._REDUCTIONS:
            if h // factor >= self.size and w // factor >= self.size:
                return flag
        return cv2.IMREAD_COLOR

    #: sensor_msgs/Image encodings -> (bytes per pixel, OpenCV conversion to RGB or None).
    #: ROS's "yuv422" is UYVY; "yuv422_yuy2" is YUYV; OpenCV-style 8UC1/8UC3 are mono and BGR.
    RAW_ENCODINGS: dict[str, tuple[int, int | None]] = {
        "rgb8": (3, None), "bgr8": (3, cv2.COLOR_BGR2RGB), "8uc3": (3, cv2.COLOR_BGR2RGB),
        "rgba8": (4, cv2.COLOR_RGBA2RGB), "bgra8": (4, cv2.COLOR_BGRA2RGB),
        "mono8": (1, cv2.COLOR_GRAY2RGB), "8uc1": (1, cv2.COLOR_GRAY2RGB),
        "yuv422": (2, cv2.COLOR_YUV2RGB_UYVY), "uyvy": (2, cv2.COLOR_YUV2RGB_UYVY),
        "yuv422_yuy2": (2, cv2.COLOR_YUV2RGB_YUYV), "yuyv": (2, cv2.COLOR_YUV2RGB_YUYV),
    }

    def _raw(self, msg: Any, topic: str) -> np.ndarray:
        enc = str(msg.encoding).lower()
        if enc not in self.RAW_ENCODINGS:
            raise LspeError(f"{topic}: sensor_msgs/Image encoding {msg.encoding!r} not supported "
                            f"(use one of {', '.join(self.RAW_ENCODINGS)})")
        channels, conversion = self.RAW_ENCODINGS[enc]
        h, w, step = int(msg.height), int(msg.width), int(msg.step)
        data = np.frombuffer(msg.data, dtype=np.uint8)
        if data.size < h * step or step < w * channels:
            raise LspeError(f"{topic}: sensor_msgs/Image data has {data.size} bytes, "
                            f"expected {h}x{step}")
        img = data[: h * step].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
        return img if conversion is None else cv2.cvtColor(img, conversion)
