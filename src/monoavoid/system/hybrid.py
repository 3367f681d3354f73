"""The hybrid switch: a nominal pilot flies until the predictor's P(collision | obs, intended action) exceeds
the threshold (or is not finite); then the contingency option flies until it finishes. Switching only.

Hand-back guard: the step after the option finishes, the predictor is asked about the nominal pilot's intended
action like on every nominal step, and an alarm starts the option again at once, so the nominal pilot never flies
an action the predictor alarms on at a hand-back. `handback_cap` bounds it: after that many hand-backs in a row
that alarmed, the nominal pilot flies the next `release_steps` steps unchecked, so a contingency that keeps
finishing in front of the same obstacle (A* with no path) cannot hold the drone until the timeout. Capped, a
predictor that fails (NaN on every step) no longer holds the nominal pilot off for good: the cap trades that
fail-safe for progress, which is why it is off by default.

Shield (`shield`, off by default): the predictor rates an action, not only a state: P(failure within the
horizon | this frame, this action now, the nominal pilot after). At an alarm a shield asks it about every paper
action and flies the one it rates safest for one step, handing back at once, so the nominal pilot's next action
is checked as usual; "first" calls on the contingency only when every action alarms, "only" never does (the
safest flies anyway). "steer" is "first" among LEFT, FORWARD and RIGHT alone: REVERSE, which the predictor
rates safest in front of almost any car, deadlocks a shield that may choose it (back one step, the pilot forward
again, for the rest of the episode), so stopping and sidestepping stays the contingency's. The predictor has
learned from the nominal pilot's own choices, so how well it rates the others is an empirical question
(docs/safety.md, "A shield before the expert")."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, cast

import numpy as np

from monoavoid.contingency.base import ContingencyPolicy
from monoavoid.sim.actions import PaperAction, paper_velocity_action
from monoavoid.sim.pilots import Pilot

SHIELDS = ("off", "first", "only", "steer")
SHIELD = "shield"  # the controller of a step the shield flew (a nominal step for the env's timeout)


class CollisionPredictor(Protocol):
    """`probability` on the steps the nominal pilot proposes an action. A predictor that remembers earlier
    frames also has `observe(obs)`, called on the steps the contingency flies, and `reset()` between episodes
    (so does a nominal pilot that remembers them: `RLPilot` trained with `--history`)."""

    def probability(self, obs: dict[str, np.ndarray], action: np.ndarray) -> float: ...


class ActionRater(Protocol):
    """A predictor a shield can use: after `probability` on a step, `action_probabilities()` rates every paper
    action on that same step's input (P(failure), one per `PaperAction`, in index order)."""

    def probability(self, obs: dict[str, np.ndarray], action: np.ndarray) -> float: ...

    def action_probabilities(self) -> np.ndarray: ...


@dataclass
class StepLog:
    controller: list[str] = field(default_factory=list)  # "nominal", "shield" or "contingency", per step
    # per step; NaN on the contingency's steps but the first of each activation, which logs the alarm's probability
    probability: list[float] = field(default_factory=list)
    activations: int = 0
    activation_steps: list[int] = field(default_factory=list)  # the step each activation began (two may touch)
    handback_alarms: int = 0  # activations that began the step after a hand-back (the guard firing)
    releases: int = 0  # times the cap let the nominal pilot fly unchecked
    shield_steps: int = 0  # steps the shield flew the safest paper action instead of the pilot's


class HybridPilot:
    """`act(obs)` returns the action to fly; `controller` says who chose it ("nominal", "shield" or
    "contingency"), which `rollout` reads to keep contingency steps out of the env's nominal-step timeout."""

    def __init__(self, nominal: Pilot, predictor: CollisionPredictor, contingency: ContingencyPolicy,
                 threshold: float = 0.5, max_contingency_steps: int = 150, handback_cap: int | None = None,
                 release_steps: int = 10, shield: str = "off") -> None:
        if not 0.0 <= threshold <= 1.0:
            raise ValueError(f"threshold must lie in [0, 1], got {threshold}")
        if handback_cap is not None and handback_cap < 1:
            raise ValueError(f"handback_cap must be >= 1 (or None: uncapped), got {handback_cap}")
        if release_steps < 1:
            raise ValueError(f"release_steps must be >= 1, got {release_steps}")
        if shield not in SHIELDS:
            raise ValueError(f"shield must be one of {', '.join(SHIELDS)}, got {shield!r}")
        if shield != "off" and not hasattr(predictor, "action_probabilities"):
            raise ValueError(f"shield {shield!r} needs a predictor that rates every action (a learned one); "
                             f"{type(predictor).__name__} does not: use the learned trigger, or shield 'off'")
        self.shield = shield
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
            handed_back, self._handed_back = self._handed_back, False
            if not alarm:
                self._alarms_in_row = 0  # the run of alarmed hand-backs is over
            if self._unchecked_steps > 0:
                self._unchecked_steps -= 1
                alarm = False
            if alarm and self.shield != "off":
                safest = self._safest_action()
                if safest is not None:
                    if hasattr(self.contingency, "observe"):
                        self.contingency.observe(obs)
                    self.controller = SHIELD
                    self.log.controller.append(SHIELD)
                    self.log.probability.append(p)
                    self.log.shield_steps += 1
                    # not a restart of the option: the guard's counts are left as they are, and a shield step
                    # right after a hand-back leaves the next step still one after it (else a hand-back, shield,
                    # hand-over loop would never count towards --handback-cap)
                    self._handed_back = handed_back
                    return safest
            if alarm and handed_back:
                self._alarms_in_row += 1
                if self.handback_cap is not None and self._alarms_in_row > self.handback_cap:
                    self.log.releases += 1
                    self._alarms_in_row = 0
                    self._unchecked_steps = self.release_steps - 1  # this step is the first unchecked one
                    alarm = False
                else:
                    self.log.handback_alarms += 1  # the guard restarts the option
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
            for part in (self.predictor, self.nominal):  # their earlier frames stay this episode's own
                if hasattr(part, "observe"):
                    part.observe(obs)
        action = self.contingency.act(obs)
        self._contingency_steps += 1
        self.controller = "contingency"
        self.log.controller.append("contingency")
        self.log.probability.append(p)
        if self.contingency.finished or self._contingency_steps >= self.max_contingency_steps:
            self.in_contingency = False  # the nominal pilot flies the next step, if the predictor lets it
            self._handed_back = True
        return action

    def _safest_action(self) -> np.ndarray | None:
        """The velocity command of the paper action the predictor rates safest on this step, or None where the
        contingency should take over (shield "first" or "steer" and every action it may choose alarms, or no
        rating is finite)."""
        rated = np.array(cast(ActionRater, self.predictor).action_probabilities(), dtype=np.float64)
        if rated.shape != (len(PaperAction),):
            raise ValueError(f"action_probabilities gave shape {rated.shape}, expected ({len(PaperAction)},)")
        if self.shield == "steer":
            rated[PaperAction.REVERSE] = np.nan  # not its to choose: stopping is the contingency's
        finite = np.isfinite(rated)
        if not finite.any():
            return None
        best = int(np.argmin(np.where(finite, rated, np.inf)))
        if self.shield in ("first", "steer") and not rated[best] <= self.threshold:
            return None
        return paper_velocity_action(best)
