"""The maths of the representation: MICo distance, Eq. 4, Eq. 5, Eq. 7, EMA, DDIM, diagnostics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from lspe_offline.model.diagnostics import effective_rank, holdout_split, latent_std, ridge_r2
from lspe_offline.model.diffusion import (
    cosine_alpha_bar,
    ddim_timesteps,
    forward_diffuse,
    predict_x0,
)
from lspe_offline.model.dspn import DSPN
from lspe_offline.model.encoder import random_shift
from lspe_offline.model.lspe import LSPEModel, ModelConfig
from lspe_offline.model.objectives import (
    dspn_loss,
    ema_update,
    inverse_dynamics_loss,
    mico_distance,
    temporal_bisimulation_loss,
)
from lspe_offline.model.pretrain import PretrainConfig, compute_losses, train_step

SMALL = dict(image_size=32, conv_channels=8, conv_layers=2, trunk_dim=16, latent_dim=8,
             fusion_hidden=32, dspn_hidden=64, dspn_layers=2, inverse_hidden=32)


def synthetic_batch(batch_size: int = 16, size: int = 32, seed: int = 0) -> dict[str, torch.Tensor]:
    """A window batch with exactly the keys, dtypes and shapes of ``WindowSampler``'s."""
    g = torch.Generator().manual_seed(seed)

    def img() -> torch.Tensor:
        return torch.randint(0, 256, (batch_size, 3, size, size), generator=g, dtype=torch.uint8)

    def ones() -> torch.Tensor:
        return torch.ones(batch_size)

    return {
        "obs_t": img(), "obs_t1": img(), "obs_tk": img(), "obs_tk1": img(),
        "mask_t1": ones(), "mask_tk": ones(), "mask_tk1": ones(),
        "action": torch.randn(batch_size, 2, generator=g),
        "reward": (torch.rand(batch_size, generator=g) < 0.2).float(),
        "done": torch.zeros(batch_size),
        "goal": torch.randn(batch_size, 2, generator=g),
        "state": torch.randn(batch_size, 2, generator=g),
        "pose": torch.randn(batch_size, 3, generator=g),
        "index": torch.arange(batch_size, dtype=torch.int64),
        "episode": torch.zeros(batch_size, dtype=torch.int64),
    }


# --- MICo distance and Eq. 7 ----------------------------------------------------------

def test_mico_distance_properties():
    g = torch.Generator().manual_seed(0)
    x, y = torch.randn(64, 8, generator=g), torch.randn(64, 8, generator=g)
    d_xy, d_yx = mico_distance(x, y, beta=0.1), mico_distance(y, x, beta=0.1)
    assert torch.allclose(d_xy, d_yx)
    assert (d_xy >= 0).all()
    # Diffuse metric: the self-distance is the squared norm, not zero.
    assert torch.allclose(mico_distance(x, x, beta=0.1), x.pow(2).sum(-1), atol=1e-3)
    # The angle term is β·π for opposite vectors and independent of scale.
    assert torch.allclose(mico_distance(x, -x, beta=0.5), x.pow(2).sum(-1) + 0.5 * math.pi, atol=1e-3)
    assert torch.allclose(mico_distance(x, 3 * x, beta=0.0), 5 * x.pow(2).sum(-1))
    # Finite gradient even at the self-pair, where acos would blow up.
    x.requires_grad_(True)
    mico_distance(x, x.detach(), beta=0.1).sum().backward()
    assert torch.isfinite(x.grad).all()


def test_bisimulation_loss_is_zero_when_targets_match_by_construction():
    g = torch.Generator().manual_seed(1)
    gamma, beta, c = 0.9, 0.1, 0.5
    u = torch.randn(2, 6, generator=g)
    u_next = c * u  # same angle, smaller norms
    partner = torch.tensor([1, 0])
    d_online = mico_distance(u[:1], u[1:], beta)
    d_next = mico_distance(u_next[:1], u_next[1:], beta)
    reward = torch.tensor([0.0, float(d_online - gamma * d_next)])
    assert reward[1] > 0
    loss = temporal_bisimulation_loss(u, u_next, reward, partner, gamma, beta)
    assert float(loss) < 1e-10
    assert float(temporal_bisimulation_loss(u, u_next, reward + torch.tensor([0, 0.3]), partner,
                                            gamma, beta)) == pytest.approx(0.09, rel=1e-4)


