"""Safety data from the system that is guarded (issue 19): fly a hybrid with its predictor and record, per step,
what the predictor is asked about (the nominal pilot's intended action on the features it saw), who flew, and,
where the hand-over hides what the nominal pilot would have done, a counterfactual label.

Observed labels (any step): a failure (collision or out of bounds) ends the real flight within the horizon;
the data set's loader makes them from the stored outcome (`safety.data`, `labels="failure"`). They are
censored where the contingency flew, or took over within the horizon: the real outcome there is the
contingency's, not the nominal pilot's. Counterfactual labels (those steps only): snapshot the simulator
(`StreetCourseEnv.snapshot`), fly the intended action and then the nominal pilot for up to `horizon` steps,
note whether that fails, restore; the real flight then goes on exactly as if nothing had happened.

The steps just before a hand-over need no flight of their own. The nominal pilot flew them, so its flight from
step t (t < h, the hand-over) *is* the real flight up to step h and, from there, the counterfactual flight of
step h; the simulator, the env's noise and the nominal pilot being deterministic, step t's label is whether
step h's flight fails within its first `horizon` - (h - t) steps (`share_handover_flight`; False flies each from
a snapshot of its own, up to 9 more flights a hand-over, for the test that the two agree). Each counterfactual
costs up to `horizon` env steps; the shard records how many (`cf_env_steps`). With `label_every` = k > 1, of
the contingency-flown steps after an activation's first only every k-th is flown (the others are marked `SKIPPED`,
and the loader leaves them out of training and validation).
"""

from __future__ import annotations

import copy
from collections import deque
from typing import Any

import numpy as np

from monoavoid.features import feature_vector
from monoavoid.safety.data import CF_NONE, CF_SKIPPED, track_half_width_of
from monoavoid.safety.labels import HORIZON_STEPS
from monoavoid.sim.actions import nearest_paper_action
from monoavoid.sim.rollout import CONTINGENCY, rollout

FAILURES = ("collision", "out_of_bounds")
NOT_LABELLED = CF_NONE
SKIPPED = CF_SKIPPED


def counterfactual_failure(env: Any, nominal: Any, intended: Any, horizon: int = HORIZON_STEPS) -> tuple[bool, int]:
    """From the env's current state: fly `intended`, then `nominal.act` for up to `horizon` steps in all; whether
    that ends in a failure, and the env steps it cost. The env is restored to where it was, and so are the
    earlier frames of a pilot that keeps them (`RLPilot` trained with `--history`)."""
    base = env.unwrapped
    mark = base.snapshot()
    frames = copy.deepcopy(getattr(nominal, "frames", None))
    base.set_contingency_active(False)
    action, steps, failed = intended, 0, False
    try:
        while steps < horizon:
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            if terminated or truncated:
                failed = info["outcome"] in FAILURES
                break
            action = nominal.act(obs)
    finally:
        base.restore(mark)
        if frames is not None:
            nominal.frames = frames
    return failed, steps


