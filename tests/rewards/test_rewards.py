"""Tests of the exploration reward function (Eqs. 8–11), the RND/ICM baselines and relabel."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from lspe_offline.data.episodes import successor_rows
from lspe_offline.rewards.erf import (
    directional_variance_reward,
    expected_directional_variance_reward,
    normalise_bonus,
    predictive_covariance,
    sample_unit_directions,
    shaped_reward,
)
from lspe_offline.rewards.relabel import RelabelConfig, load_rewards, relabel


# --- stand-ins for the model and data stages -------------------------------------------


class TinyLSPE(torch.nn.Module):
    """The LSPEModel interface on a few random linear maps: enough to exercise relabel.

    D-SPN's spread grows with the image's brightness, so some frames are more
    uncertain than others.
    """

    def __init__(self, hw: int = 40, dz: int = 6, d: int = 5, seed: int = 0):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self._proj = torch.randn(3 * hw * hw, dz, generator=g) / math.sqrt(3 * hw * hw)
        self._g = torch.randn(2 * dz, d, generator=g) / math.sqrt(2 * dz)
        self.latent_dim, self.trunk_dim = d, dz
        self.config = SimpleNamespace(encoder="lspe", horizon=5)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs.float().flatten(1) / 255.0) @ self._proj * 10.0

    def sample_future(self, z, num_samples=8, ddim_steps=10, generator=None, noise=None):
        if noise is None:
            noise = torch.randn(z.shape[0], num_samples, z.shape[1], generator=generator)
        spread = z.abs().mean(-1, keepdim=True).unsqueeze(1)
        return z.unsqueeze(1) + spread * noise

    def fuse(self, z, z_future):
        if z_future.dim() == 3:
            z = z.unsqueeze(1).expand_as(z_future)
        return torch.tanh(torch.cat([z, z_future], -1) @ self._g)

    def future_aware(self, obs, num_samples=8, ddim_steps=10, generator=None, noise=None):
        z = self.encode(obs)
        samples = self.sample_future(z, num_samples, ddim_steps, generator, noise)
        return {"z": z, "samples": samples, "u": self.fuse(z, samples.mean(1)),
                "u_samples": self.fuse(z, samples)}


# --- Eqs. 8-11 ---------------------------------------------------------------------------


def random_psd(b: int, d: int, g: torch.Generator) -> torch.Tensor:
    a = torch.randn(b, d, d, generator=g, dtype=torch.float64)
    return a @ a.transpose(1, 2) / d


def test_eq11_closed_form_equals_monte_carlo_mean_of_eq10():
    g = torch.Generator().manual_seed(1)
    b, d, draws = 6, 5, 200_000
    delta = torch.randn(b, d, generator=g, dtype=torch.float64)
    sigma = random_psd(b, d, g)
    z = sample_unit_directions(draws, d, torch.Generator().manual_seed(2)).double()
    for i in range(b):
        f = directional_variance_reward(delta[i].expand(draws, d), sigma[i].expand(draws, d, d), z)
        closed = expected_directional_variance_reward(delta[i:i + 1], sigma[i:i + 1])[0]
        standard_error = f.std() / math.sqrt(draws)
        assert abs(f.mean() - closed) < 4 * standard_error, (i, float(f.mean()), float(closed))


def test_eq11_is_not_a_trivial_match():
    """The Monte Carlo check above tells Eq. 11's d(d+2) from a wrong d²: the closed form sits within
    4 standard errors of the draws' mean, the same form with d² instead lies many of them away."""
    g = torch.Generator().manual_seed(3)
    d, draws = 4, 100_000
    delta = torch.randn(1, d, generator=g, dtype=torch.float64)
    sigma = random_psd(1, d, g)
    z = sample_unit_directions(draws, d, torch.Generator().manual_seed(4)).double()
    f = directional_variance_reward(delta.expand(draws, d), sigma.expand(draws, d, d), z)
    standard_error = float(f.std()) / math.sqrt(draws)
    closed = float(expected_directional_variance_reward(delta, sigma)[0])
    assert abs(float(f.mean()) - closed) < 4 * standard_error
    wrong = closed * d * (d + 2) / d**2
    assert abs(float(f.mean()) - wrong) > 20 * standard_error


