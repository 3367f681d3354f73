"""The hybrid switch: who flies each step, what the predictor is asked, and the systems that use it."""

from __future__ import annotations

import numpy as np
import pytest

from monoavoid.system.hybrid import HybridPilot


class Nominal:
    def __init__(self):
        self.action = np.array([0.75, 0.0, 0.0], np.float32)

    def reset(self, seed=None):
        pass

    def act(self, obs):
        return self.action


class ScriptedPredictor:
    def __init__(self, probabilities):
        self.probabilities = list(probabilities)
        self.asked = []

    def probability(self, obs, action):
        self.asked.append(np.array(action))
        return self.probabilities.pop(0)


class TwoStepContingency:
    """Flies two steps, then hands back."""

    def __init__(self):
        self.starts = 0
        self.steps = 0
        self.finished = False

    def start(self, obs):
        self.starts += 1
        self.steps = 0
        self.finished = False

    def act(self, obs):
        self.steps += 1
        self.finished = self.steps >= 2
        return np.array([-0.1, 0.0, 0.0], np.float32)


def test_the_contingency_flies_from_the_alarm_until_it_finishes():
    predictor = ScriptedPredictor([0.1, 0.7, 0.2, 0.4])
    contingency = TwoStepContingency()
    pilot = HybridPilot(Nominal(), predictor, contingency, threshold=0.5)
    actions = [pilot.act({}) for _ in range(5)]
    assert pilot.log.controller == ["nominal", "contingency", "contingency", "nominal", "nominal"]
    assert pilot.log.activations == 1 and contingency.starts == 1
    assert np.allclose(actions[1], [-0.1, 0, 0]) and np.allclose(actions[3], [0.75, 0, 0])
    # Asked on steps 0, 1, 3, 4 (not while the contingency flies), always with the nominal pilot's intended action.
    assert len(predictor.asked) == 4 and all(np.allclose(a, [0.75, 0, 0]) for a in predictor.asked)
    assert pilot.log.probability[0] == pytest.approx(0.1) and np.isnan(pilot.log.probability[2])


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_a_non_finite_prediction_counts_as_danger(bad):
    pilot = HybridPilot(Nominal(), ScriptedPredictor([bad]), TwoStepContingency())
    pilot.act({})
    assert pilot.log.controller == ["contingency"]


def test_threshold_is_checked_and_strict():
    with pytest.raises(ValueError, match="threshold"):
        HybridPilot(Nominal(), ScriptedPredictor([]), TwoStepContingency(), threshold=1.5)
    pilot = HybridPilot(Nominal(), ScriptedPredictor([0.5]), TwoStepContingency(), threshold=0.5)
    pilot.act({})
    assert pilot.log.controller == ["nominal"]  # "above the threshold" starts it; equal does not


def test_the_guard_restarts_the_contingency_on_an_alarm_at_hand_back_and_counts_it():
    # Alarm, two contingency steps, hand-back alarm (restart at once), two steps, hand-back clear.
    predictor = ScriptedPredictor([0.9, 0.9, 0.1, 0.9])
    contingency = TwoStepContingency()
    pilot = HybridPilot(Nominal(), predictor, contingency, threshold=0.5)
    for _ in range(7):
        pilot.act({})
    assert pilot.log.controller == ["contingency"] * 4 + ["nominal"] + ["contingency"] * 2
    # the last alarm came two steps after a clean hand-back: an activation, not the guard firing
    assert pilot.log.activations == 3 and pilot.log.handback_alarms == 1 and pilot.log.releases == 0
    # each activation's first step, the guard's restart too (the A* plots place each one's plans from it)
    assert pilot.log.activation_steps == [0, 2, 5]


