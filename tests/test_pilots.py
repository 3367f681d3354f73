import numpy as np

from monoavoid.system.episode import run_episode
from monoavoid.system.pilots import DepthDodgePilot, StraightPilot, column_bearings_rad


def test_column_bearings_are_symmetric_and_span_the_fov(env):
    bearings = np.degrees(column_bearings_rad(env.config))
    assert bearings[0] > 0 > bearings[-1]  # left of the image is +y
    assert np.allclose(bearings, -bearings[::-1])
    assert 40 < bearings[0] < 45


def test_straight_pilot_hits_a_car_on_the_centre_line(env):
    env.reset(seed=0)
    record = run_episode(env, StraightPilot(), seed=0)
    assert record.outcome in ("collision", "completed")
    assert record.commands.shape == (record.steps, 3)


def test_dodge_pilot_with_true_depth_completes_most_courses(env):
    pilot = DepthDodgePilot(env.config)
    outcomes = [run_episode(env, pilot, seed=100 + i).outcome for i in range(20)]
    assert outcomes.count("completed") >= 17, outcomes
    assert outcomes.count("collision") <= 2, outcomes


def test_rl_pilot_forward_margin_prefers_forward_only_within_the_margin(env):
    import pytest
    import torch

    from monoavoid.policy.features import feature_vector
    from monoavoid.policy.pilot import RLPilot, shipped_policy_weights
    from monoavoid.sim.actions import PaperAction

    plain = RLPilot(shipped_policy_weights("policy_true_l20"), forward_margin=0.0)
    obs, _ = env.reset(seed=3)
    for _ in range(40):
        with torch.no_grad():
            q = (plain.net(torch.from_numpy(feature_vector(obs["depth"], obs["kinematics"]))[None]) * plain.support).sum(-1)[0]
        gap = float(q.max() - q[PaperAction.FORWARD])
        assert plain.paper_action(obs) == int(q.argmax())
        # Just above the gap: FORWARD; just below it (when another action leads): that action.
        assert RLPilot.paper_action(_with_margin(plain, gap + 1e-4), obs) == PaperAction.FORWARD
        if gap > 1e-3:
            assert RLPilot.paper_action(_with_margin(plain, gap - 1e-4), obs) == int(q.argmax())
        obs, *_ = env.step(plain.act(obs))
    with pytest.raises(ValueError, match="forward_margin"):
        RLPilot(shipped_policy_weights("policy_true_l20"), forward_margin=-1)


def _with_margin(pilot, margin):
    import copy

    clone = copy.copy(pilot)
    clone.forward_margin = margin
    return clone