def test_bisimulation_target_side_carries_no_gradient():
    u = torch.randn(8, 4, requires_grad=True)
    u_next = torch.randn(8, 4, requires_grad=True)
    loss = temporal_bisimulation_loss(u, u_next, torch.zeros(8), torch.randperm(8), 0.99, 0.1)
    loss.backward()
    assert u.grad is not None and u_next.grad is None


def test_ema_update_maths():
    torch.manual_seed(0)
    online, target = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    before = [p.detach().clone() for p in target.parameters()]
    ema_update(target, online, tau=0.99)
    for p_t, p_b, p_o in zip(target.parameters(), before, online.parameters()):
        assert torch.allclose(p_t, 0.99 * p_b + 0.01 * p_o)
    for _ in range(2000):
        ema_update(target, online, tau=0.99)
    for p_t, p_o in zip(target.parameters(), online.parameters()):
        assert torch.allclose(p_t, p_o, atol=1e-6)


def test_inverse_dynamics_loss_masks_missing_next_frames():
    head = torch.nn.Linear(4, 2)
    u = torch.randn(3, 2)
    action = torch.randn(3, 2)
    mask = torch.tensor([1.0, 0.0, 1.0])
    full = (head(torch.cat([u, u], -1)) - action).pow(2).mean(-1)
    assert float(inverse_dynamics_loss(head, u, u, action, mask).detach()) == pytest.approx(
        float((full[0] + full[2]).detach() / 2), rel=1e-6)


def test_bisimulation_is_terminal_where_a_next_state_is_past_the_episode_end():
    """Eq. 7 with ``next_valid``: no γ·d(ū_{i+1}, ū_{j+1}) for a pair where i's or j's s_{t+1} is missing."""
    g = torch.Generator().manual_seed(2)
    u, u_next = torch.randn(8, 5, generator=g), torch.randn(8, 5, generator=g)
    reward = (torch.rand(8, generator=g) < 0.3).float()
    partner = torch.randperm(8, generator=g)
    plain = temporal_bisimulation_loss(u, u_next, reward, partner, 0.9, 0.1)
    # Inside episodes (all valid): exactly today's loss.
    assert torch.equal(temporal_bisimulation_loss(u, u_next, reward, partner, 0.9, 0.1,
                                                  next_valid=torch.ones(8)), plain)
    # Crossing an episode end: another loss, and the one a done flag gives.
    valid = torch.tensor([1.0, 0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 1.0])
    masked = temporal_bisimulation_loss(u, u_next, reward, partner, 0.9, 0.1, next_valid=valid)
    assert abs(float(masked - plain)) > 1e-3
    both = valid * valid[partner]
    online = mico_distance(u, u[partner], 0.1)
    target = (reward - reward[partner]).abs() + 0.9 * both * mico_distance(u_next, u_next[partner], 0.1)
    torch.testing.assert_close(masked, (online - target).pow(2).mean())
    # Every pair terminal: the target is |r_i − r_j| alone, as with γ = 0.
    torch.testing.assert_close(
        temporal_bisimulation_loss(u, u_next, reward, partner, 0.9, 0.1, next_valid=torch.zeros(8)),
        temporal_bisimulation_loss(u, u_next, reward, partner, 0.0, 0.1))


def test_dspn_loss_trains_only_on_windows_whose_future_is_in_the_episode():
    """Eq. 5 with ``valid``: the loss on the valid items alone, noise and all."""
    dspn = DSPN(dim=4, hidden=16, layers=1, num_steps=100)
    g = torch.Generator().manual_seed(0)
    target, cond = torch.randn(10, 4, generator=g), torch.randn(10, 4, generator=g)
    valid = torch.tensor([1.0, 1.0, 0.0, 1.0, 0.0, 1.0, 1.0, 1.0, 0.0, 1.0])
    keep = valid.bool()

    def loss(*args, **kw):
        return dspn_loss(dspn, *args, generator=torch.Generator().manual_seed(7), **kw)

    with torch.no_grad():
        plain = loss(target, cond)
        assert torch.equal(loss(target, cond, valid=torch.ones(10)), plain)
        masked = loss(target, cond, valid=valid)
        assert torch.equal(masked, loss(target[keep], cond[keep]))
        assert abs(float(masked - plain)) > 1e-4
    # No valid item: zero, and still a loss one can step on.
    none = loss(target, cond, valid=torch.zeros(10))
    assert float(none.detach()) == 0.0
    none.backward()
    assert dspn.out[1].weight.grad is not None


