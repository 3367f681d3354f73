"""The hybrid switch: a nominal pilot flies until the predictor's P(collision | obs, intended action) exceeds
the threshold (or is not finite); then the contingency option flies until it finishes. Switching only.

Hand-back guard: the step after the option finishes, the predictor is asked about the nominal pilot's intended
action like on every nominal step, and an alarm starts the option again at once, so the nominal pilot never flies
an action the predictor alarms on at a hand-back. `handback_cap` bounds it: after that many hand-backs in a row
that alarmed, the nominal pilot flies the next `release_steps` steps unchecked, so a contingency that keeps
finishing in front of the same obstacle (A* with no path) cannot hold the drone until the timeout. Capped, a
predictor that fails (NaN on every step) no longer holds the nominal pilot off for good: the cap trades that
fail-safe for progress, which is why it is off by default."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from monoavoid.contingency.base import ContingencyPolicy
from monoavoid.sim.pilots import Pilot


class CollisionPredictor(Protocol):
    """`probability` on the steps the nominal pilot proposes an action. A predictor that remembers earlier
    frames also has `observe(obs)`, called on the steps the contingency flies, and `reset()` between episodes."""

    def probability(self, obs: dict[str, np.ndarray], action: np.ndarray) -> float: ...


@dataclass
class StepLog:
    controller: list[str] = field(default_factory=list)  # "nominal" or "contingency", per step
    # per step; NaN on the contingency's steps but the first of each activation, which logs the alarm's probability
    probability: list[float] = field(default_factory=list)
    activations: int = 0
    activation_steps: list[int] = field(default_factory=list)  # the step each activation began (two may touch)
    handback_alarms: int = 0  # activations that began the step after a hand-back (the guard firing)
    releases: int = 0  # times the cap let the nominal pilot fly unchecked


class HybridPilot:
    """`act(obs)` returns the action to fly; `controller` says who chose it ("nominal" or "contingency"), which
    `rollout` reads to keep contingency steps out of the env's nominal-step timeout."""

    def __init__(self, nominal: Pilot, predictor: CollisionPredictor, contingency: ContingencyPolicy,
                 threshold: float = 0.5, max_contingency_steps: int = 150, handback_cap: int | None = None,
                 release_steps: int = 10) -> None:
        if not 0.0 <= threshold <= 1.0:
            raise ValueError(f"threshold must lie in [0, 1], got {threshold}")
        if handback_cap is not None and handback_cap < 1:
            raise ValueError(f"handback_cap must be >= 1 (or None: uncapped), got {handback_cap}")
        if release_steps < 1:
            raise ValueError(f"release_steps must be >= 1, got {release_steps}")
        self.nominal = nominal
        self.predictor = predictor
        self.contingency = contingency
        self.threshold = threshold
        self.max_contingency_steps = max_contingency_steps
        self.handback_cap = handback_cap
        self.release_steps = release_steps
        self._start_episode()

    @property
    def activations(self) -> int:
        """Hand-overs to the contingency so far this episode."""
        return self.log.activations

    def reset(self, seed: int | None = None) -> None:
        self.nominal.reset(seed)
        for part in (self.contingency, self.predictor):
            if hasattr(part, "reset"):
                part.reset()  # parts that keep state across steps start each episode afresh
        self._start_episode()

    def _start_episode(self) -> None:
        """The switch's own per-episode state, as at construction."""
        self.log = StepLog()
        self.in_contingency = False
        self.controller = "nominal"
        self._contingency_steps = 0
        self._handed_back = False  # the option finished on the last step
        self._alarms_in_row = 0  # hand-backs in a row that alarmed
        self._unchecked_steps = 0  # nominal steps still to fly without asking the predictor (after a release)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        if not self.in_contingency:
            intended = self.nominal.act(obs)
            p = float(self.predictor.probability(obs, intended))  # asked even when unchecked: its history
            alarm = not (math.isfinite(p) and p <= self.threshold)
            if alarm and self._handed_back:
                self._alarms_in_row += 1
                if self.handback_cap is not None and self._alarms_in_row > self.handback_cap:
                    self.log.releases += 1
                    self._alarms_in_row = 0
                    self._unchecked_steps = self.release_steps
                else:
                    self.log.handback_alarms += 1  # the guard restarts the option
            elif not alarm and self._handed_back:
                self._alarms_in_row = 0
            self._handed_back = False
            if self._unchecked_steps > 0:
                self._unchecked_steps -= 1
                alarm = False
            if alarm:
                self.in_contingency = True
                self._contingency_steps = 0
                self.log.activations += 1
                self.log.activation_steps.append(len(self.log.controller))
                self.contingency.start(obs)
            else:
                if hasattr(self.contingency, "observe"):
                    self.contingency.observe(obs)  # an option that maps the course sees every frame
                self.controller = "nominal"
                self.log.controller.append("nominal")
                self.log.probability.append(p)
                return intended
        else:
            p = float("nan")
            if hasattr(self.predictor, "observe"):
                self.predictor.observe(obs)  # its earlier frames stay this episode's own
        action = self.contingency.act(obs)
        self._contingency_steps += 1
        self.controller = "contingency"
        self.log.controller.append("contingency")
        self.log.probability.append(p)
        if self.contingency.finished or self._contingency_steps >= self.max_contingency_steps:
            self.in_contingency = False  # the nominal pilot flies the next step, if the predictor lets it
            self._handed_back = True
        return action