def test_bonus_vanishes_without_displacement_or_uncertainty():
    g = torch.Generator().manual_seed(0)
    d = 7
    delta = torch.randn(3, d, generator=g)
    sigma = random_psd(3, d, g).float()
    z = sample_unit_directions(3, d, g)
    zero_delta = torch.zeros_like(delta)
    zero_sigma = torch.zeros_like(sigma)
    assert torch.all(directional_variance_reward(zero_delta, sigma, z) == 0)
    assert torch.all(directional_variance_reward(delta, zero_sigma, z) == 0)
    assert torch.all(expected_directional_variance_reward(zero_delta, sigma) == 0)
    assert torch.all(expected_directional_variance_reward(delta, zero_sigma) == 0)
    assert torch.all(directional_variance_reward(delta, sigma, z) >= 0)


def test_bonus_grows_with_uncertainty_along_the_displacement():
    d = 6
    delta = torch.tensor([[1.0, 0.5, 0, 0, 0, 0]])
    unit = delta / delta.norm()
    base = 0.1 * torch.eye(d).unsqueeze(0)
    expected, monte_carlo = [], []
    z = sample_unit_directions(20_000, d, torch.Generator().manual_seed(0))
    for c in (0.0, 0.5, 2.0, 8.0):
        sigma = base + c * unit.T @ unit
        expected.append(float(expected_directional_variance_reward(delta, sigma)))
        monte_carlo.append(float(directional_variance_reward(
            delta.expand(len(z), d), sigma.expand(len(z), d, d), z).mean()))
    assert expected == sorted(expected) and expected[-1] > 5 * expected[0]
    assert monte_carlo == sorted(monte_carlo)
    # Uncertainty orthogonal to Δ raises the bonus far less than along it.
    ortho = torch.zeros(1, d)
    ortho[0, 2] = 1.0
    across = float(expected_directional_variance_reward(delta, base + 8.0 * ortho.T @ ortho))
    assert across < expected[-1] / 2


def test_eq9_shapes_and_maths():
    """Σ_t is each row's sample covariance over its M samples. (Eq. 8 is a difference; what can go
    wrong there is which u_{t+1} it takes: ``test_eq8_takes_u_next_with_its_own_samples``.)"""
    g = torch.Generator().manual_seed(0)
    samples = torch.randn(4, 8, 3, generator=g)
    sigma = predictive_covariance(samples)
    assert sigma.shape == (4, 3, 3)
    for i in range(4):
        torch.testing.assert_close(sigma[i], torch.cov(samples[i].T))
    with pytest.raises(ValueError):
        predictive_covariance(samples[:, :1])


def test_unit_directions_are_unit_and_seeded():
    a = sample_unit_directions(10, 5, torch.Generator().manual_seed(3))
    b = sample_unit_directions(10, 5, torch.Generator().manual_seed(3))
    c = sample_unit_directions(10, 5, torch.Generator().manual_seed(4))
    torch.testing.assert_close(a.norm(dim=-1), torch.ones(10))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_normalise_and_shape():
    f = torch.tensor([0.0, 2.0, 4.0, 100.0])
    valid = torch.tensor([True, True, True, False])
    normalised, std = normalise_bonus(f, valid)
    assert std == pytest.approx(2.0)
    torch.testing.assert_close(normalised, f / 2.0)
    assert normalise_bonus(torch.zeros(5))[1] == 1.0
    torch.testing.assert_close(shaped_reward(torch.ones(4), normalised, 0.5), 1 + 0.5 * f / 2.0)


def test_successor_rows_respects_episodes_and_order():
    episode = np.array([1, 1, 0, 0, 1])
    frame = np.array([1, 0, 0, 1, 2])
    assert successor_rows(episode, frame).tolist() == [4, 0, 3, -1, -1]


# --- relabel --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def data_and_model(tiny_dataset):
    return tiny_dataset(length=12, hw=40), TinyLSPE()


