"""The Rainbow policy as a pilot of the velocity env: greedy over C51 expected values, noise off."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from monoavoid.features import FrameHistory, check_policy_inputs, policy_features
from monoavoid.policy.network import RainbowNet
from monoavoid.registry import load_weights
from monoavoid.sim.actions import paper_velocity_action
from monoavoid.weights_io import WeightsError

TRAIN_COMMAND = ("monoavoid train-policy --depth true|estimated --penalty-schedule 20:300000,30:100000,40:100000 "
                 "--out runs/policy`, then pass `--policy-weights runs/policy/best_stage2.safetensors")


class RLPilot:
    """`act(obs)` -> the velocity env action of the paper action with the highest expected return.

    A policy trained with earlier frames (`train-policy --history`) keeps its episode's frames: ask it once per
    step (`act`, `paper_action` or `expected_returns`), `observe` on steps somebody else flies, `reset` between
    episodes. Without a history every call reads only `obs`."""

    def __init__(self, weights: str | Path = "policy", depth_key: str = "depth") -> None:
        """`weights`: a registered name (`monoavoid.list_weights("rainbow policy")`) or a .safetensors path."""
        loaded = load_weights(weights, TRAIN_COMMAND)
        config = loaded.sidecar.get("config", {})
        rainbow = config.get("rainbow", {})
        v_min = rainbow.get("v_min")  # policies from before the support followed the schedule: -25
        self.support = torch.linspace(-25.0 if v_min is None else v_min, rainbow.get("v_max", 35.0),
                                      rainbow.get("atoms", 51))
        self.inputs = config.get("inputs", "paper")  # what it was trained to read (policies before issue 18: paper)
        self.frames = FrameHistory(config.get("history", ()))  # policies before --history read one frame
        self.net = RainbowNet(check_policy_inputs(self.inputs) * (1 + len(self.frames.history)),
                              atoms=len(self.support))
        try:
            self.net.load_state_dict(loaded.tensors)
        except RuntimeError as error:
            raise WeightsError(f"weights file {loaded.path} is not a RainbowNet ({error}); "
                               f"remake it with `{TRAIN_COMMAND}`") from error
        self.net.eval()
        self.net.set_noise(False)
        self.depth_key = depth_key
        self.sidecar = loaded.sidecar

    def reset(self, seed: int | None = None) -> None:
        self.frames.reset()

    def observe(self, obs: dict[str, np.ndarray]) -> None:
        """A step flown by another controller: its frame joins the history (nothing else happens)."""
        self.frames.push(policy_features(obs[self.depth_key], obs, self.inputs))

    def expected_returns(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """(4,) float32: each paper action's expected return under the C51 distribution, sum_i z_i p_i."""
        self.observe(obs)
        return self._expected_returns()

    def act_again(self) -> np.ndarray:
        """What `act` gave (or would have given) for the step whose frame is the newest one in the history (it was
        asked, or shown the frame with `observe`): asking `act` again would add that frame a second time."""
        return paper_velocity_action(int(np.argmax(self._expected_returns())))

    @torch.no_grad()
    def _expected_returns(self) -> np.ndarray:
        features = torch.from_numpy(self.frames.stacked())[None]
        return (self.net(features) * self.support).sum(-1)[0].numpy()  # [4]

    def paper_action(self, obs: dict[str, np.ndarray]) -> int:
        return int(np.argmax(self.expected_returns(obs)))

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return paper_velocity_action(self.paper_action(obs))
