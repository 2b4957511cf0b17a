"""The ihVS-NVAE loss, term by term as DESIGN.md section 2 writes it.

Per episode (T transitions and one goal pair):

    L = sum_t L_x(t) + L_z + KL(q(x_g | I_g) || N(0, sigma_g^2)) + KL(p(x_g | z) || N(0, sigma_g^2))

    L_x(t) = -log p(I_{t+1} | x_{t+1}) + KL(q(x_{t+1} | I_{t+1}) || N(x_t + dt u_t, sigma_x^2)),
             x_t ~ q(x_t | I_t), x_{t+1} ~ q(x_{t+1} | I_{t+1})
    L_z    = -log p(I_z | z) - log p(I_g | x_g) + KL(q(x_g | I_g) || p(x_g | z)),
             z ~ q(z | I_z), x_g ~ p(x_g | z)

A batch holds B transitions and G goal pairs drawn from the same episodes; the estimate of the
per-episode loss is ``T * mean(L_x) + mean(L_z + KL terms)``. ``kl_weight`` (the warm-up factor,
1 after warm-up) multiplies every KL term. ``u_t`` is the velocity commanded for the step from
``I_t`` to ``I_{t+1}``, in mm/s (which form of it: ``ModelConfig.transition_velocity``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ihvs.networks import Gaussian, IhvsNet

LOG_2PI = math.log(2.0 * math.pi)
TERMS = ("rec_x", "kl_x", "rec_z", "rec_g", "kl_goal", "kl_goal_prior", "kl_pred_prior")


@dataclass
class Batch:
    """Model inputs for one step. Images ``N x 3 x 64 x 64`` in [0, 1]; ``u_mm_s`` is ``B x 2``."""

    hand_t: torch.Tensor
    hand_next: torch.Tensor
    u_mm_s: torch.Tensor
    inhand: torch.Tensor
    goal_hand: torch.Tensor
    transitions_per_episode: int

    def __post_init__(self) -> None:
        b = self.hand_t.shape[0]
        if self.hand_next.shape[0] != b or tuple(self.u_mm_s.shape) != (b, 2):
            raise ValueError(f"a batch of {b} transitions needs {b} next images and u of shape ({b}, 2)")
        if self.inhand.shape[0] != self.goal_hand.shape[0]:
            raise ValueError("each in-hand image needs its goal hand image")


def gaussian_kl(q: Gaussian, p: Gaussian) -> torch.Tensor:
    """KL(q || p) of diagonal Gaussians, summed over the last axis."""
    (mq, sq), (mp, sp) = q, p
    ratio = (sq / sp) ** 2
    return 0.5 * (ratio + ((mq - mp) / sp) ** 2 - 1.0 - torch.log(ratio)).sum(-1)


def image_nll(target: torch.Tensor, mean: torch.Tensor, std: float) -> torch.Tensor:
    """-log N(target | mean, std^2) per image, summed over channels and pixels."""
    squared = ((target - mean) / std) ** 2
    return 0.5 * (squared + LOG_2PI).flatten(1).sum(-1) + math.log(std) * squared[0].numel()


def sample(gaussian: Gaussian, generator: torch.Generator | None = None) -> torch.Tensor:
    """Reparameterised draw, so gradients reach mean and std."""
    mean, std = gaussian
    noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
    return mean + std * noise


def ihvs_loss(net: IhvsNet, batch: Batch, kl_weight: float = 1.0, generator: torch.Generator | None = None):
    """The loss to minimise and its unweighted terms (per-sample means, as floats-in-tensors).

    Returns ``(loss, terms)``; ``loss`` is the per-episode estimate with ``kl_weight`` applied.
    """
    config = net.config
    b = batch.hand_t.shape[0]
    sigma_x = torch.full((b, 2), config.sigma_x_mm)
    sigma_g = torch.tensor([config.sigma_g_mm.x, config.sigma_g_mm.y])

    # L_x: both frames of every transition through one encoder pass.
    q_both = net.encode_hand(torch.cat([batch.hand_t, batch.hand_next]))
    q_t = (q_both[0][:b], q_both[1][:b])
    q_next = (q_both[0][b:], q_both[1][b:])
    x_t = sample(q_t, generator)
    x_next = sample(q_next, generator)
    prior_next = (x_t + config.dt_s * batch.u_mm_s, sigma_x)
    rec_x = image_nll(batch.hand_next, net.decode_hand(x_next), config.image_std)
    kl_x = gaussian_kl(q_next, prior_next)

    # L_z and the two goal-prior terms.
    q_z = net.encode_inhand(batch.inhand)
    z = sample(q_z, generator)
    p_goal = net.predict_goal(z)
    x_goal = sample(p_goal, generator)
    q_goal = net.encode_hand(batch.goal_hand)
    rec_z = image_nll(batch.inhand, net.decode_inhand(z), config.image_std)
    rec_g = image_nll(batch.goal_hand, net.decode_hand(x_goal), config.image_std)
    kl_goal = gaussian_kl(q_goal, p_goal)
    prior_goal = (torch.zeros_like(q_goal[0]), sigma_g.expand_as(q_goal[0]))
    kl_goal_prior = gaussian_kl(q_goal, prior_goal)
    kl_pred_prior = gaussian_kl(p_goal, prior_goal)

    terms = {
        "rec_x": rec_x.mean(),
        "kl_x": kl_x.mean(),
        "rec_z": rec_z.mean(),
        "rec_g": rec_g.mean(),
        "kl_goal": kl_goal.mean(),
        "kl_goal_prior": kl_goal_prior.mean(),
        "kl_pred_prior": kl_pred_prior.mean(),
    }
    steps = batch.transitions_per_episode
    loss = steps * (terms["rec_x"] + kl_weight * terms["kl_x"]) + (
        terms["rec_z"] + terms["rec_g"] + kl_weight * (terms["kl_goal"] + terms["kl_goal_prior"] + terms["kl_pred_prior"])
    )
    return loss, terms