def run_relabel(tmp_path, data_and_model, **kw):
    data, model = data_and_model
    cfg = RelabelConfig(out=tmp_path / f"r{len(list(tmp_path.iterdir()))}", device="cpu",
                        batch_size=7, progress=False, **kw)
    return relabel(cfg, dataset=data, model=model), cfg


def test_relabel_is_reproducible_from_its_seed(tmp_path, data_and_model):
    a, _ = run_relabel(tmp_path, data_and_model, seed=5)
    b, _ = run_relabel(tmp_path, data_and_model, seed=5)
    c, _ = run_relabel(tmp_path, data_and_model, seed=6)
    np.testing.assert_array_equal(a.reward, b.reward)
    assert not np.allclose(a.columns["bonus"], c.columns["bonus"])


def test_relabel_output_folder_and_episode_ends(tmp_path, data_and_model):
    result, cfg = run_relabel(tmp_path, data_and_model, beta=0.5, direction="expected")
    data, _ = data_and_model
    last = data.frame_index == data.frame_index.max()
    assert np.all(result.columns["bonus"][last] == 0)
    assert np.all(result.columns["bonus"][~last] > 0)
    np.testing.assert_allclose(result.reward,
                               data.reward + 0.5 * result.columns["bonus_normalised"], rtol=1e-6)
    assert np.std(result.columns["bonus_normalised"][~last], ddof=1) == pytest.approx(1.0, rel=1e-4)
    import pyarrow.parquet as pq

    table = pq.read_table(cfg.out / "rewards.parquet")
    assert table.column_names == ["index", "episode_index", "frame_index", "task_reward", "bonus",
                                  "bonus_normalised", "reward"]
    back = load_rewards(cfg.out)
    np.testing.assert_array_equal(back.reward, result.reward)
    assert back.meta["beta"] == 0.5 and back.meta["direction"] == "expected"
    assert back.meta["normaliser"] == pytest.approx(result.meta["normaliser"])
    assert (cfg.out / "config.yaml").is_file()


