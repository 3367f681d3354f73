"""The learned collision predictor as the hybrid system's trigger: `probability(obs, action)`."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import torch

from monoavoid.policy.features import feature_vector
from monoavoid.safety.network import CollisionNet
from monoavoid.sim.actions import nearest_paper_action
from monoavoid.weights_io import WeightsError, load_tensors

TRAIN_COMMAND = ("monoavoid collect-collision --pilot rl|straight --out data/collision_rl`, then "
                 "`monoavoid train-collision --data data/collision_rl --out runs/collision_rl --export PATH")
SHIPPED = {"rl": "collision_rl", "straight": "collision_straight"}


def shipped_collision_weights(pilot: str) -> Path:
    """The shipped predictor trained on data flown by `pilot` ("rl" or "straight")."""
    if pilot not in SHIPPED:
        raise ValueError(f"no shipped collision predictor for pilot {pilot!r}; choose one of {', '.join(SHIPPED)}")
    return Path(str(resources.files("monoavoid") / "weights" / f"{SHIPPED[pilot]}.safetensors"))


class LearnedPredictor:
    """P(collision within 10 steps | the 160-vector of `obs`, the paper action nearest the intended action)."""

    def __init__(self, weights: str | Path, depth_key: str = "depth_estimate") -> None:
        tensors, self.sidecar = load_tensors(weights, TRAIN_COMMAND)
        self.net = CollisionNet()
        try:
            self.net.load_state_dict(tensors)
        except RuntimeError as error:
            raise WeightsError(f"weights file {weights} is not a CollisionNet ({error}); remake it with `{TRAIN_COMMAND}`") from error
        self.net.eval()
        self.depth_key = depth_key

    def probability(self, obs: dict[str, np.ndarray], action: np.ndarray) -> float:
        features = torch.from_numpy(feature_vector(obs[self.depth_key], obs["kinematics"]))[None]
        index = torch.tensor([nearest_paper_action(action)])
        return float(self.net.collision_probability(features, index)[0])