def test_the_hand_back_cap_lets_the_nominal_pilot_fly_unchecked_after_n_alarms_in_a_row():
    # The predictor alarms on every step: uncapped, the contingency never hands over for good.
    uncapped = HybridPilot(Nominal(), ScriptedPredictor([0.9] * 100), TwoStepContingency())
    for _ in range(30):
        uncapped.act({})
    assert uncapped.log.controller == ["contingency"] * 30 and uncapped.log.releases == 0
    capped = HybridPilot(Nominal(), ScriptedPredictor([0.9] * 100), TwoStepContingency(), handback_cap=2,
                         release_steps=3)
    for _ in range(15):
        capped.act({})
    # The first activation, two guard restarts, then the third alarm at a hand-back in a row is released: the
    # nominal pilot flies 3 steps though the predictor alarms; then an activation again, and two guard restarts.
    assert capped.log.controller == ["contingency"] * 6 + ["nominal"] * 3 + ["contingency"] * 6
    assert capped.log.activations == 6 and capped.log.handback_alarms == 2 + 2 and capped.log.releases == 1
    assert len(capped.log.probability) == 15 and capped.log.probability[6] == pytest.approx(0.9)
    capped.reset()  # mid-release: the next episode starts checked, with nothing counted
    capped.predictor = ScriptedPredictor([0.9, 0.1, 0.9])
    for _ in range(4):
        capped.act({})
    assert capped.log.controller == ["contingency", "contingency", "nominal", "contingency"]
    assert capped.log.handback_alarms == 0 and capped.log.releases == 0  # a clean hand-back ends the row


def test_the_hand_back_cap_is_checked():
    from monoavoid.system.systems import SystemConfig

    with pytest.raises(ValueError, match="handback_cap"):
        HybridPilot(Nominal(), ScriptedPredictor([]), TwoStepContingency(), handback_cap=0)
    with pytest.raises(ValueError, match="rl never hands back"):
        SystemConfig(system="rl", handback_cap=2)
    with pytest.raises(ValueError, match="hybrid-expert flies no A"):
        SystemConfig(system="hybrid-expert", astar_backups=3)
    assert SystemConfig(system="hybrid-astar", astar_backups=3, handback_cap=2).astar_backups == 3


def test_every_table_6_system_builds_from_the_shipped_weights():
    from monoavoid.safety.predictor import LearnedPredictor
    from monoavoid.system.systems import SystemConfig, make_system

    for system in ("hybrid-expert", "hybrid-astar", "expert-only"):
        env, pilot = make_system(system, depth="estimated")
        env.close()
        assert isinstance(pilot.predictor, LearnedPredictor)
        assert pilot.predictor.sidecar is not None
    with pytest.raises(ValueError, match="trigger"):
        SystemConfig(system="hybrid-expert", trigger="psychic")


def test_a_policy_flies_on_the_depth_cnn_it_was_trained_on_unless_told_otherwise(tmp_path):
    import json
    import shutil

    from monoavoid.registry import weights_path
    from monoavoid.system.systems import SystemConfig, depth_weights_for

    policy = tmp_path / "family.safetensors"
    shutil.copy(weights_path("policy"), policy)
    sidecar = json.loads(weights_path("policy").with_suffix(".json").read_text())
    sidecar["config"]["depth_weights"] = "depth_mix"
    policy.with_suffix(".json").write_text(json.dumps(sidecar))
    for system in ("rl", "hybrid-expert", "hybrid-astar"):
        assert depth_weights_for(SystemConfig(system=system, policy_weights=str(policy))) == "depth_mix"
        assert depth_weights_for(SystemConfig(system=system, policy_weights="policy")) == "depth"  # trained on it
        assert depth_weights_for(SystemConfig(system=system)) == "depth_mix"  # the default, policy_mix's
    assert depth_weights_for(SystemConfig(system="rl", policy_weights=str(policy), depth_weights="depth")) == "depth"
    assert depth_weights_for(SystemConfig(system="rl", policy_weights=str(policy), depth="true")) is None
    assert depth_weights_for(SystemConfig(system="expert-only")) == "depth_mix"  # no policy: the system's default
    assert depth_weights_for(SystemConfig(system="astar-only")) == "depth"  # the registry's default