class _Frames:
    """The decoded-dataset fields ``windows.gather`` reads: two episodes of 6 and 5 frames."""

    def __init__(self, size: int = 32):
        g = np.random.default_rng(0)
        lengths = [6, 5]
        n = sum(lengths)
        self.episode_index = np.repeat(np.arange(2), lengths)
        self.episode_last = np.repeat(np.cumsum(lengths) - 1, lengths)
        self.images = g.integers(0, 256, (n, size, size, 3), dtype=np.uint8)
        self.action = g.normal(size=(n, 2)).astype(np.float32)
        self.reward = np.zeros(n, np.float32)
        self.done = np.zeros(n, bool)
        self.goal = g.normal(size=(n, 2)).astype(np.float32)
        self.state = g.normal(size=(n, 2)).astype(np.float32)
        self.pose = g.normal(size=(n, 3)).astype(np.float32)

    def __len__(self) -> int:
        return len(self.images)


def test_frames_double_offers_only_what_a_decoded_dataset_has(duck_typed):
    from lspe_offline.data.cache import DecodedDataset

    duck_typed(_Frames(), DecodedDataset)


@pytest.mark.parametrize("encoder,future", [("lspe", "onestep"), ("lspe", "ddim"), ("mico", "onestep")])
def test_pretraining_losses_honour_episode_ends(encoder, future):
    """A window batch across an episode end: on every path its masks keep Eq. 5 off the clamped
    futures and the inverse head off missing successors; Eq. 7 bootstraps a last frame from itself."""
    from lspe_offline.data.windows import gather

    frames = _Frames()
    # Horizon 2: frames 4 and 5 of episode 0 (and 9, 10 of episode 1) have no t+2; 5 and 10 no t+1.
    batch = gather(frames, np.array([0, 1, 4, 5, 6, 9, 10, 2]), horizon=2)
    assert batch["mask_t1"].tolist() == [1, 1, 1, 0, 1, 1, 0, 1]
    assert batch["mask_tk"].tolist() == [1, 1, 0, 0, 1, 0, 0, 1]
    assert torch.equal(batch["obs_tk"][2], batch["obs_t1"][2])  # clamped to the last frame, 5
    assert torch.equal(batch["obs_t1"][3], batch["obs_t"][3])  # a last frame is its own successor
    cfg = PretrainConfig(encoder=encoder, train_future=future, augment_pad=2, **SMALL)
    model = LSPEModel(cfg.model_config(), seed=0)

    def losses(b):
        _, parts = compute_losses(model, b, cfg, torch.Generator().manual_seed(0))
        return {k: float(v.detach()) for k, v in parts.items() if k.startswith("loss/")}

    masked = losses(batch)
    no_tk = losses({**batch, "mask_tk": torch.ones(8)})
    no_t1 = losses({**batch, "mask_t1": torch.ones(8)})
    assert masked["loss/dspn"] != no_tk["loss/dspn"]
    # mask_t1 acts after Eq. 5, so it leaves Eq. 5 (and its noise) alone; Eq. 7 does not read it
    # (the absorbing last frame, see pretrain's docstring); the inverse-dynamics head does.
    assert masked["loss/dspn"] == no_t1["loss/dspn"] and masked["loss/bisim"] == no_t1["loss/bisim"]
    assert abs(masked["loss/inverse"] - no_t1["loss/inverse"]) > 1e-7
    # A batch inside the episodes: its masks are all ones and change nothing.
    inside = gather(frames, np.array([0, 1, 2, 6, 7, 2, 1, 0]), horizon=2)
    assert all(bool((inside[k] == 1).all()) for k in ("mask_t1", "mask_tk", "mask_tk1"))
    assert losses(inside) == losses({**inside, **{k: torch.ones(8) for k in ("mask_t1", "mask_tk")}})


# --- the diffusion process (Eq. 4-5) and DDIM -------------------------------------

def test_cosine_schedule_shape_and_ends():
    ab = cosine_alpha_bar(100)
    assert ab.shape == (101,) and ab[0] == 1.0
    assert (ab[1:] < ab[:-1]).all()
    assert ab[1] > 0.999 and ab[-1] < 1e-4
    assert ddim_timesteps(100, 10) == [91, 81, 71, 61, 51, 41, 31, 21, 11, 1]


