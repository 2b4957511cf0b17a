"""The networks' shapes and the loss terms, on random inputs."""

from __future__ import annotations

import math

import pytest
import torch

from ihvs.errors import ConfigError
from ihvs.losses import Batch, gaussian_kl, ihvs_loss, image_nll, sample
from ihvs.model_config import DEFAULT_MODEL_CONFIG, ModelConfig, load_model_config
from ihvs.networks import IhvsNet, to_input
from ihvs.yamlio import read_yaml, write_yaml

B, G, T = 5, 3, 20


@pytest.fixture
def config() -> ModelConfig:
    return load_model_config().resolved(10.0)


@pytest.fixture
def net(config) -> IhvsNet:
    torch.manual_seed(0)
    return IhvsNet(config)


def random_batch(generator: torch.Generator, u_mm_s: torch.Tensor | None = None) -> Batch:
    def images(n):
        return torch.rand((n, 3, 64, 64), generator=generator)

    u = (torch.rand((B, 2), generator=generator) - 0.5) * 20.0 if u_mm_s is None else u_mm_s
    return Batch(images(B), images(B), u, images(G), images(G), T)


def test_default_config_resolves_goal_spread_from_the_suction_range():
    config = load_model_config()
    assert config.sigma_g_mm.y is None
    resolved = config.resolved(10.0)
    assert resolved.sigma_g_mm.y == pytest.approx(10.0 / math.sqrt(3.0))
    assert resolved.sigma_g_mm.x == config.sigma_g_mm.x
    with pytest.raises(ValueError, match="unresolved"):
        IhvsNet(config)


def test_config_refuses_a_std_floor_above_the_transition_noise(tmp_path):
    document = read_yaml(DEFAULT_MODEL_CONFIG)
    document["std_floor_mm"] = 0.5
    document["sigma_x_mm"] = 0.1
    write_yaml(tmp_path / "bad.yaml", document)
    with pytest.raises(ConfigError, match="std_floor_mm"):
        load_model_config(tmp_path / "bad.yaml")


def test_config_refuses_unknown_keys_naming_the_line(tmp_path):
    document = read_yaml(DEFAULT_MODEL_CONFIG)
    document["training"]["learnin_rate"] = 0.1
    write_yaml(tmp_path / "typo.yaml", document)
    with pytest.raises(ConfigError, match=r"line \d+, training.learnin_rate: unknown key"):
        load_model_config(tmp_path / "typo.yaml")


def test_shapes_of_every_network(net, config):
    images = torch.rand(B, 3, 64, 64)
    mean, std = net.encode_hand(images)
    assert mean.shape == std.shape == (B, 2)
    assert torch.all(std >= config.std_floor_mm)
    z, z_std = net.encode_inhand(images)
    assert z.shape == z_std.shape == (B, config.z_dim)
    goal, goal_std = net.predict_goal(z)
    assert goal.shape == goal_std.shape == (B, 2)
    for decoded in (net.decode_hand(mean).detach(), net.decode_inhand(z).detach()):
        assert decoded.shape == (B, 3, 64, 64)
        assert float(decoded.min()) >= 0.0 and float(decoded.max()) <= 1.0


def test_the_paper_heads_have_two_hidden_layers_of_16_leaky_units(net):
    layers = list(net.hand_encoder.head.net)
    linear = [m for m in layers if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in linear[:-1]] == [16, 16]
    assert sum(isinstance(m, torch.nn.LeakyReLU) for m in layers) == 2


def test_to_input_scales_uint8_and_checks_the_shape():
    images = torch.full((2, 64, 64, 3), 255, dtype=torch.uint8)
    out = to_input(images)
    assert out.shape == (2, 3, 64, 64) and float(out.max()) == 1.0
    with pytest.raises(ValueError, match="64 x 64 x 3"):
        to_input(torch.zeros(2, 32, 32, 3, dtype=torch.uint8))


