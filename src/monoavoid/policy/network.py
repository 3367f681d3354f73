"""The paper's Rainbow network over the 160-vector: three 128-unit ReLU layers, then value and advantage
streams of two 128-unit layers each, noisy final layers, C51 distributions over `atoms` supports."""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


class NoisyLinear(nn.Module):
    """Factorised Gaussian noisy linear layer (Fortunato et al.): w = mu + sigma * (f(e_out) f(e_in)^T).

    Noise is drawn by `reset_noise()`; `noise_enabled` (default True) decides whether forward uses it, so
    acting can be noisy in eval mode too (tianshou's stock layer drops noise in eval mode; that is the
    pitfall docs/DESIGN.md names)."""

    eps_in: torch.Tensor  # buffers (register_buffer below)
    eps_out: torch.Tensor

    def __init__(self, in_features: int, out_features: int, sigma0: float = 0.5) -> None:
        super().__init__()
        self.in_features, self.out_features = in_features, out_features
        bound = 1 / math.sqrt(in_features)
        self.weight_mu = nn.Parameter(torch.empty(out_features, in_features).uniform_(-bound, bound))
        self.bias_mu = nn.Parameter(torch.empty(out_features).uniform_(-bound, bound))
        self.weight_sigma = nn.Parameter(torch.full((out_features, in_features), sigma0 * bound))
        self.bias_sigma = nn.Parameter(torch.full((out_features,), sigma0 * bound))
        self.register_buffer("eps_in", torch.zeros(in_features))
        self.register_buffer("eps_out", torch.zeros(out_features))
        self.noise_enabled = True
        self.generator: torch.Generator | None = None
        self.reset_noise()

    @staticmethod
    def _scaled(noise: torch.Tensor) -> torch.Tensor:
        return noise.sign() * noise.abs().sqrt()

    def reset_noise(self) -> None:
        self.eps_in.copy_(self._scaled(torch.randn(self.in_features, generator=self.generator)))
        self.eps_out.copy_(self._scaled(torch.randn(self.out_features, generator=self.generator)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.noise_enabled:
            return F.linear(x, self.weight_mu, self.bias_mu)
        weight = self.weight_mu + self.weight_sigma * torch.outer(self.eps_out, self.eps_in)
        bias = self.bias_mu + self.bias_sigma * self.eps_out
        return F.linear(x, weight, bias)


class RainbowNet(nn.Module):
    """Input (B, 160) -> atom probabilities (B, actions, atoms)."""

    def __init__(self, inputs: int = 160, actions: int = 4, atoms: int = 51, hidden: int = 128) -> None:
        super().__init__()
        self.actions, self.atoms = actions, atoms
        self.trunk = nn.Sequential(nn.Linear(inputs, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                   nn.Linear(hidden, hidden), nn.ReLU())
        self.value = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.advantage = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.value_out = NoisyLinear(hidden, atoms)
        self.advantage_out = NoisyLinear(hidden, actions * atoms)

    def noisy_layers(self) -> list[NoisyLinear]:
        return [self.value_out, self.advantage_out]

    def reset_noise(self) -> None:
        for layer in self.noisy_layers():
            layer.reset_noise()

    def set_noise(self, enabled: bool) -> None:
        for layer in self.noisy_layers():
            layer.noise_enabled = enabled

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """Dueling combination per atom: V + A - mean_a A, (B, actions, atoms) logits."""
        h = self.trunk(x)
        value = self.value_out(self.value(h)).view(-1, 1, self.atoms)  # [B, 1, atoms]
        advantage = self.advantage_out(self.advantage(h)).view(-1, self.actions, self.atoms)  # [B, A, atoms]
        return value + advantage - advantage.mean(dim=1, keepdim=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.softmax(self.logits(x), dim=-1)  # [B, A, atoms]
