"""Network building blocks: the appendix Table 2 encoder, MLPs and a vectorised ensemble."""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["ConvEncoder", "ConvDecoder", "MLP", "EnsembleMLP", "he_init"]

# Appendix Table 2.
FILTERS = (16, 16, 16, 32, 64, 64)
KERNELS = (3, 4, 4, 4, 4, 4)
STRIDES = (1, 2, 1, 2, 2, 2)
DENSE = (256, 128)


def he_init(module: nn.Module) -> nn.Module:
    """He (Kaiming) initialisation for LeakyReLU(0.2). PyTorch's default init shrinks the
    signal about 1.7x a layer; through the nine layers of the encoder the initial latents
    are ~1e-5 apart, InfoNCE with exp(-d^2) then has no gradient and the latent collapses."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
            nn.init.kaiming_normal_(m.weight, a=0.2, nonlinearity="leaky_relu")
            nn.init.zeros_(m.bias)
    return module


class ConvEncoder(nn.Module):
    """Image (B, C, 64, 64) float in [0, 1] minus the data mean -> (B, out_dim).

    Stride-1 layers pad "same" and stride-2 layers halve the size, so 64x64 ends at 4x4x64.
    """

    def __init__(self, in_channels: int = 3, out_dim: int = 16, image_size: int = 64):
        super().__init__()
        layers: list[nn.Module] = []
        c, size = in_channels, image_size
        for f, k, s in zip(FILTERS, KERNELS, STRIDES):
            if s == 1:  # "same", padded explicitly (asymmetric for even kernels)
                lo = (k - 1) // 2
                layers += [nn.ZeroPad2d((lo, k - 1 - lo, lo, k - 1 - lo)), nn.Conv2d(c, f, k)]
            else:
                layers.append(nn.Conv2d(c, f, k, stride=s, padding=(k - s) // 2))
            layers.append(nn.LeakyReLU(0.2))
            c = f
            size = size if s == 1 else size // s
        self.conv = nn.Sequential(*layers)
        self.flat_dim = c * size * size
        self.head = MLP(self.flat_dim, out_dim, hidden=DENSE)
        he_init(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv(x).flatten(1))


class ConvDecoder(nn.Module):
    """(B, in_dim) -> image (B, C, 64, 64): the encoder mirrored, for the VAE ablations and
    the context autoencoder."""

    def __init__(self, in_dim: int = 16, out_channels: int = 3):
        super().__init__()
        self.fc = MLP(in_dim, 64 * 4 * 4, hidden=tuple(reversed(DENSE)))
        self.deconv = nn.Sequential(
            nn.LeakyReLU(0.2),
            nn.ConvTranspose2d(64, 64, 4, stride=2, padding=1), nn.LeakyReLU(0.2),  # 8
            nn.ConvTranspose2d(64, 32, 4, stride=2, padding=1), nn.LeakyReLU(0.2),  # 16
            nn.ConvTranspose2d(32, 16, 4, stride=2, padding=1), nn.LeakyReLU(0.2),  # 32
            nn.ConvTranspose2d(16, 16, 4, stride=2, padding=1), nn.LeakyReLU(0.2),  # 64
            nn.Conv2d(16, out_channels, 3, padding=1),
        )
        he_init(self)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.deconv(self.fc(z).view(-1, 64, 4, 4))


class MLP(nn.Module):
    """Feed-forward net with LeakyReLU hidden layers and a linear output."""

    def __init__(self, in_dim: int, out_dim: int, hidden: tuple[int, ...] = (64, 64, 64)):
        super().__init__()
        dims = (in_dim, *hidden, out_dim)
        layers: list[nn.Module] = []
        for i in range(len(dims) - 1):
            layers.append(nn.Linear(dims[i], dims[i + 1]))
            if i < len(dims) - 2:
                layers.append(nn.LeakyReLU(0.2))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    def numpy_layers(self) -> list[tuple]:
        """[(W (in, out), b (out,)), ...] float32 numpy, for the planner-side runtime."""
        return [
            (m.weight.detach().cpu().numpy().T.copy(), m.bias.detach().cpu().numpy().copy())
            for m in self.net if isinstance(m, nn.Linear)
        ]


class EnsembleMLP(nn.Module):
    """M independent MLPs evaluated in one batched matmul per layer.

    forward: x (M, B, in_dim) or (B, in_dim) (shared input) -> (M, B, out_dim).
    Each member has its own initialisation seed, so members differ from the start.
    """

    def __init__(self, n_members: int, in_dim: int, out_dim: int,
                 hidden: tuple[int, ...] = (64, 64, 64), seeds: tuple[int, ...] | None = None):
        super().__init__()
        self.n_members = n_members
        dims = (in_dim, *hidden, out_dim)
        seeds = seeds or tuple(range(n_members))
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for i in range(len(dims) - 1):
            w = torch.empty(n_members, dims[i], dims[i + 1])
            b = torch.empty(n_members, 1, dims[i + 1])
            for m, seed in enumerate(seeds):
                g = torch.Generator().manual_seed(int(seed) * 1000 + i)
                bound = 1.0 / math.sqrt(dims[i])
                w[m].uniform_(-bound, bound, generator=g)
                b[m].uniform_(-bound, bound, generator=g)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.n_members, -1, -1)
        n = len(self.weights)
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, w)
            if i < n - 1:
                x = nn.functional.leaky_relu(x, 0.2)
        return x

    def numpy_layers(self) -> list[tuple]:
        """[(W (M, in, out), b (M, 1, out)), ...] float32 numpy."""
        return [(w.detach().cpu().numpy().copy(), b.detach().cpu().numpy().copy())
                for w, b in zip(self.weights, self.biases)]
