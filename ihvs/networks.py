"""The networks of ihVS-NVAE (DESIGN.md section 2), as torch modules.

- ``q(x | I)``: hand-image encoder, a small CNN trained from scratch plus a Gaussian MLP head.
- ``q(z | I_z)``: the same shape for the in-hand image.
- ``p(x_g | z)``: the goal predictor, a Gaussian MLP.
- ``p(I | x)`` and ``p(I_z | z)``: decoders (Gaussian pixels with a fixed std).

Shapes: images enter as ``B x 3 x 64 x 64`` float in [0, 1] (``to_input`` converts uint8
``B x 64 x 64 x 3``); Gaussians leave as ``(mean, std)`` pairs of ``B x D``. Positions are in
millimetres.
"""

from __future__ import annotations

import torch
from torch import nn

from ihvs.crop import MODEL_INPUT
from ihvs.model_config import ModelConfig

Gaussian = tuple[torch.Tensor, torch.Tensor]


def to_input(images: torch.Tensor | "np.ndarray") -> torch.Tensor:  # noqa: F821
    """``B x 64 x 64 x 3`` uint8 (numpy or torch) to ``B x 3 x 64 x 64`` float in [0, 1]."""
    tensor = torch.as_tensor(images)
    if tensor.ndim != 4 or tuple(tensor.shape[1:]) != (MODEL_INPUT, MODEL_INPUT, 3):
        raise ValueError(f"expected B x {MODEL_INPUT} x {MODEL_INPUT} x 3 images, got shape {tuple(tensor.shape)}")
    return tensor.permute(0, 3, 1, 2).float().div_(255.0)


def mlp(inputs: int, hidden: int, layers: int, outputs: int, slope: float) -> nn.Sequential:
    """``layers`` hidden layers of ``hidden`` units with LeakyReLU, then a linear output."""
    modules: list[nn.Module] = []
    width = inputs
    for _ in range(layers):
        modules += [nn.Linear(width, hidden), nn.LeakyReLU(slope)]
        width = hidden
    modules.append(nn.Linear(width, outputs))
    return nn.Sequential(*modules)


class GaussianHead(nn.Module):
    """Features to a diagonal Gaussian: mean = scale * raw, std = floor + softplus(raw)."""

    def __init__(self, inputs: int, dim: int, hidden: int, layers: int, slope: float, floor: float, scale: float):
        super().__init__()
        self.dim, self.floor, self.scale = dim, floor, scale
        self.net = mlp(inputs, hidden, layers, 2 * dim, slope)

    def forward(self, features: torch.Tensor) -> Gaussian:
        raw = self.net(features)
        mean, raw_std = raw[:, : self.dim], raw[:, self.dim :]
        return self.scale * mean, self.floor + nn.functional.softplus(raw_std)


class ConvEncoder(nn.Module):
    """64 x 64 RGB to a Gaussian over a ``dim``-vector: stride-2 convs, flatten, Gaussian MLP."""

    def __init__(self, config: ModelConfig, dim: int, floor: float, scale: float):
        super().__init__()
        net = config.network
        layers: list[nn.Module] = []
        channels = 3
        for width in net.encoder_channels:
            layers += [nn.Conv2d(channels, width, kernel_size=4, stride=2, padding=1), nn.LeakyReLU(net.leaky_slope)]
            channels = width
        self.conv = nn.Sequential(*layers, nn.Flatten())
        side = MODEL_INPUT >> len(net.encoder_channels)
        self.head = GaussianHead(channels * side * side, dim, net.hidden_units, net.hidden_layers, net.leaky_slope, floor, scale)

    def forward(self, images: torch.Tensor) -> Gaussian:
        return self.head(self.conv(images))


class ConvDecoder(nn.Module):
    """A ``dim``-vector to the mean image (B x 3 x 64 x 64 in [0, 1]): MLP, then stride-2 deconvs."""

    def __init__(self, config: ModelConfig, dim: int, input_scale: float):
        super().__init__()
        net = config.network
        self.input_scale = input_scale
        self.side = MODEL_INPUT >> len(net.decoder_channels)
        first = net.decoder_channels[0]
        self.first = first
        self.mlp = nn.Sequential(
            mlp(dim, net.decoder_hidden_units, net.hidden_layers, first * self.side * self.side, net.leaky_slope),
            nn.LeakyReLU(net.leaky_slope),
        )
        layers: list[nn.Module] = []
        channels = first
        widths = net.decoder_channels[1:] + [3]
        for i, width in enumerate(widths):
            layers.append(nn.ConvTranspose2d(channels, width, kernel_size=4, stride=2, padding=1))
            if i < len(widths) - 1:
                layers.append(nn.LeakyReLU(net.leaky_slope))
            channels = width
        self.deconv = nn.Sequential(*layers)

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        hidden = self.mlp(latent / self.input_scale)
        return torch.sigmoid(self.deconv(hidden.view(-1, self.first, self.side, self.side)))


class IhvsNet(nn.Module):
    """All networks of ihVS-NVAE. See ``ihvs.losses`` for how they combine into the loss."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        if not config.is_resolved:
            raise ValueError("the model config has sigma_g_mm.y unresolved: call config.resolved(range_mm) first")
        self.config = config
        net = config.network
        scale = net.head_scale_mm
        self.hand_encoder = ConvEncoder(config, config.x_dim, config.std_floor_mm, scale)
        self.inhand_encoder = ConvEncoder(config, config.z_dim, config.z_std_floor, 1.0)
        self.goal_predictor = GaussianHead(
            config.z_dim, config.x_dim, net.hidden_units, net.hidden_layers, net.leaky_slope, config.std_floor_mm, scale
        )
        self.hand_decoder = ConvDecoder(config, config.x_dim, scale)
        self.inhand_decoder = ConvDecoder(config, config.z_dim, 1.0)

    def encode_hand(self, images: torch.Tensor) -> Gaussian:
        """q(x | I): B x 3 x 64 x 64 to mean, std (B x 2, mm)."""
        return self.hand_encoder(images)

    def encode_inhand(self, images: torch.Tensor) -> Gaussian:
        """q(z | I_z): B x 3 x 64 x 64 to mean, std (B x z_dim)."""
        return self.inhand_encoder(images)

    def predict_goal(self, z: torch.Tensor) -> Gaussian:
        """p(x_g | z): B x z_dim to mean, std (B x 2, mm)."""
        return self.goal_predictor(z)

    def decode_hand(self, x: torch.Tensor) -> torch.Tensor:
        """Mean of p(I | x): B x 2 (mm) to B x 3 x 64 x 64."""
        return self.hand_decoder(x)

    def decode_inhand(self, z: torch.Tensor) -> torch.Tensor:
        """Mean of p(I_z | z): B x z_dim to B x 3 x 64 x 64."""
        return self.inhand_decoder(z)

    @torch.no_grad()
    def shift_origin(self, offset_mm: torch.Tensor) -> None:
        """Re-express the latent position in coordinates whose origin is ``offset_mm`` (2,):
        q(x | I) and p(x_g | z) then output ``x - offset``, and p(I | x) takes the new
        coordinates; every image, decoded image and displacement stays exactly as it was."""
        offset = torch.as_tensor(offset_mm, dtype=torch.float32)
        for head in (self.hand_encoder.head, self.goal_predictor):
            head.net[-1].bias[: head.dim] -= offset / head.scale
        first = self.hand_decoder.mlp[0][0]
        first.bias += first.weight @ (offset / self.hand_decoder.input_scale)
