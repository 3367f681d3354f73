"""The collision prediction network of the paper's Table 4.

Input: the policy's 160-vector (normalised depth 144 + kinematics 16; Table 4's "input length 10" contradicts
the text, which says the input is the policy input). 160 -> 256 -> 256 -> 128 -> 32 (LeakyReLU), concatenated
with the one-hot of the action the pilot intends (32 + 4), -> 32 -> 32 -> 32 (LeakyReLU) -> 2 logits
(no collision, collision); softmax gives P(collision within the next 10 steps).

`history` (default empty: the paper's network) widens the input to the current and earlier frames
(features.py, "Earlier frames", says why). `inputs="track"` makes each frame the course-family policy's 162-vector: the
160-vector and the drone's distance to either track edge (features.POLICY_INPUTS), for a predictor warning of
leaving a track whose width it cannot otherwise know. `CollisionEnsemble` averages the probabilities of several
such networks trained
from different initialisations on the same data."""

from __future__ import annotations

from typing import cast

import torch
from torch import nn

from monoavoid.features import check_history, check_policy_inputs
from monoavoid.sim.actions import PaperAction

ACTIONS = len(PaperAction)


class CollisionNet(nn.Module):
    def __init__(self, actions: int = ACTIONS, history: tuple[int, ...] = (), inputs: str = "paper") -> None:
        super().__init__()
        features = check_policy_inputs(inputs)
        self.inputs = inputs
        self.actions = actions
        self.history = check_history(history)
        self.state = nn.Sequential(
            nn.Linear(features * (1 + len(self.history)), 256), nn.LeakyReLU(),
            nn.Linear(256, 256), nn.LeakyReLU(),
            nn.Linear(256, 128), nn.LeakyReLU(),
            nn.Linear(128, 32), nn.LeakyReLU(),
        )
        self.head = nn.Sequential(
            nn.Linear(32 + actions, 32), nn.LeakyReLU(),
            nn.Linear(32, 32), nn.LeakyReLU(),
            nn.Linear(32, 32), nn.LeakyReLU(),
            nn.Linear(32, 2),
        )

    def forward(self, features: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """features [B, frame * (1 + len(history))] float (frame: 160, or 162 for inputs "track"), action [B]
        int64 paper-action index -> logits [B, 2]."""
        one_hot = nn.functional.one_hot(action.long(), self.actions).to(features.dtype)
        return self.head(torch.cat([self.state(features), one_hot], dim=1))

    @torch.no_grad()
    def collision_probability(self, features: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self(features, action), dim=1)[:, 1]


class CollisionEnsemble(nn.Module):
    """Several CollisionNets with one history; P(collision) is the mean of the members' probabilities.

    Averaging independently initialised members cancels part of each one's idiosyncratic false alarms
    (docs/safety.md: members 0.949-0.959 F1 on fresh courses, their average higher)."""

    def __init__(self, members: int, history: tuple[int, ...] = (), inputs: str = "paper") -> None:
        super().__init__()
        if members < 2:
            raise ValueError(f"an ensemble needs >= 2 members, got {members}")
        nets = [CollisionNet(history=history, inputs=inputs) for _ in range(members)]
        self.members = nn.ModuleList(nets)
        self.history = nets[0].history
        self.inputs = inputs

    def forward(self, features: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Logits [B, 2] whose softmax is the members' mean (no collision, collision) probabilities."""
        mean = torch.stack([torch.softmax(m(features, action), dim=1) for m in self._nets()]).mean(dim=0)
        return torch.log(mean.clamp_min(1e-12))

    @torch.no_grad()
    def collision_probability(self, features: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return torch.stack([m.collision_probability(features, action) for m in self._nets()]).mean(dim=0)

    def _nets(self) -> list[CollisionNet]:
        return cast("list[CollisionNet]", list(self.members))


AnyCollisionNet = CollisionNet | CollisionEnsemble
"""What `load_collision_net` returns; both have `history`, `inputs` and `collision_probability(features, action)`."""
