"""A lean Rainbow agent: double Q, dueling, prioritised replay, n-step returns, C51 and noisy nets.

Measured side by side with tianshou's RainbowDQN (the starting design's default) on the same env:
docs/policy.md, "Side by side with tianshou"; docs/DESIGN.md says why this one is kept."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import cast

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from monoavoid.policy.distributional import project_distribution
from monoavoid.policy.network import RainbowNet
from monoavoid.policy.replay import PrioritizedReplay


@dataclass(frozen=True)
class RainbowConfig:
    atoms: int = 51
    v_min: float | None = None
    """Lower end of the return support. The worst discounted return is about -lambda, and a target below v_min is
    clipped to it, so a support ending above -lambda hides the penalty's size (until 2026-12-17 it was fixed at
    -25, so lambda 30 and 40 trained as lambda ~25). None: -(largest penalty of the schedule + 5) in training
    (`TrainPolicyConfig`; -25 for lambda 20, as the surrogate study chose), -25 elsewhere."""
    v_max: float = 35.0
    gamma: float = 0.99
    n_step: int = 3
    learning_rate: float = 5e-4
    batch_size: int = 64
    target_update_steps: int = 2000
    priority_alpha: float = 0.5
    priority_beta: float = 0.4
    seed: int = 0
    ema_decay: float = 0.9995
    """Polyak average of the online network kept beside it (`ema`), per update: w <- d w + (1 - d) w_online
    (time constant 1 / (1 - d) = 2000 updates); 0 keeps none. Evaluated and shippable beside the raw network."""


class RainbowAgent:
    def __init__(self, config: RainbowConfig = RainbowConfig(), inputs: int = 160, actions: int = 4) -> None:
        self.config = config
        torch.manual_seed(config.seed)
        self.online = RainbowNet(inputs, actions, config.atoms)
        self.target = copy.deepcopy(self.online)
        self.target.set_noise(False)
        self.support = torch.linspace(-25.0 if config.v_min is None else config.v_min, config.v_max, config.atoms)
        self.reset_optimizer()
        self.ema = copy.deepcopy(self.online) if config.ema_decay > 0 else None
        self.updates = 0

    def reset_optimizer(self) -> None:
        """A fresh Adam (Rainbow's eps) over the online network."""
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=self.config.learning_rate, eps=1.5e-4)
        self.fuse_optimizer()

    def fuse_optimizer(self) -> None:
        """Adam's fused CPU kernel: the same update as the per-tensor loop (to rounding) in one call; with the
        foreach averaging and clipping, a whole update 1.16x faster (docs/benchmarks.md). Call again after loading
        a saved state: a checkpoint's param groups carry the flags they were saved with."""
        for group in self.optimizer.param_groups:
            group["foreach"], group["fused"] = None, True

    def q_values(self, features: torch.Tensor, net: RainbowNet | None = None) -> torch.Tensor:
        probs = (net or self.online)(features)  # [B, A, atoms]
        return (probs * self.support).sum(-1)  # [B, A]

    @torch.no_grad()
    def act(self, features: np.ndarray, explore: bool = True) -> np.ndarray:
        """Greedy actions of (B, 160) features; with `explore` the noisy layers draw fresh noise and use it,
        whatever the module's train/eval mode (the pitfall docs/DESIGN.md names)."""
        self.online.set_noise(explore)
        if explore:
            self.online.reset_noise()
        inputs = cast(nn.Linear, self.online.trunk[0]).in_features
        q = self.q_values(torch.as_tensor(features, dtype=torch.float32).reshape(-1, inputs))
        self.online.set_noise(True)
        return q.argmax(dim=1).numpy()

    def target_distribution(self, next_obs: torch.Tensor, rewards: torch.Tensor,
                            discounts: torch.Tensor) -> torch.Tensor:
        """Double Q: the online net picks a* in s', the target net's distribution of a* is projected."""
        with torch.no_grad():
            next_action = self.q_values(next_obs).argmax(dim=1)  # online argmax
            next_probs = self.target(next_obs)[torch.arange(len(next_obs)), next_action]  # target evaluates it
            return project_distribution(next_probs, rewards, discounts, self.support)

    def learn(self, replay: PrioritizedReplay, beta: float | None = None) -> dict[str, float]:
        cfg = self.config
        index, weights = replay.sample(cfg.batch_size, cfg.priority_beta if beta is None else beta)
        obs = torch.from_numpy(replay.obs[index])
        next_obs = torch.from_numpy(replay.next_obs[index])
        actions = torch.from_numpy(replay.action[index])
        rewards = torch.from_numpy(replay.reward[index])
        discounts = torch.from_numpy(replay.discount[index])
        target = self.target_distribution(next_obs, rewards, discounts)
        self.online.reset_noise()
        log_probs = F.log_softmax(self.online.logits(obs), dim=-1)[torch.arange(len(obs)), actions]  # [B, atoms]
        per_sample = -(target * log_probs).sum(-1)  # cross entropy to the projected target
        loss = (torch.from_numpy(weights) * per_sample).mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.online.parameters(), 10.0, foreach=True)
        self.optimizer.step()
        replay.update_priorities(index, per_sample.detach().numpy())
        self.update_ema()
        self.updates += 1
        if self.updates % cfg.target_update_steps == 0:
            self.sync_target()
        return {"loss": float(loss.detach()),
                "q_mean": float((torch.exp(log_probs).detach() * self.support).sum(-1).mean())}

    @torch.no_grad()
    def update_ema(self) -> None:
        if self.ema is None:
            return
        # w <- w + (1 - d) (w_online - w) = d w + (1 - d) w_online, every tensor in one call
        torch._foreach_lerp_(list(self.ema.parameters()), list(self.online.parameters()), 1 - self.config.ema_decay)

    def reset_ema(self) -> None:
        """The average restarts at the online network (a new stage starts from a loaded policy)."""
        if self.ema is not None:
            self.ema.load_state_dict(self.online.state_dict())

    def sync_target(self) -> None:
        self.target.load_state_dict(self.online.state_dict())
        self.target.set_noise(False)
