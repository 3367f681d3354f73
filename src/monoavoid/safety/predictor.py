"""The learned collision predictor as the hybrid system's trigger: `probability(obs, action)`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from monoavoid.features import FrameHistory, policy_features
from monoavoid.registry import load_weights
from monoavoid.safety.network import ACTIONS, AnyCollisionNet, CollisionEnsemble, CollisionNet
from monoavoid.sim.actions import nearest_paper_action
from monoavoid.weights_io import WeightsError

TRAIN_COMMAND = ("monoavoid collect-collision --pilot rl|straight --out data/collision_rl`, then "
                 "`monoavoid train-collision --data data/collision_rl --out runs/collision_rl --export PATH")
def load_collision_net(weights: str | Path) -> tuple[AnyCollisionNet, dict]:
    """A trained CollisionNet, or a CollisionEnsemble where the sidecar names `members` (in eval mode, with the
    history its sidecar names), and its sidecar."""
    loaded = load_weights(weights, TRAIN_COMMAND)
    tensors, sidecar = loaded.tensors, loaded.sidecar
    history = tuple(sidecar.get("history", ()))
    inputs = sidecar.get("inputs", "paper")  # predictors from before inputs were kept read the paper's vector
    try:
        net = (CollisionEnsemble(int(sidecar["members"]), history, inputs) if "members" in sidecar
               else CollisionNet(history=history, inputs=inputs))
        net.load_state_dict(tensors)
    except (RuntimeError, ValueError) as error:
        raise WeightsError(f"weights file {loaded.path} is not a collision predictor with the history and members its "
                           f"sidecar names ({error}); remake it with `{TRAIN_COMMAND}`") from error
    return net.eval(), sidecar


class LearnedPredictor:
    """P(failure within 10 steps | the vector of `obs` its network reads (the 160-vector, or with the track's
    edges) (and of earlier steps, for a net with a history),
    the paper action nearest the intended action).

    Call once per step: `probability` when the nominal pilot proposes an action, `observe` on steps somebody
    else flies, so that the earlier frames are the episode's own; `reset` between episodes."""

    def __init__(self, weights: str | Path, depth_key: str = "depth_estimate") -> None:
        self.net, self.sidecar = load_collision_net(weights)
        self.depth_key = depth_key
        self.frames = FrameHistory(self.net.history)

    def reset(self) -> None:
        self.frames.reset()

    def observe(self, obs: dict[str, np.ndarray]) -> None:
        self.frames.push(policy_features(obs[self.depth_key], obs, self.net.inputs))

    def probability(self, obs: dict[str, np.ndarray], action: np.ndarray) -> float:
        self.observe(obs)
        features = torch.from_numpy(self.frames.stacked())[None]
        index = torch.tensor([nearest_paper_action(action)])
        return float(self.net.collision_probability(features, index)[0])

    def action_probabilities(self) -> np.ndarray:
        """P(failure) of every paper action (index order) on the input of this step's `probability` call, for a
        shield (`HybridPilot(shield=...)`): the frames are not pushed again (RuntimeError before any step)."""
        features = torch.from_numpy(self.frames.stacked())[None].expand(ACTIONS, -1)
        return self.net.collision_probability(features, torch.arange(ACTIONS)).numpy().astype(np.float64)