def fly_hybrid_and_record(env: Any, hybrid: Any, seed: int, key: str, counterfactual: bool = True,
                          horizon: int = HORIZON_STEPS, label_every: int = 1,
                          share_handover_flight: bool = True) -> dict[str, np.ndarray]:
    """One episode of `hybrid` (a HybridPilot) on course `seed`. Per step: `features`, `actions` (the paper action
    nearest the nominal pilot's intended one: what the predictor is asked about), `flown` (nearest to what was
    flown), `controller` (1 where the contingency flew), `collided`, `episode`, `step`, `cf` (counterfactual
    failure 0/1, `NOT_LABELLED` where not needed, `SKIPPED` where `label_every` passed over a censored step);
    per episode `outcome` and `cf_env_steps` (what the labels cost)."""
    if label_every < 1:
        raise ValueError(f"label_every must be >= 1 (1: label every censored step), got {label_every}")
    if getattr(hybrid, "shield", "off") != "off":
        # A shield step flies another action than the pilot's without a hand-over: its observed label would be
        # stored as the pilot's. Not collected until such steps are censored like the contingency's.
        raise ValueError(f"the safety layer's data is collected with the shield off (this hybrid's is "
                         f"{hybrid.shield!r}); build the hybrid with shield='off'")
    base = env.unwrapped
    nominal = hybrid.nominal
    features: list[np.ndarray] = []
    half_widths: list[float] = []
    intended_actions: list[int] = []
    flown: list[int] = []
    controllers: list[int] = []
    activation_counts: list[int] = []
    cf: list[int] = []
    cost = 0
    since_activation = 0  # contingency-flown steps since the activation began
    activations = -1  # the hybrid's activation count at the last contingency step
    # The nominal steps since the last contingency step, at most horizon - 1: (step, snapshot or None, intended);
    # a snapshot comes with the pilot's earlier frames of then, for a pilot that keeps them (else None).
    recent: deque[tuple[int, Any, Any]] = deque(maxlen=max(horizon - 1, 0))

    def fly(snapshot: Any, intended: Any) -> tuple[bool, int]:
        """The counterfactual flight of `intended` from `snapshot` (None: from here); the env (and the pilot's
        earlier frames) are left where they were."""
        nonlocal cost
        if snapshot is None:
            failed, steps = counterfactual_failure(env, nominal, intended, horizon)
        else:
            state, frames = snapshot
            here, frames_here = base.snapshot(), getattr(nominal, "frames", None)
            base.restore(state)
            if frames is not None:
                nominal.frames = frames
            try:
                failed, steps = counterfactual_failure(env, nominal, intended, horizon)
            finally:  # an error in the flight must not leave the episode in the counterfactual's past
                base.restore(here)
                if frames is not None:
                    nominal.frames = frames_here
        cost += steps
        return failed, steps

    def record(obs: dict[str, np.ndarray], action: Any, controller: str) -> None:
        nonlocal since_activation, activations
        step = len(features)
        took_over = controller == CONTINGENCY
        # An activation begins after a nominal step, or straight after the last one ended (the hybrid asks its
        # predictor again at once and may hand over anew: that step is where it alarmed, always labelled).
        activation_began = took_over and (step == 0 or not controllers[-1] or hybrid.activations != activations)
        # What the nominal pilot would fly here (the hybrid asked its predictor about exactly this when the
        # nominal pilot flew). A pilot that keeps earlier frames has seen this step's already (asked, or shown
        # it by the hybrid): it is asked about its newest frame, not given the frame twice.
        intended = action if not took_over else (nominal.act_again() if hasattr(nominal, "act_again")
                                                 else nominal.act(obs))
        features.append(feature_vector(obs[key], obs["kinematics"]))
        half_widths.append(track_half_width_of(obs))
        intended_actions.append(nearest_paper_action(intended))
        flown.append(nearest_paper_action(action))
        controllers.append(int(took_over))
        activation_counts.append(hybrid.activations)
        cf.append(NOT_LABELLED)
        if not counterfactual:
            return
        if not took_over:
            if horizon > 1:
                recent.append((step, None if share_handover_flight else
                               (base.snapshot(), copy.deepcopy(getattr(nominal, "frames", None))), intended))
            return
        activations = hybrid.activations
        since_activation = 0 if activation_began else since_activation + 1
        if since_activation % label_every:
            cf[step] = SKIPPED
            return
        failed, steps = fly(None, intended)
        cf[step] = int(failed)
        while recent:  # the nominal steps just before the hand-over: their real outcome is now censored
            before, snapshot, its_intended = recent.popleft()
            if share_handover_flight:  # its flight is the real one to here, then this one: failed within the rest?
                cf[before] = int(failed and steps <= horizon - (step - before))
            else:
                cf[before] = int(fly(snapshot, its_intended)[0])

    row = rollout(env, hybrid, seed, on_step=record)
    n = len(features)
    collided = np.zeros(n, bool)
    collided[-1] = row["outcome"] == "collision"
    return {"features": np.asarray(features, np.float32), "actions": np.asarray(intended_actions, np.int8),
            "track_half_width": np.asarray(half_widths, np.float32),
            "flown": np.asarray(flown, np.int8), "controller": np.asarray(controllers, np.int8),
            "activation": np.asarray(activation_counts, np.int32),
            "collided": collided, "episode": np.full(n, seed, np.int64), "step": np.arange(n, dtype=np.int32),
            "cf": np.asarray(cf, np.int8), "outcome": np.array([row["outcome"]]),
            "cf_env_steps": np.array([cost], np.int64)}
