"""C51 target projection and n-step returns (pure tensor maths, hand-checked in the tests)."""

from __future__ import annotations

import numpy as np
import torch


def project_distribution(next_probs: torch.Tensor, rewards: torch.Tensor, discounts: torch.Tensor,
                         support: torch.Tensor) -> torch.Tensor:
    """Project the distribution of R + discount * Z onto `support` (Bellemare et al. 2017, Algorithm 1).

    next_probs (B, atoms) of the next state's chosen action; rewards (B,); discounts (B,) = gamma^n * (1 - done);
    support (atoms,) evenly spaced. Returns (B, atoms) target probabilities."""
    v_min, v_max = float(support[0]), float(support[-1])
    atoms = support.numel()
    delta = (v_max - v_min) / (atoms - 1)
    tz = (rewards[:, None] + discounts[:, None] * support[None, :]).clamp(v_min, v_max)  # Tz = R^n + (gamma^n)z
    b = (tz - v_min) / delta  # fractional atom index
    b = b.clamp(0, atoms - 1)  # rounding at v_max must not index past the last atom
    lower, upper = b.floor().long(), b.ceil().long()
    # When b is an integer, lower == upper: give that atom the whole mass.
    lower[(upper > 0) & (lower == upper)] -= 1
    upper[(lower < atoms - 1) & (lower == upper)] += 1
    target = torch.zeros_like(next_probs)
    target.scatter_add_(1, lower, next_probs * (upper.float() - b))
    target.scatter_add_(1, upper, next_probs * (b - lower.float()))
    return target


def n_step_returns(rewards: np.ndarray, dones: np.ndarray, gamma: float,
                   n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each t: R_t^(n) = sum_k gamma^k r_{t+k} over at most n steps, stopping at an episode end.

    Returns (returns (T,), steps used (T,), done within the window (T,)). The bootstrap index is t + steps."""
    length = len(rewards)
    returns = np.zeros(length)
    used = np.zeros(length, np.int64)
    ended = np.zeros(length, bool)
    for t in range(length):
        total, k = 0.0, 0
        while k < n and t + k < length:
            total += gamma**k * rewards[t + k]
            k += 1
            if dones[t + k - 1]:
                ended[t] = True
                break
        returns[t], used[t] = total, k
    return returns, used, ended
