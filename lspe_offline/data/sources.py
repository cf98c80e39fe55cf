"""Training data from whatever the user points at: a bag, a bag directory, or a LeRobot dataset.

``lspe-offline pretrain --data go2_runs.mcap`` calls :func:`open_training_data`.
A bag is converted once, with the default topic map and the given (or
default) :class:`~lspe_offline.data.convert_config.ConvertConfig`, into
``<cache_dir>/converted/<fingerprint>/``; the fingerprint covers the bag files
(size, mtime, head/tail hash) and the conversion config, so the same bag with
the same settings is converted only once.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from pathlib import Path

from lspe_offline.config import to_dict
from lspe_offline.data.bag_inputs import bag_fingerprint, expand_inputs, plan_conversion
from lspe_offline.data.bags_to_dataset import convert_plans
from lspe_offline.data.cache import DecodedDataset, default_cache_dir
from lspe_offline.data.convert_config import ConvertConfig
from lspe_offline.errors import LspeError

log = logging.getLogger(__name__)


def is_lerobot_root(path: Path) -> bool:
    return (path / "meta" / "info.json").is_file()


def converted_path(path: str | Path, cache_dir: str | Path | None = None,
                   convert_cfg: ConvertConfig | None = None) -> Path:
    """Where :func:`open_training_data` keeps (or will keep) the conversion of a bag."""
    cfg = dataclasses.replace(convert_cfg or ConvertConfig(), out=None, progress=True, overwrite=False)
    bags = expand_inputs([path])
    key = json.dumps({"bags": [{k: v for k, v in bag_fingerprint(b).items() if k != "path"}
                               for b in bags], "config": to_dict(cfg)}, sort_keys=True)
    fp = hashlib.sha256(key.encode()).hexdigest()[:20]
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    return cache_dir / "converted" / f"{Path(path).stem}-{fp}"


def open_training_data(path: str | Path, cache_dir: str | Path | None = None,
                       convert_cfg: ConvertConfig | None = None) -> DecodedDataset:
    """A :class:`DecodedDataset` for an MCAP file, a bag directory / folder of bags, or a dataset root."""
    path = Path(path)
    if not path.exists():
        if "/" in str(path) and not str(path).startswith((".", "/")):
            return DecodedDataset.open(str(path), cache_dir=cache_dir)  # a Hub repo id
        raise LspeError(f"{path}: no such file or directory")
    if is_lerobot_root(path):
        return DecodedDataset.open(path, cache_dir=cache_dir)
    dest = converted_path(path, cache_dir, convert_cfg)
    if is_lerobot_root(dest):
        log.info("training data: reusing the conversion of %s at %s", path, dest)
    else:
        log.info("training data: converting %s into %s", path, dest)
        cfg = dataclasses.replace(convert_cfg or ConvertConfig(), out=dest, overwrite=True)
        plans, robot_type = plan_conversion([path], cfg)
        convert_plans(plans, dest, cfg, robot_type)  # the cache's own folder, swapped into place whole
    image_size = (convert_cfg or ConvertConfig()).image_size
    return DecodedDataset.open(dest, cache_dir=cache_dir, image_size=image_size)


def open_dataset(path: Path, image_size: int | None = None, cache_dir: Path | None = None) -> DecodedDataset:
    """The decoded training data at a model's ``image_size``: a bag is converted at that size, as
    pretrain does, and a dataset of another frame size is refused."""
    convert_cfg = ConvertConfig(image_size=image_size) if image_size else None
    data = open_training_data(path, cache_dir=cache_dir, convert_cfg=convert_cfg)
    h, w = data.images.shape[1:3]
    if image_size and (h, w) != (image_size, image_size):
        raise LspeError(f"{path}: frames are {h}x{w}, and the checkpoint's encoder takes {image_size}x"
                        f"{image_size}: use a checkpoint pretrained on this data, or convert the bags at "
                        f"--image-size {image_size}")
    return data
