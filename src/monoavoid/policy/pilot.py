"""The Rainbow policy as a pilot of the velocity env: greedy over C51 expected values, noise off."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import torch

from monoavoid.policy.features import feature_vector
from monoavoid.policy.network import RainbowNet
from monoavoid.sim.actions import PaperAction, paper_action_to_velocity, velocity_action
from monoavoid.weights_io import WeightsError, load_tensors

TRAIN_COMMAND = ("monoavoid train-policy --depth true|estimated --penalty-schedule 20:300000,30:100000,40:100000 "
                 "--out runs/policy`, then pass `--policy-weights runs/policy/best_stage2.safetensors")


def shipped_policy_weights(name: str) -> Path:
    return Path(str(resources.files("monoavoid") / "weights" / f"{name}.safetensors"))


def default_policy_weights(depth: str) -> Path:
    """The shipped policy for depth mode "true" (lambda 20, true depth) or "estimated" (the final lambda 40)."""
    return shipped_policy_weights("policy_true_l20" if depth == "true" else "policy")


class RLPilot:
    """`act(obs)` -> the velocity env action of the paper action with the highest expected return."""

    def __init__(self, weights: str | Path, depth_key: str = "depth", forward_margin: float | None = None) -> None:
        tensors, sidecar = load_tensors(weights, TRAIN_COMMAND)
        rainbow = sidecar.get("config", {}).get("rainbow", {})
        self.support = torch.linspace(rainbow.get("v_min", -25.0), rainbow.get("v_max", 35.0), rainbow.get("atoms", 51))
        self.net = RainbowNet(atoms=len(self.support))
        try:
            self.net.load_state_dict(tensors)
        except RuntimeError as error:
            raise WeightsError(f"weights file {weights} is not a RainbowNet ({error}); remake it with `{TRAIN_COMMAND}`") from error
        self.net.eval()
        self.net.set_noise(False)
        self.depth_key = depth_key
        self.sidecar = sidecar
        # FORWARD is flown unless another action's expected return beats it by more than this (in reward units,
        # metres of progress). 0 = plain argmax. The sidecar may carry a margin chosen on held-out training seeds.
        self.forward_margin = float(sidecar.get("forward_margin", 0.0) if forward_margin is None else forward_margin)
        if not self.forward_margin >= 0:
            raise ValueError(f"forward_margin must be >= 0, got {self.forward_margin}")

    def reset(self, seed: int | None = None) -> None:
        pass

    @torch.no_grad()
    def paper_action(self, obs: dict[str, np.ndarray]) -> int:
        features = torch.from_numpy(feature_vector(obs[self.depth_key], obs["kinematics"]))[None]
        q = (self.net(features) * self.support).sum(-1)[0]  # [4]
        best = int(q.argmax())
        if self.forward_margin > 0 and float(q[best] - q[PaperAction.FORWARD]) <= self.forward_margin:
            return int(PaperAction.FORWARD)
        return best

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return velocity_action(*paper_action_to_velocity(self.paper_action(obs)))
