"""The collision predictor's optional earlier frames: offline stacking, online stacking, weights and the hybrid."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from monoavoid.features import FrameHistory, check_history, stacked_features
from monoavoid.safety.network import CollisionNet


def _two_episodes():
    """Frame value = 10 * episode + step, so each stacked column says which frame it came from."""
    step = np.r_[np.arange(5), np.arange(3)]
    episode = np.r_[np.zeros(5, int), np.ones(3, int)]
    return (10 * episode + step).astype(np.float32)[:, None], step


def test_offline_stacking_takes_earlier_frames_of_the_same_episode():
    features, step = _two_episodes()
    stacked = stacked_features(features, step, (1, 3))
    assert stacked.tolist() == [[0, 0, 0], [1, 0, 0], [2, 1, 0], [3, 2, 0], [4, 3, 1],  # too early: the first frame
                                [10, 10, 10], [11, 10, 10], [12, 11, 10]]  # never a frame of the episode before
    assert stacked_features(features, step, ()) is features  # the paper's single frame


def test_online_stacking_matches_the_offline_one():
    rng = np.random.default_rng(0)
    frames = rng.normal(size=(40, 160)).astype(np.float32)
    offline = stacked_features(frames, np.arange(40), (10, 20))
    history = FrameHistory((20, 10))
    for _episode in range(2):  # reset starts afresh
        history.reset()
        for t in range(40):
            history.push(frames[t])
            np.testing.assert_array_equal(history.stacked(), offline[t])
    with pytest.raises(RuntimeError, match="push"):
        FrameHistory((1,)).stacked()


@pytest.mark.parametrize("bad", [(0,), (-5,), (2.5,), (10, 10)])
def test_bad_offsets_are_named(bad):
    with pytest.raises(ValueError, match="history"):
        check_history(bad)


def test_network_with_history_widens_only_its_input():
    net = CollisionNet(history=(10, 20))
    linears = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears][:2] == [(480, 256), (256, 256)]
    assert [(m.in_features, m.out_features) for m in linears][4:] == [(36, 32), (32, 32), (32, 32), (32, 2)]
    assert net(torch.zeros(3, 480), torch.ones(3, dtype=torch.long)).shape == (3, 2)


def test_weights_carry_their_history(tmp_path):
    from monoavoid.safety.predictor import LearnedPredictor, load_collision_net
    from monoavoid.weights_io import WeightsError, save_tensors

    net = CollisionNet(history=(2,))
    save_tensors(tmp_path / "h.safetensors", net.state_dict(), {"history": [2]})
    loaded, _ = load_collision_net(tmp_path / "h.safetensors")
    assert loaded.history == (2,)
    save_tensors(tmp_path / "wrong.safetensors", net.state_dict(), {"history": []})
    with pytest.raises(WeightsError, match="history"):
        load_collision_net(tmp_path / "wrong.safetensors")

    # Online: each step's probability reads that step's frame and the one two steps before (first frame early on).
    predictor = LearnedPredictor(tmp_path / "h.safetensors", depth_key="depth")
    observations = [{"depth": np.full((9, 16), 3.0 * t, np.float32), "kinematics": np.zeros(16, np.float32)} for t in range(4)]
    from monoavoid.features import feature_vector

    frames = np.stack([feature_vector(o["depth"], o["kinematics"]) for o in observations])
    expected = net.collision_probability(torch.from_numpy(stacked_features(frames, np.arange(4), (2,))),
                                         torch.ones(4, dtype=torch.long)).numpy()
    forward = np.array([0.75, 0.0, 0.0], np.float32)  # FORWARD
    predictor.reset()
    predictor.observe(observations[0])  # a step somebody else flew still enters the history
    got = [predictor.probability(o, forward) for o in observations[1:]]
    np.testing.assert_allclose(got, expected[1:], rtol=1e-5)


def test_ensemble_weights_load_and_fly_as_the_members_mean(tmp_path):
    from monoavoid.safety.network import CollisionEnsemble
    from monoavoid.safety.predictor import LearnedPredictor
    from monoavoid.weights_io import WeightsError, save_tensors

    torch.manual_seed(0)
    ensemble = CollisionEnsemble(2, history=(1,))
    save_tensors(tmp_path / "e.safetensors", ensemble.state_dict(), {"history": [1], "members": 2})
    save_tensors(tmp_path / "three.safetensors", ensemble.state_dict(), {"history": [1], "members": 3})
    with pytest.raises(WeightsError, match=r"members\.2"):  # the third member the sidecar promises is missing
        LearnedPredictor(tmp_path / "three.safetensors", depth_key="depth")
    predictor = LearnedPredictor(tmp_path / "e.safetensors", depth_key="depth")
    obs = {"depth": np.full((9, 16), 4.0, np.float32), "kinematics": np.zeros(16, np.float32)}
    from monoavoid.features import feature_vector

    frame = torch.from_numpy(np.concatenate([feature_vector(obs["depth"], obs["kinematics"])] * 2))[None]
    members = [float(m.collision_probability(frame, torch.tensor([1]))[0]) for m in ensemble.members]
    predictor.reset()
    assert predictor.probability(obs, np.array([0.75, 0.0, 0.0], np.float32)) == pytest.approx(np.mean(members), rel=1e-5)


def test_hybrid_feeds_the_predictor_every_step_and_resets_it():
    from monoavoid.system.hybrid import HybridPilot
    from tests.synthetic import StepsContingency

    class Remembering:
        def __init__(self):
            self.seen, self.resets = [], 0

        def reset(self):
            self.resets += 1

        def observe(self, obs):
            self.seen.append(("observe", obs["t"]))

        def probability(self, obs, action):
            self.seen.append(("probability", obs["t"]))
            return 0.9 if obs["t"] == 1 else 0.1

    class Nominal:
        def reset(self, seed=None):
            pass

        def act(self, obs):
            return np.array([0.75, 0, 0], np.float32)

    predictor = Remembering()
    pilot = HybridPilot(Nominal(), predictor, StepsContingency(2))
    pilot.reset(0)
    for t in range(4):
        pilot.act({"t": t})
    assert predictor.resets == 1  # the episode's start only: the hand-back after step 2 keeps the frames
    # Step 1 raises the alarm (its frame came with the probability); the contingency flies steps 1 and 2.
    assert predictor.seen == [("probability", 0), ("probability", 1), ("observe", 2), ("probability", 3)]


def test_shipped_predictors_name_their_history():
    from monoavoid.safety.predictor import load_collision_net

    assert load_collision_net("collision_rl_3frame")[0].history == (10, 20)
    assert load_collision_net("collision_rl_4frame")[0].history == (5, 10, 20)
    ensemble, sidecar = load_collision_net("collision_rl_ensemble")
    assert len(ensemble.members) == sidecar["members"] == 6 and ensemble.history == (5, 10, 20)
    averaged, sidecar = load_collision_net("collision_rl_ema")
    assert len(averaged.members) == sidecar["members"] == 6 and averaged.history == (5, 10, 20)
    assert sidecar["config"]["ema"] == 0.999
    for single in ("collision_rl", "collision_rl_paper", "collision_straight"):  # Table 4's single frame
        assert load_collision_net(single)[0].history == ()