def test_relabel_batching_does_not_change_the_expected_bonus_maths(tmp_path, data_and_model):
    """Frames waiting across a batch boundary for their successor are scored like the others."""
    data, model = data_and_model
    out = {}
    for bs in (5, 48):
        cfg = RelabelConfig(out=tmp_path / f"b{bs}", device="cpu", batch_size=bs, progress=False,
                            direction="expected", num_samples=2)
        # A spread-free model makes the bonus independent of the D-SPN noise order.
        frozen = TinyLSPE()
        frozen.sample_future = lambda z, num_samples=8, ddim_steps=10, generator=None, noise=None: (
            z.unsqueeze(1) + torch.tensor([-1.0, 1.0]).view(1, 2, 1) * z.unsqueeze(1))
        out[bs] = relabel(cfg, dataset=data, model=frozen, write=False).columns["bonus"]
    np.testing.assert_allclose(out[5], out[48], rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("bonus", ["rnd", "icm", "none"])
def test_baseline_bonuses_are_finite_and_normalised(tmp_path, data_and_model, bonus):
    result, _ = run_relabel(tmp_path, data_and_model, bonus=bonus, steps=15, beta=0.2)
    data, _ = data_and_model
    last = data.frame_index == data.frame_index.max()
    bn = result.columns["bonus_normalised"]
    assert np.isfinite(bn).all() and np.all(bn[last] == 0)
    if bonus == "none":
        np.testing.assert_array_equal(result.reward, data.reward)
    else:
        assert np.all(bn[~last] > 0)
        assert result.meta["normaliser"] > 0
        np.testing.assert_allclose(result.reward, data.reward + 0.2 * bn, rtol=1e-6)


def erf_model():
    """A real LSPEModel for 16x16 frames, untrained: what relabel's ERF runs on, small."""
    from lspe_offline.model.lspe import LSPEModel, ModelConfig

    return LSPEModel(ModelConfig(image_size=16, conv_channels=4, conv_layers=2, trunk_dim=6, latent_dim=5,
                                 fusion_hidden=16, dspn_hidden=16, dspn_layers=1, time_embed_dim=8,
                                 inverse_hidden=8), seed=0).eval()


def test_tiny_lspe_offers_only_what_lspe_model_has(duck_typed):
    duck_typed(TinyLSPE(), erf_model())


def test_eq8_takes_u_next_with_its_own_samples(tiny_dataset):
    """Δ_t = u_t − u_{t+1} (Eq. 8) where u_{t+1} = g([z_{t+1}; mean of M samples drawn from z_{t+1}]),
    not Eq. 7's ū_{t+1}, which keeps step t's prediction; on this model the two bonuses differ."""
    from lspe_offline.model.dspn import fixed_start_noise
    from lspe_offline.rewards.relabel import erf_bonus

    model, data, m, steps = erf_model(), tiny_dataset(episodes=2, length=6, hw=16, seed=2), 4, 3
    successor = successor_rows(data.episode_index, data.frame_index)
    bonus = erf_bonus(model, data.images, data.episode_index, data.frame_index, successor, "expected", 0,
                      m, steps, batch_size=4, device="cpu", progress=False, feature_seed=0)
    with torch.no_grad():
        out = model.future_aware(torch.from_numpy(data.images).permute(0, 3, 1, 2), ddim_steps=steps,
                                 noise=fixed_start_noise(model.trunk_dim, m, 0))
        t = np.flatnonzero(successor >= 0)
        nxt = successor[t]
        sigma = predictive_covariance(out["u_samples"][t])
        own = expected_directional_variance_reward(out["u"][t] - out["u"][nxt], sigma).numpy()
        kept = model.fuse(out["z"][nxt], out["samples"][t].mean(1))
        eq7 = expected_directional_variance_reward(out["u"][t] - kept, sigma).numpy()
    np.testing.assert_allclose(bonus[t], own, rtol=1e-4, atol=1e-9)
    # Every transition's Eq. 7-style bonus misses that tolerance tenfold or more (0.8 % to 330 % here).
    assert np.abs(eq7 / own - 1).min() > 1e-3


def test_erf_uses_the_policy_features_u_and_their_fixed_noise(tiny_dataset):
    """Δ_t and Σ_t of the ERF are built on the u the policy sees: u = g([z; mean of M samples from
    the policy's fixed noise]), the same for every frame (common random numbers), whatever the batch."""
    from lspe_offline.model.dspn import fixed_start_noise
    from lspe_offline.policy.features import compute_latents, fixed_noise
    from lspe_offline.rewards.relabel import erf_bonus

    model = erf_model()
    data = tiny_dataset(episodes=3, length=7, hw=16, seed=1)
    shuffle = np.random.default_rng(0).permutation(len(data.images))  # rows not in episode order
    images, episode, frame = data.images[shuffle], data.episode_index[shuffle], data.frame_index[shuffle]
    successor = successor_rows(episode, frame)
    m, steps, seed = 4, 3, 11
    assert torch.equal(fixed_start_noise(model.trunk_dim, m, seed), fixed_noise(model.trunk_dim, m, seed))
    bonus, latents = erf_bonus(model, images, episode, frame, successor, "expected", 0, m, steps,
                               batch_size=5, device="cpu", progress=False, feature_seed=seed,
                               return_latents=True)
    u = latents["u"]
    policy_u = compute_latents(model, images, fixed_noise(model.trunk_dim, m, seed), steps, progress=False)
    np.testing.assert_allclose(u, policy_u, atol=1e-5, rtol=0)
    # Σ_t: the covariance over those very M samples, fused (Eq. 9); Δ_t from the policy's u (Eq. 8).
    obs = torch.from_numpy(images).permute(0, 3, 1, 2)
    with torch.no_grad():
        fused = model.future_aware(obs, ddim_steps=steps, noise=fixed_noise(model.trunk_dim, m, seed))
    has_next = successor >= 0
    delta = torch.from_numpy(policy_u[has_next] - policy_u[successor[has_next]])
    sigma = predictive_covariance(fused["u_samples"][has_next])
    expected = expected_directional_variance_reward(delta, sigma)
    np.testing.assert_allclose(bonus[has_next], expected.numpy(), rtol=1e-4, atol=1e-9)
    assert np.all(bonus[~has_next] == 0) and np.all(bonus[has_next] > 0)
    # Another feature seed is other noise, so another u: the comparison above can fail.
    other = erf_bonus(model, images, episode, frame, successor, "expected", 0, m, steps, batch_size=5,
                      device="cpu", progress=False, feature_seed=seed + 1, return_latents=True)[1]["u"]
    assert np.abs(other - policy_u).max() > 1e-3


def test_relabel_records_its_feature_seed(tmp_path, data_and_model):
    a, _ = run_relabel(tmp_path, data_and_model, feature_seed=3, direction="expected")
    b, _ = run_relabel(tmp_path, data_and_model, feature_seed=4, direction="expected")
    assert a.meta["feature_seed"] == 3 and load_rewards(tmp_path / "r0").meta["feature_seed"] == 3
    assert not np.allclose(a.columns["bonus"], b.columns["bonus"])
    assert run_relabel(tmp_path, data_and_model, bonus="none")[0].meta["feature_seed"] is None


# --- what a bonus tracks ------------------------------------------------------------------------


def test_bonus_diagnostics_tell_rarity_from_commonness():
    from lspe_offline.rewards.diagnostics import bonus_diagnostics, cell_visits, rank, spearman

    rng = np.random.default_rng(0)
    # One long episode: 100 frames in a busy cell at the origin, then 120 spread over 6 far cells.
    xy = np.concatenate([rng.uniform(0, 1, (100, 2)), np.repeat(np.arange(2, 8), 20)[:, None]
                         + rng.uniform(0, 1, (120, 2))])
    pose = np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)
    successor = np.append(np.arange(1, len(xy)), -1)
    visits = cell_visits(xy, 1.0)
    assert visits[0] == 100 and visits[-1] == 20
    novelty = np.append(1.0 / visits[1:], 0.0)  # the bonus of t is about the cell of t+1
    rare = bonus_diagnostics(novelty, successor, pose)
    assert rare["rare_common_ratio"] == pytest.approx(5.0) and rare["spearman_visits"] < -0.8
    common = bonus_diagnostics(np.append(visits[1:], 0.0).astype(float), successor, pose)
    assert common["rare_common_ratio"] == pytest.approx(1 / 5) and common["spearman_visits"] > 0.8
    # Motion confounds: a bonus equal to the yaw rate correlates with it, not with speed.
    action = np.stack([rng.uniform(0, 1, len(xy)), rng.uniform(-1, 1, len(xy))], axis=1)
    turn = bonus_diagnostics(np.abs(action[:, 1]), successor, pose, action)
    assert turn["spearman_turn"] > 0.99 and abs(turn["spearman_speed"]) < 0.2
    # Turning where it is busy: a bonus equal to the yaw rate looks rare-averse overall, and
    # holding the turning down (the calmer half of transitions) takes that away.
    # Half the busy cell's transitions turn hard; the rest, and all far ones, are calm.
    hard = (visits >= 100) & (np.arange(len(xy)) % 2 == 0)
    action[:, 1] = np.where(hard, rng.uniform(0.6, 1.0, len(xy)), rng.uniform(0, 0.4, len(xy)))
    confounded = bonus_diagnostics(np.abs(action[:, 1]), successor, pose, action)
    assert confounded["rare_common_ratio"] < 0.55
    assert 0.7 < confounded["rare_common_ratio_low_turn"] < 1.3
    # A constant bonus has no ranks: null in relabel.json, not NaN.
    flat = bonus_diagnostics(np.zeros(len(xy)), successor, pose, action)
    assert flat["spearman_visits"] is None and flat["rare_common_ratio"] is None
    # No poses (or unknown ones): no diagnostics.
    assert bonus_diagnostics(novelty, successor, None) is None
    assert bonus_diagnostics(novelty, successor, np.full_like(pose, np.nan)) is None
    # Ties get their average rank.
    np.testing.assert_array_equal(rank(np.array([3.0, 1.0, 3.0, 2.0])), [3.5, 1.0, 3.5, 2.0])
    assert spearman(np.arange(5.0), -np.arange(5.0)) == pytest.approx(-1.0)