def test_expert_only_flies_the_family_cnn_whichever_predictor_guards_it():
    """Chosen on validation courses (docs/safety.md): `collision_straight`, trained on `depth`, flies best on
    `depth_mix`; a predictor does not pick the CNN, so re-making one cannot switch the system back."""
    from monoavoid.system.systems import SystemConfig, depth_weights_for

    for options in ({}, {"collision_weights": "collision_straight"}, {"trigger": "corridor"}):
        assert depth_weights_for(SystemConfig(system="expert-only", **options)) == "depth_mix"
        assert depth_weights_for(SystemConfig(system="astar-only", **options)) == "depth"
    assert depth_weights_for(SystemConfig(system="expert-only", depth_weights="depth")) == "depth"  # asked for


def test_an_exported_predictor_names_the_depth_cnn_its_data_was_collected_on(tmp_path):
    import json

    from monoavoid.registry import weights_path
    from monoavoid.safety.training import depth_of_data
    from monoavoid.weights_io import file_digest

    def folder(name, **config):
        (tmp_path / name).mkdir()
        (tmp_path / name / "manifest.json").write_text(json.dumps({"config": config}))
        return str(tmp_path / name)

    mix = folder("mix", depth="estimated", depth_weights=str(weights_path("depth_mix")))
    assert depth_of_data([mix]) == "depth_mix"  # a registered file by its name, not this machine's path
    (tmp_path / "moved").mkdir()  # collected in another checkout: named by the digest its manifest keeps
    (tmp_path / "moved" / "manifest.json").write_text(json.dumps({
        "config": {"depth": "estimated", "depth_weights": "/another/checkout/depth_mix.safetensors"},
        "weights_sha256": {"depth": file_digest(weights_path("depth_mix"))}}))
    assert depth_of_data([str(tmp_path / "moved")]) == "depth_mix"
    own = folder("own", depth="estimated", depth_weights="/elsewhere/mine.safetensors")
    assert depth_of_data([own]) == "/elsewhere/mine.safetensors"
    assert depth_of_data([mix, own]) is None  # folders that disagree name none
    assert depth_of_data([folder("unnamed", depth="estimated", depth_weights=None)]) is None
    assert depth_of_data([folder("true", depth="true", depth_weights=None)]) is None
    assert depth_of_data([str(tmp_path / "missing")]) is None


class RatingPredictor(ScriptedPredictor):
    """Scripted P(failure) of the intended action, and a fixed rating of the four paper actions."""

    def __init__(self, probabilities, ratings):
        super().__init__(probabilities)
        self.ratings = np.asarray(ratings, float)

    def action_probabilities(self):
        return self.ratings


def test_the_shield_flies_the_safest_paper_action_for_one_step_then_asks_again():
    from monoavoid.sim.actions import PaperAction, nearest_paper_action

    predictor = RatingPredictor([0.9, 0.1], ratings=[0.3, 0.9, 0.05, 0.4])  # RIGHT is rated safest
    contingency = TwoStepContingency()
    pilot = HybridPilot(Nominal(), predictor, contingency, threshold=0.5, shield="first")
    flown = [pilot.act({}) for _ in range(2)]
    assert pilot.log.controller == ["shield", "nominal"] and pilot.log.shield_steps == 1
    assert nearest_paper_action(flown[0]) == PaperAction.RIGHT and np.allclose(flown[1], [0.75, 0, 0])
    assert pilot.log.activations == 0 and contingency.starts == 0  # nothing handed over
    assert pilot.log.probability == [pytest.approx(0.9), pytest.approx(0.1)]  # the alarm it answered