def test_forward_process_statistics_match_eq4():
    ab = cosine_alpha_bar(100)
    g = torch.Generator().manual_seed(0)
    x0 = torch.tensor([1.5, -2.0, 0.5])
    draws = 40_000
    for level in (1, 30, 60, 95):
        n = torch.full((draws,), level, dtype=torch.long)
        noise = torch.randn(draws, 3, generator=g)
        x = forward_diffuse(ab, x0.expand(draws, 3), n, noise)
        a = float(ab[level])
        assert torch.allclose(x.mean(0), math.sqrt(a) * x0, atol=0.03)
        assert torch.allclose(x.var(0), torch.full((3,), 1 - a), atol=0.03)
        # Inverting Eq. 4 with the true noise gives x0 back.
        assert torch.allclose(predict_x0(ab, x, n, noise), x0.expand(draws, 3), atol=1e-3)


def test_dspn_loss_is_eq5_by_hand():
    """Eq. 5 written out: n uniform on 1..N and ε ~ N(0, I) from the loss's generator, x_n from Eq. 4,
    and the mean squared gap between ε and the untrained network's own ε_ψ(x_n, z_t, n)."""
    dspn = DSPN(dim=3, hidden=8, layers=1, num_steps=100)
    g = torch.Generator().manual_seed(0)
    target, cond = torch.randn(16, 3, generator=g), torch.randn(16, 3, generator=g)
    levels, _ = dspn.draw_noise(20_000, torch.Generator().manual_seed(1), "cpu")
    assert int(levels.min()) == 1 and int(levels.max()) == 100 and len(levels.unique()) == 100
    n, noise = dspn.draw_noise(16, torch.Generator().manual_seed(5), "cpu")
    a = dspn.alpha_bar[n].unsqueeze(-1)
    x_n = a.sqrt() * target + (1 - a).sqrt() * noise
    with torch.no_grad():
        by_hand = (dspn.epsilon(x_n, cond, n) - noise).pow(2).mean()
        loss = dspn_loss(dspn, target, cond, torch.Generator().manual_seed(5))
    assert float(by_hand) > 0.1  # an untrained network: far from the answer, so the match says something
    torch.testing.assert_close(loss, by_hand, rtol=1e-6, atol=0)


def test_ddim_returns_m_samples_of_the_right_shape():
    model = LSPEModel(ModelConfig(**SMALL), seed=0)
    obs = torch.randint(0, 256, (5, 3, 32, 32), dtype=torch.uint8)
    z = model.encode(obs)
    s1 = model.sample_future(z, num_samples=7, ddim_steps=4, generator=torch.Generator().manual_seed(3))
    s2 = model.sample_future(z, num_samples=7, ddim_steps=4, generator=torch.Generator().manual_seed(3))
    assert s1.shape == (5, 7, 16) and torch.equal(s1, s2)
    assert not torch.allclose(s1[:, 0], s1[:, 1])
    out = model.future_aware(obs, num_samples=6, ddim_steps=3)
    assert out["z"].shape == (5, 16) and out["samples"].shape == (5, 6, 16)
    assert out["u"].shape == (5, 8) and out["u_samples"].shape == (5, 6, 8)
    assert model.fuse(z, out["samples"]).shape == (5, 6, 8)
    assert model.latent_dim == 8 and model.trunk_dim == 16


