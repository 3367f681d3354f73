"""The Rainbow policy with earlier frames (issue 18, item 3: observation history): the training loop's per-worker
stacking, `RLPilot`'s, and the hybrid and the counterfactual flights keeping the pilot's frames its episode's own."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from monoavoid.features import policy_features, stacked_features
from monoavoid.policy.network import RainbowNet
from monoavoid.policy.pilot import RLPilot
from monoavoid.policy.training import TrainPolicyConfig, _EnvHistories
from monoavoid.weights_io import save_tensors


def _obs(t: int) -> dict[str, np.ndarray]:
    return {"depth": np.full((9, 16), 1.0 + t, np.float32), "kinematics": np.full(16, 0.1 * t, np.float32),
            "track_half_width": np.array([4.0], np.float32)}


def test_each_workers_episodes_stack_as_the_offline_stacking_does():
    histories = _EnvHistories((2,), envs=2)
    frames = np.arange(2 * 5 * 3, dtype=np.float32).reshape(5, 2, 3)  # 5 steps, 2 workers, 3 features
    online = [histories.push(frames[0])]
    last = histories.finish(1, frames[1, 1])  # worker 1's episode ends on its second frame
    online.append(histories.push(frames[1]))  # ... and frames[1, 1] stands for its next episode's first
    for t in range(2, 5):
        online.append(histories.push(frames[t]))
    expected0 = stacked_features(frames[:, 0], np.arange(5), (2,))
    np.testing.assert_array_equal(np.stack(online)[:, 0], expected0)
    np.testing.assert_array_equal(last, np.concatenate([frames[1, 1], frames[0, 1]]))  # step 1: the first frame
    after = frames[1:, 1]  # the new episode: steps 0..3
    np.testing.assert_array_equal(np.stack(online)[1:, 1], stacked_features(after, np.arange(4), (2,)))
    assert np.stack(online).shape == (5, 2, 6)


def test_a_policy_with_a_history_reads_its_episodes_frames(tmp_path):
    torch.manual_seed(0)
    net = RainbowNet(162 * 2).eval()
    net.set_noise(False)
    config = TrainPolicyConfig(inputs="track", history=(2,))
    from dataclasses import asdict

    save_tensors(tmp_path / "h.safetensors", net.state_dict(), {"config": asdict(config)})
    pilot = RLPilot(tmp_path / "h.safetensors")
    assert pilot.frames.history == (2,)
    observations = [_obs(t) for t in range(4)]
    frames = np.stack([policy_features(o["depth"], o, "track") for o in observations])
    stacked = torch.from_numpy(stacked_features(frames, np.arange(4), (2,)))
    with torch.no_grad():
        expected = (net(stacked) * pilot.support).sum(-1).numpy()
    pilot.reset()
    pilot.observe(observations[0])  # a step another controller flew
    got = [pilot.expected_returns(o) for o in observations[1:]]
    np.testing.assert_allclose(got, expected[1:], rtol=1e-5)
    pilot.reset()  # a new episode: its first frame stands in for the earlier ones
    np.testing.assert_allclose(pilot.expected_returns(observations[3]),
                               (net(torch.from_numpy(np.concatenate([frames[3]] * 2))[None]) * pilot.support)
                               .sum(-1)[0].detach().numpy(), rtol=1e-5)
    save_tensors(tmp_path / "one.safetensors", net.state_dict(), {"config": asdict(TrainPolicyConfig(inputs="track"))})
    from monoavoid.weights_io import WeightsError

    with pytest.raises(WeightsError, match="not a RainbowNet"):  # the sidecar must say the history it was trained with
        RLPilot(tmp_path / "one.safetensors")


def test_the_hybrid_shows_a_remembering_pilot_the_steps_the_contingency_flies():
    from monoavoid.system.hybrid import HybridPilot
    from tests.synthetic import StepsContingency

    class Predictor:
        def probability(self, obs, action):
            return 0.9 if obs["t"] == 1 else 0.1

    class RememberingNominal:
        def __init__(self):
            self.seen = []

        def reset(self, seed=None):
            self.seen.append("reset")

        def observe(self, obs):
            self.seen.append(("observe", obs["t"]))

        def act(self, obs):
            self.seen.append(("act", obs["t"]))
            return np.array([0.75, 0, 0], np.float32)

    nominal = RememberingNominal()
    pilot = HybridPilot(nominal, Predictor(), StepsContingency(2))
    pilot.reset(0)
    for t in range(4):
        pilot.act({"t": t})
    # step 1: asked, then overruled (its frame is in); step 2 flown by the contingency: observed
    assert nominal.seen == ["reset", ("act", 0), ("act", 1), ("observe", 2), ("act", 3)]


@pytest.mark.slow
def test_a_history_policy_trains_flies_and_a_counterfactual_leaves_its_frames(tmp_path):
    from monoavoid.policy.training import train_policy
    from monoavoid.sim.env import StreetCourseEnv
    from monoavoid.system.closed_loop import counterfactual_failure
    from monoavoid.weights_io import load_tensors

    out = tmp_path / "h"
    config = TrainPolicyConfig(inputs="track", history=(3,), course="mix", penalty_schedule="20:40",
                               out_dir=str(out), envs=2, learning_starts=20, eval_every=40, eval_episodes=1,
                               checkpoint_every=1000)
    train_policy(config)
    tensors, meta = load_tensors(out / "checkpoint.safetensors", "test")
    assert tensors["online.trunk.0.weight"].shape == (128, 162 * 2) and meta["config"]["history"] == [3]
    with pytest.raises(ValueError, match="another history"):
        train_policy(TrainPolicyConfig(**{**config.__dict__, "history": (), "penalty_schedule": "20:60"}))
    pilot = RLPilot(out / "snapshots" / "steps_0000040.safetensors", depth_key="depth")
    env = StreetCourseEnv(course="mix", action_mode="velocity")
    try:
        obs, _ = env.reset(seed=3)
        pilot.reset()
        for _ in range(5):
            action = pilot.act(obs)
            obs, *_ = env.step(action)
        intended = pilot.act(obs)  # the hybrid's ask: this step's frame is in the history
        before = [frame.copy() for frame in pilot.frames._frames]
        counterfactual_failure(env, pilot, intended, horizon=5)  # the branch pushes its own frames, then undone
        after = list(pilot.frames._frames)
        assert len(after) == len(before) == 4
        for a, b in zip(after, before, strict=True):
            np.testing.assert_array_equal(a, b)
    finally:
        env.close()