def test_shield_first_hands_over_when_every_action_alarms_and_only_never_does():
    from monoavoid.sim.actions import PaperAction, nearest_paper_action

    everything_alarms = [0.8, 0.9, 0.7, 0.6]
    first = HybridPilot(Nominal(), RatingPredictor([0.9], everything_alarms), TwoStepContingency(), shield="first")
    first.act({})
    assert first.log.controller == ["contingency"] and first.log.activations == 1
    only = HybridPilot(Nominal(), RatingPredictor([0.9], everything_alarms), TwoStepContingency(), shield="only")
    action = only.act({})
    assert only.log.controller == ["shield"] and only.log.activations == 0
    assert nearest_paper_action(action) == PaperAction.REVERSE  # the lowest, though it alarms
    steer = HybridPilot(Nominal(), RatingPredictor([0.9, 0.9], [0.3, 0.6, 0.1, 0.0]), TwoStepContingency(),
                        threshold=0.5, shield="steer")
    assert nearest_paper_action(steer.act({})) == PaperAction.RIGHT  # REVERSE, rated lower, is not its to choose
    never_back = HybridPilot(Nominal(), RatingPredictor([0.9], [0.7, 0.8, 0.6, 0.0]), TwoStepContingency(),
                             shield="steer")
    never_back.act({})
    assert never_back.log.controller == ["contingency"]  # left, forward and right all alarm: hand over
    nan = HybridPilot(Nominal(), RatingPredictor([0.9], [np.nan] * 4), TwoStepContingency(), shield="only")
    nan.act({})
    assert nan.log.controller == ["contingency"]  # no rating to trust: the fail-safe hand-over


def test_the_shield_is_checked_where_it_is_set():
    from monoavoid.system.systems import SystemConfig

    with pytest.raises(ValueError, match="shield must be one of"):
        HybridPilot(Nominal(), RatingPredictor([], [0] * 4), TwoStepContingency(), shield="sometimes")
    with pytest.raises(ValueError, match="rates every action"):
        HybridPilot(Nominal(), ScriptedPredictor([]), TwoStepContingency(), shield="first")
    with pytest.raises(ValueError, match="rl flies alone"):
        SystemConfig(system="rl", shield="first")
    with pytest.raises(ValueError, match="corridor trigger rates none"):
        SystemConfig(system="hybrid-expert", trigger="corridor", shield="only")
    with pytest.raises(ValueError, match="shield must be one of"):
        SystemConfig(system="hybrid-expert", shield="on")


def test_the_learned_predictor_rates_every_action_on_the_step_it_was_asked_about():
    """`action_probabilities` is `probability` for each paper action on the same input, no frame pushed again."""
    from monoavoid.safety.predictor import LearnedPredictor
    from monoavoid.sim.actions import PaperAction, paper_action_to_velocity, velocity_action

    rng = np.random.default_rng(3)
    kinematics = np.zeros(16, np.float32)
    kinematics[0], kinematics[3] = 0.4, 3.0  # p_y, forward speed
    obs = {"depth_estimate": rng.uniform(2.0, 20.0, (9, 16)).astype(np.float32), "kinematics": kinematics,
           "track_half_width": np.array([4.0], np.float32)}
    predictor = LearnedPredictor("collision_mix")
    with pytest.raises(RuntimeError):
        predictor.action_probabilities()
    singles = []
    for action in PaperAction:
        predictor.reset()
        singles.append(predictor.probability(obs, velocity_action(*paper_action_to_velocity(action))))
    rated = predictor.action_probabilities()
    assert rated.shape == (4,) and np.allclose(rated, singles, atol=1e-6)
    assert np.ptp(rated) > 1e-4  # the actions are rated apart, so the match above is not of four equal numbers


class SequenceRater(ScriptedPredictor):
    """Scripted P(failure) of the intended action, and a scripted rating of the four actions per alarm."""

    def __init__(self, probabilities, ratings):
        super().__init__(probabilities)
        self.ratings = [np.asarray(r, float) for r in ratings]

    def action_probabilities(self):
        return self.ratings.pop(0)