def test_std_floor_holds_when_the_head_asks_for_zero(net, config):
    last = net.hand_encoder.head.net[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(-1e4)
    _, std = net.encode_hand(torch.rand(2, 3, 64, 64))
    assert torch.allclose(std, torch.full_like(std, config.std_floor_mm))
    kl = gaussian_kl((torch.zeros(2, 2), std), (torch.zeros(2, 2), torch.full((2, 2), config.sigma_x_mm)))
    assert torch.all(torch.isfinite(kl))


def test_gaussian_kl_matches_torch_distributions():
    g = torch.Generator().manual_seed(1)
    mq, mp = torch.randn(7, 3, generator=g), torch.randn(7, 3, generator=g)
    sq, sp = torch.rand(7, 3, generator=g) + 0.1, torch.rand(7, 3, generator=g) + 0.1
    expected = torch.distributions.kl_divergence(torch.distributions.Normal(mq, sq), torch.distributions.Normal(mp, sp)).sum(-1)
    assert torch.allclose(gaussian_kl((mq, sq), (mp, sp)), expected, atol=1e-5)
    assert torch.allclose(gaussian_kl((mq, sq), (mq, sq)), torch.zeros(7), atol=1e-6)


def test_image_nll_matches_torch_distributions():
    g = torch.Generator().manual_seed(2)
    target, mean = torch.rand(4, 3, 64, 64, generator=g), torch.rand(4, 3, 64, 64, generator=g)
    expected = -torch.distributions.Normal(mean, 0.1).log_prob(target).flatten(1).sum(-1)
    assert torch.allclose(image_nll(target, mean, 0.1), expected, rtol=1e-4)


def test_loss_terms_are_finite_and_combine_per_episode(net):
    batch = random_batch(torch.Generator().manual_seed(3))
    loss_1, terms = ihvs_loss(net, batch, 1.0, torch.Generator().manual_seed(4))
    loss_half, terms_half = ihvs_loss(net, batch, 0.5, torch.Generator().manual_seed(4))
    assert set(terms) == {"rec_x", "kl_x", "rec_z", "rec_g", "kl_goal", "kl_goal_prior", "kl_pred_prior"}
    assert all(torch.isfinite(v) for v in terms.values())
    for name in terms:
        assert torch.allclose(terms[name], terms_half[name])
    kl_sum = T * terms["kl_x"] + terms["kl_goal"] + terms["kl_goal_prior"] + terms["kl_pred_prior"]
    assert torch.allclose(loss_1 - loss_half, 0.5 * kl_sum, rtol=1e-4)
    recon = T * terms["rec_x"] + terms["rec_z"] + terms["rec_g"]
    assert torch.allclose(loss_1, recon + kl_sum, rtol=1e-5)


def test_transition_prior_is_centred_on_x_t_plus_dt_u_t(net, config):
    """Recompute KL(q(x_{t+1} | I_{t+1}) || N(x_t + dt u_t, sigma_x^2)) by hand: the prior mean must
    come from I_t (not I_{t+1}) and the velocity of the same transition."""
    batch = random_batch(torch.Generator().manual_seed(5))
    _, terms = ihvs_loss(net, batch, 1.0, torch.Generator().manual_seed(6))
    g = torch.Generator().manual_seed(6)
    with torch.no_grad():
        q_t, q_next = net.encode_hand(batch.hand_t), net.encode_hand(batch.hand_next)
        x_t = sample(q_t, g)
        sample(q_next, g)
        prior = (x_t + config.dt_s * batch.u_mm_s, torch.full((B, 2), config.sigma_x_mm))
        expected = gaussian_kl(q_next, prior).mean()
        # u of the neighbouring transition (an off-by-one in the command's time index):
        shifted = gaussian_kl(q_next, (x_t + config.dt_s * batch.u_mm_s.roll(1, 0), prior[1])).mean()
    assert torch.allclose(terms["kl_x"], expected, rtol=1e-4)
    assert not torch.allclose(terms["kl_x"], shifted, rtol=1e-2)


def test_loss_gradients_reach_every_network(net):
    loss, _ = ihvs_loss(net, random_batch(torch.Generator().manual_seed(7)), 1.0, torch.Generator().manual_seed(8))
    loss.backward()
    for name in ("hand_encoder", "inhand_encoder", "goal_predictor", "hand_decoder", "inhand_decoder"):
        grads = [p.grad for p in getattr(net, name).parameters()]
        assert all(g is not None for g in grads), name
        assert sum(float(g.abs().sum()) for g in grads) > 0, name


def test_shifting_the_origin_moves_every_position_and_nothing_else(net):
    images = torch.rand(4, 3, 64, 64)
    z = torch.randn(4, net.config.z_dim)
    with torch.no_grad():
        before, std_before = net.encode_hand(images)
        goal_before, _ = net.predict_goal(z)
        decoded_before = net.decode_hand(before)
        offset = torch.tensor([3.5, -12.0])
        net.shift_origin(offset)
        after, std_after = net.encode_hand(images)
        goal_after, _ = net.predict_goal(z)
        decoded_after = net.decode_hand(after)
    assert torch.allclose(after, before - offset, atol=1e-4)
    assert torch.allclose(goal_after, goal_before - offset, atol=1e-4)
    assert torch.allclose(std_after, std_before)
    assert torch.allclose(decoded_after, decoded_before, atol=1e-5)
