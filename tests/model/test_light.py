"""The encoder under another light: per-image standardisation and colour-jitter augmentation."""

from __future__ import annotations

import pytest
import torch

from lspe_offline.errors import LspeError
from lspe_offline.model.encoder import ConvTrunk, color_jitter, standardise_image
from lspe_offline.model.lspe import LSPEModel, ModelConfig


def _frames(seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randint(20, 200, (4, 3, 32, 32), generator=g, dtype=torch.uint8)


def test_a_per_image_trunk_sees_the_same_frame_under_a_dimmer_or_tinted_light():
    torch.manual_seed(0)
    trunk = ConvTrunk(image_size=32, dim=16, image_norm="per_image")
    plain = ConvTrunk(image_size=32, dim=16)
    plain.load_state_dict(trunk.state_dict())
    frames = _frames()
    lit = frames.float() / 255.0
    dim = lit * torch.tensor([0.55, 0.6, 0.7]).view(1, 3, 1, 1)  # an evening, a little blue
    z, z_dim = trunk(lit - 0.5), trunk(dim - 0.5)
    assert torch.allclose(z, z_dim, atol=0.05)
    # Without it the same light change moves the latent a lot; and another frame is another latent.
    assert (plain(lit - 0.5) - plain(dim - 0.5)).abs().mean() > 5 * (z - z_dim).abs().mean()
    assert (trunk(_frames(1).float() / 255.0 - 0.5) - z).abs().mean() > 10 * (z - z_dim).abs().mean()
    x = standardise_image(lit)
    assert torch.allclose(x.mean(dim=(-2, -1)), torch.zeros(4, 3), atol=1e-5)
    with pytest.raises(LspeError, match="image_norm"):
        ConvTrunk(image_size=32, image_norm="sometimes")


def test_colour_jitter_relights_each_image_reproducibly_and_zero_is_a_no_op():
    frames = _frames()
    assert color_jitter(frames, 0.0) is frames
    a = color_jitter(frames, 0.3, torch.Generator().manual_seed(5))
    b = color_jitter(frames, 0.3, torch.Generator().manual_seed(5))
    assert torch.equal(a, b) and a.dtype == torch.float32 and a.min() >= -0.5 and a.max() <= 0.5
    ratio = ((a + 0.5) / (frames.float() / 255.0)).mean(dim=(-2, -1))  # one gain per image and channel
    assert ratio.std(dim=0).mean() > 0.02  # images differ in light
    assert not torch.allclose(ratio[:, 0], ratio[:, 2])  # and channels in colour


def test_a_checkpoint_config_without_image_norm_builds_the_plain_trunk():
    model = LSPEModel(ModelConfig(image_size=32, trunk_dim=16, latent_dim=8), seed=0)
    assert not model.trunk.per_image
    assert LSPEModel(ModelConfig(image_size=32, image_norm="per_image"), seed=0).trunk.per_image