def test_a_shield_step_is_not_a_guard_restart_and_does_not_feed_the_hand_back_cap():
    everything_alarms, right_is_safe = [0.8, 0.9, 0.7, 0.6], [0.8, 0.9, 0.1, 0.6]
    predictor = SequenceRater([0.9, 0.9, 0.1, 0.1, 0.1, 0.9, 0.9],
                              [everything_alarms, right_is_safe, everything_alarms, everything_alarms])
    pilot = HybridPilot(Nominal(), predictor, TwoStepContingency(), handback_cap=1, shield="first")
    for _ in range(9):
        pilot.act({})
    # Hand-over, the shield at the hand-back, three quiet steps, hand-over, and at its hand-back the first alarm
    # of a new run: a guard restart, not a release (the shield's alarm is not a restart of the option).
    assert pilot.log.controller == (["contingency"] * 2 + ["shield"] + ["nominal"] * 3 + ["contingency"] * 3)
    assert pilot.log.handback_alarms == 1 and pilot.log.releases == 0 and pilot.log.activations == 3


def test_a_shield_step_at_a_hand_back_does_not_hide_the_guard_from_the_hand_back_cap():
    """Hand-back, a shield step, every action alarming, hand-over again: the loop the cap exists to break. The
    shield step between the hand-back and the alarm must not make the alarm look like a fresh one."""
    everything_alarms, right_is_safe = [0.8, 0.9, 0.7, 0.6], [0.8, 0.9, 0.1, 0.6]
    predictor = SequenceRater([0.9] * 12, [everything_alarms, right_is_safe, everything_alarms, right_is_safe,
                                           everything_alarms])
    pilot = HybridPilot(Nominal(), predictor, TwoStepContingency(), handback_cap=1, shield="first")
    for _ in range(7):
        pilot.act({})
    assert pilot.log.controller == ["contingency"] * 2 + ["shield"] + ["contingency"] * 2 + ["shield", "nominal"]
    assert pilot.log.activations == 2 and pilot.log.handback_alarms == 1 and pilot.log.releases == 1


def test_a_config_given_another_system_gets_that_systems_default_shield():
    from monoavoid.system.systems import SystemConfig, make_system

    for config, options, shield in ((SystemConfig(), {"system": "hybrid-astar"}, "off"),
                                    (SystemConfig(system="rl"), {"system": "hybrid-expert"}, "first"),
                                    (SystemConfig(), {"trigger": "corridor"}, "off"),
                                    (SystemConfig(shield="steer"), {"threshold": 0.4}, "steer")):
        env, pilot = make_system(config, depth="true", **options)
        env.close()
        assert pilot.shield == shield, (config, options)


def test_the_shield_setting_reaches_the_hybrid_from_the_command_line_and_the_api():
    import argparse

    from monoavoid.cli import _add_system_flags, _system_config
    from monoavoid.system.systems import make_system

    parser = argparse.ArgumentParser()
    _add_system_flags(parser)
    config = _system_config(parser.parse_args(["--system", "hybrid-expert", "--shield", "steer"]))
    assert config.shield == "steer"
    env, pilot = make_system(config)
    env.close()
    assert pilot.shield == "steer"


def test_hybrid_expert_flies_the_shield_by_default_and_older_settings_read_as_without_one():
    from dataclasses import asdict

    from monoavoid.system.systems import RECORDED_SINCE, SystemConfig

    assert SystemConfig(system="hybrid-expert").shield == "first"  # chosen by docs/safety.md's rule
    assert SystemConfig(system="hybrid-expert", shield="off").shield == "off"
    assert SystemConfig(system="hybrid-expert", trigger="corridor").shield == "off"  # nothing to rate actions
    for system in ("hybrid-astar", "expert-only", "astar-only", "rl", "straight", "dodge"):
        assert SystemConfig(system=system).shield == "off"
    old = {k: v for k, v in asdict(SystemConfig(system="hybrid-expert")).items() if k != "shield"}
    assert {**asdict(SystemConfig()), **RECORDED_SINCE, **old}["shield"] == "off"  # what flew it then