def test_ddim_covers_both_modes_of_a_bimodal_conditional():
    """The paper's argument for a diffusion predictor: regression would put every sample between the modes."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    dspn = DSPN(dim=2, hidden=64, layers=2, time_dim=32, num_steps=100)
    opt = torch.optim.Adam(dspn.parameters(), lr=2e-3)

    def draw(n: int) -> tuple[torch.Tensor, torch.Tensor]:
        c = torch.randint(0, 2, (n,), generator=g).float() * 2 - 1
        side = torch.randint(0, 2, (n,), generator=g).float() * 2 - 1
        x = torch.stack([1.5 * side, 0.5 * c], -1) + 0.1 * torch.randn(n, 2, generator=g)
        return x, torch.stack([c, torch.zeros_like(c)], -1)

    for _ in range(400):
        x, cond = draw(256)
        loss = dspn_loss(dspn, x, cond, g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        cond = torch.tensor([[1.0, 0.0], [-1.0, 0.0]])
        s = dspn.sample(cond, num_samples=400, ddim_steps=10, generator=torch.Generator().manual_seed(1))
    for row, c in enumerate((1.0, -1.0)):
        first = s[row, :, 0]
        upper, lower = (first > 0.75).float().mean(), (first < -0.75).float().mean()
        assert upper > 0.25 and lower > 0.25, (upper, lower)
        assert (first.abs() < 0.5).float().mean() < 0.15
        assert float(s[row, :, 1].median()) == pytest.approx(0.5 * c, abs=0.2)


# --- encoder, fusion, checkpoint ------------------------------------------------------

def test_random_shift_is_a_seeded_integer_crop():
    obs = torch.randint(0, 256, (4, 3, 16, 16), dtype=torch.uint8)
    assert torch.equal(random_shift(obs, 0), obs)
    a = random_shift(obs, 2, torch.Generator().manual_seed(0))
    b = random_shift(obs, 2, torch.Generator().manual_seed(0))
    assert a.dtype == torch.uint8 and a.shape == obs.shape and torch.equal(a, b)
    # Every shifted image's interior is a translate of the original.
    g = torch.Generator().manual_seed(0)
    dx = torch.randint(0, 5, (4,), generator=g)
    dy = torch.randint(0, 5, (4,), generator=g)
    for i in range(4):
        ox, oy = int(dx[i]) - 2, int(dy[i]) - 2
        assert torch.equal(a[i, :, 4:12, 4:12], obs[i, :, 4 + oy:12 + oy, 4 + ox:12 + ox])


def test_mico_encoder_ignores_the_future_but_keeps_a_predictive_spread():
    obs = torch.randint(0, 256, (3, 3, 32, 32), dtype=torch.uint8)
    for encoder in ("lspe", "mico"):
        model = LSPEModel(ModelConfig(encoder=encoder, **SMALL), seed=0)
        z = model.encode(obs)
        a, b = model.fuse(z, torch.randn_like(z)), model.fuse(z, torch.randn_like(z))
        assert torch.allclose(a, b) == (encoder == "mico")
        out = model.future_aware(obs, num_samples=4, ddim_steps=2)
        assert out["u_samples"].std(dim=1).mean() > 1e-3


def test_seeded_init_and_save_load_roundtrip(tmp_path):
    cfg = ModelConfig(**SMALL)
    m1, m2 = LSPEModel(cfg, seed=5), LSPEModel(cfg, seed=5)
    for (k, a), b in zip(m1.state_dict().items(), m2.state_dict().values()):
        assert torch.equal(a, b), k
    assert not torch.equal(LSPEModel(cfg, seed=6).trunk.linear.weight, m1.trunk.linear.weight)
    m1.set_action_stats(torch.tensor([0.3, 0.0]), torch.tensor([0.2, 0.5]))
    m1.save(tmp_path / "ckpt", extra_json={"normalization.json": {"a": 1}}, extra_config={"step": 3})
    assert (tmp_path / "ckpt" / "model.safetensors").is_file()
    assert (tmp_path / "ckpt" / "normalization.json").is_file()
    loaded = LSPEModel.load(tmp_path / "ckpt")
    assert loaded.config == cfg
    obs = torch.randint(0, 256, (2, 3, 32, 32), dtype=torch.uint8)
    assert torch.equal(loaded.encode(obs), m1.encode(obs))
    assert torch.equal(loaded.encode_target(obs), m1.encode_target(obs))
    assert torch.equal(loaded.action_std, m1.action_std)


# --- diagnostics -------------------------------------------------------------------

def test_effective_rank_and_std():
    g = torch.Generator().manual_seed(0)
    full = torch.randn(2000, 8, generator=g)
    assert effective_rank(full) == pytest.approx(8, rel=0.05)
    rank1 = torch.randn(500, 1, generator=g) * torch.randn(1, 8, generator=g)
    assert effective_rank(rank1) == pytest.approx(1, abs=1e-3)
    assert latent_std(torch.ones(10, 4)) == 0.0 and effective_rank(torch.ones(10, 4)) == 0.0


def test_ridge_probe_and_episode_split():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(400, 5))
    y = x @ rng.normal(size=(5, 2)) + 0.01 * rng.normal(size=(400, 2))
    assert ridge_r2(x[:300], y[:300], x[300:], y[300:], ridge=1e-3).min() > 0.99
    assert ridge_r2(x[:300], rng.normal(size=(300, 2)), x[300:], y[300:]).max() < 0.1
    episode = np.repeat(np.arange(8), 10)
    train, test = holdout_split(episode, 0.25, seed=0)
    assert not set(episode[train]) & set(episode[test]) and len(set(episode[test])) == 2


# --- the update on a synthetic batch -------------------------------------------------

@pytest.mark.parametrize("encoder,future", [("lspe", "onestep"), ("lspe", "ddim"), ("mico", "onestep")])
def test_train_step_runs_and_lowers_the_loss_on_a_fixed_batch(encoder, future):
    cfg = PretrainConfig(encoder=encoder, train_future=future, augment_pad=0, **SMALL)
    model = LSPEModel(cfg.model_config(), seed=0)
    opt = torch.optim.Adam(model.online_parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(0)
    batch = synthetic_batch()
    first = train_step(model, opt, batch, cfg, g)
    assert set(first) >= {"loss/total", "loss/bisim", "loss/dspn", "loss/inverse",
                          "latent/std_u", "latent/effective_rank_u"}
    for _ in range(40):
        last = train_step(model, opt, batch, cfg, g, measure=False)
    # Random frames have no predictable future, so only the total is sure to fall this early.
    assert last["loss/total"] < first["loss/total"]
    if encoder == "mico":
        assert last["loss/inverse"] < 0.7 * first["loss/inverse"]


@pytest.mark.parametrize("future", ["onestep", "ddim"])
def test_eq7_target_keeps_the_future_predicted_at_step_t(future, monkeypatch):
    """ū_{t+1} = g_target([e_target(s_{t+1}); ẑ_{t+k}]) with ẑ_{t+k} the prediction made from s_t, as
    Eq. 7 writes it: the very ẑ that u_t is fused with, not one predicted from s_{t+1}."""
    cfg = PretrainConfig(encoder="lspe", train_future=future, augment_pad=0, **SMALL)
    model = LSPEModel(cfg.model_config(), seed=0)
    calls: dict[str, list] = {"fuse": [], "fuse_target": []}
    def spy(real, log):
        def recorded(z, z_future):
            log.append((z.detach().clone(), z_future.detach().clone()))
            return real(z, z_future)
        return recorded

    for name, log in calls.items():
        monkeypatch.setattr(model, name, spy(getattr(model, name), log))
    batch = synthetic_batch()
    compute_losses(model, batch, cfg, torch.Generator().manual_seed(0))
    with torch.no_grad():
        z_t, z_t1 = model.encode(batch["obs_t"]), model.encode(batch["obs_t1"])
        zbar_t1 = model.encode_target(batch["obs_t1"])
    [(z_next, target_future)] = calls["fuse_target"]
    torch.testing.assert_close(z_next, zbar_t1)
    online = {("t" if torch.allclose(z, z_t, atol=1e-5) else "t1" if torch.allclose(z, z_t1, atol=1e-5)
               else "?"): f for z, f in calls["fuse"]}
    assert set(online) == {"t", "t1"}
    assert torch.equal(target_future, online["t"]) and torch.equal(online["t1"], online["t"])
    # A prediction made from s_{t+1} is another one: the equality above can fail.
    with torch.no_grad():
        from_next = model.dspn.sample(z_t1, 1, cfg.train_ddim_steps, torch.Generator().manual_seed(0))[:, 0]
        from_now = model.dspn.sample(z_t, 1, cfg.train_ddim_steps, torch.Generator().manual_seed(0))[:, 0]
    assert (from_next - from_now).abs().max() > 1e-3


def test_mico_mode_keeps_dspn_gradients_off_the_encoder():
    cfg = PretrainConfig(encoder="mico", bisim_weight=0.0, inverse_weight=0.0, augment_pad=0, **SMALL)
    model = LSPEModel(cfg.model_config(), seed=0)
    total, _ = compute_losses(model, synthetic_batch(), cfg, torch.Generator().manual_seed(0))
    total.backward()
    assert model.trunk.linear.weight.grad is None or float(model.trunk.linear.weight.grad.abs().sum()) == 0
    assert float(model.dspn.out[1].weight.grad.abs().sum()) > 0
