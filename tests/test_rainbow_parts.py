from dataclasses import replace

import numpy as np
import pytest
import torch

from monoavoid.features import feature_vector
from monoavoid.policy.agent import RainbowAgent, RainbowConfig
from monoavoid.policy.distributional import n_step_returns, project_distribution
from monoavoid.policy.network import RainbowNet
from monoavoid.policy.replay import PrioritizedReplay, SumTree


def test_noise_differs_between_acting_passes_and_sigma_gets_gradients():
    agent = RainbowAgent(RainbowConfig(seed=1))
    agent.online.eval()  # noise must stay on while acting even in eval mode
    x = torch.randn(256, 160)
    agent.online.set_noise(True)
    agent.online.reset_noise()
    first = agent.q_values(x).detach()
    agent.online.reset_noise()
    second = agent.q_values(x).detach()
    assert not torch.allclose(first, second)
    acts_a = agent.act(x.numpy(), explore=True)
    assert acts_a.shape == (256,)
    greedy_a, greedy_b = agent.act(x.numpy(), explore=False), agent.act(x.numpy(), explore=False)
    assert np.array_equal(greedy_a, greedy_b)  # no noise when evaluating greedily
    agent.online(x)[:, 0, -1].sum().backward()  # (a sum of all logits would cancel the advantage stream)
    for layer in agent.online.noisy_layers():
        assert layer.weight_sigma.grad is not None and layer.weight_sigma.grad.abs().sum() > 0


def test_c51_projection_matches_a_hand_worked_example():
    support = torch.tensor([-1.0, 0.0, 1.0])
    # Next-state mass all on atom z = 0; reward 0.5, discount 0.5: Tz = 0.5 + 0.5 z -> {0, 0.5, 1}.
    next_probs = torch.tensor([[0.2, 0.5, 0.3]])
    target = project_distribution(next_probs, torch.tensor([0.5]), torch.tensor([0.5]), support)
    # z=-1 -> 0.0 (atom 1, all 0.2); z=0 -> 0.5 (half to atoms 1 and 2: 0.25 each); z=1 -> 1.0 (atom 2, 0.3).
    assert torch.allclose(target, torch.tensor([[0.0, 0.45, 0.55]]))
    # A terminal transition (discount 0) puts all mass at the clipped reward.
    terminal = project_distribution(next_probs, torch.tensor([-3.0]), torch.tensor([0.0]), support)
    assert torch.allclose(terminal, torch.tensor([[1.0, 0.0, 0.0]]))


def test_n_step_returns_match_a_hand_computed_trajectory():
    rewards = np.array([1.0, 2.0, 3.0, -20.0, 5.0])
    dones = np.array([False, False, False, True, False])
    returns, used, ended = n_step_returns(rewards, dones, gamma=0.5, n=3)
    assert returns[0] == pytest.approx(1 + 0.5 * 2 + 0.25 * 3)
    assert returns[1] == pytest.approx(2 + 0.5 * 3 + 0.25 * -20) and ended[1]
    assert returns[3] == pytest.approx(-20) and used[3] == 1 and ended[3]
    assert returns[4] == pytest.approx(5) and used[4] == 1 and not ended[4]


def test_dueling_streams_combine_as_v_plus_a_minus_mean_a():
    net = RainbowNet(atoms=5)
    net.set_noise(False)
    x = torch.randn(3, 160)
    h = net.trunk(x)
    value = net.value_out(net.value(h)).view(-1, 1, 5)
    advantage = net.advantage_out(net.advantage(h)).view(-1, 4, 5)
    assert torch.allclose(net.logits(x), value + advantage - advantage.mean(1, keepdim=True))
    assert torch.allclose(net(x).sum(-1), torch.ones(3, 4))


def test_target_net_evaluates_the_online_argmax():
    agent = RainbowAgent(RainbowConfig(atoms=3, v_min=-1, v_max=1))
    next_obs = torch.randn(4, 160)
    with torch.no_grad():
        online_best = agent.q_values(next_obs).argmax(1)
        # Make the target net different from the online one.
        for p in agent.target.parameters():
            p.add_(torch.randn_like(p) * 0.5)
        expected = project_distribution(agent.target(next_obs)[torch.arange(4), online_best], torch.zeros(4),
                                        torch.ones(4) * 0.9, agent.support)
    assert torch.allclose(agent.target_distribution(next_obs, torch.zeros(4), torch.ones(4) * 0.9), expected)


def test_sum_tree_with_a_non_power_of_two_capacity_past_the_wrap():
    replay = PrioritizedReplay(capacity=37, obs_dim=2, seed=0)
    for i in range(37 + 20):  # wraps past the start
        replay.add(np.full(2, i, np.float32), 0, float(i), 0.9, np.zeros(2, np.float32))
    assert len(replay) == 37
    assert replay.obs[:20, 0].tolist() == list(range(37, 57))
    tree = SumTree(5)
    tree.update(np.arange(5), np.array([1.0, 2.0, 3.0, 4.0, 0.0]))
    assert tree.total == 10.0
    assert tree.find(np.array([0.5, 1.5, 3.5, 9.99])).tolist() == [0, 1, 2, 3]
    index, weights = replay.sample(64, beta=0.4)
    assert index.max() < 37 and weights.max() == pytest.approx(1.0)


def test_priorities_change_after_an_update():
    agent = RainbowAgent(RainbowConfig(batch_size=8))
    replay = PrioritizedReplay(capacity=50, obs_dim=160, seed=1)
    rng = np.random.default_rng(0)
    for _ in range(50):
        replay.add(rng.normal(size=160).astype(np.float32), int(rng.integers(4)), float(rng.normal()), 0.97,
                   rng.normal(size=160).astype(np.float32))
    before = replay.tree.leaf(np.arange(50)).copy()
    agent.learn(replay)
    after = replay.tree.leaf(np.arange(50))
    assert (before != after).sum() >= 1
    assert np.allclose(before[after == before], before[after == before])


def test_feature_vector_shape_and_range():
    features = feature_vector(np.full((9, 16), 45.0), np.zeros(16))
    assert features.shape == (160,) and features[:144].max() == 1.0
    assert feature_vector(np.zeros((3, 9, 16)), np.ones((3, 16))).shape == (3, 160)


def test_shipped_true_depth_policy_loads_and_flies(env):
    from monoavoid.policy.pilot import RLPilot

    pilot = RLPilot("policy_true_l20")
    obs, _ = env.reset(seed=321)
    actions = set()
    for _ in range(30):
        action = pilot.act(obs)
        assert env.action_space.contains(action)
        actions.add(pilot.paper_action(obs))
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    assert actions <= {0, 1, 2, 3}
    assert pilot.sidecar["penalty"] == 20.0 and pilot.sidecar["depth"] == "true"


def test_policy_weights_that_are_not_a_rainbow_net_are_refused(tmp_path):
    from monoavoid.policy.pilot import RLPilot
    from monoavoid.weights_io import WeightsError

    with pytest.raises(WeightsError, match="is not a RainbowNet"):
        RLPilot("depth")


def test_replay_buffer_saves_and_restores_past_the_wrap(tmp_path):
    import numpy as np

    from monoavoid.policy.replay import PrioritizedReplay

    replay = PrioritizedReplay(37, 4, alpha=0.5, seed=3)
    for i in range(50):
        replay.add(np.full(4, i, np.float32), i % 4, float(i), 0.9, np.full(4, i + 1, np.float32))
    replay.update_priorities(np.array([1, 5]), np.array([3.0, 0.2]))
    replay.save(tmp_path / "replay.npz")
    restored = PrioritizedReplay(37, 4, alpha=0.5, seed=99)
    restored.load(tmp_path / "replay.npz")
    assert len(restored) == 37 and restored.position == replay.position
    np.testing.assert_array_equal(restored.obs, replay.obs)
    a, wa = replay.sample(8, 0.4)
    b, wb = restored.sample(8, 0.4)  # same priorities and generator state: same draw
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(wa, wb)
    with pytest.raises(ValueError, match="capacity"):
        PrioritizedReplay(40, 4).load(tmp_path / "replay.npz")


def test_edge_features_are_the_distances_to_each_track_edge():
    from monoavoid.features import POLICY_INPUTS, edge_features, policy_features

    kinematics = np.zeros((2, 16), np.float32)
    kinematics[:, 0] = [1.0, -4.0]  # p_y: 1 m left of the centre line, 4 m right of it
    edges = edge_features(kinematics, np.array([[3.0], [3.0]]))
    assert np.allclose(edges * 5.0, [[2.0, 4.0], [7.0, -1.0]])  # the second is 1 m beyond the right edge
    obs = {"kinematics": kinematics[0], "track_half_width": np.array([3.0], np.float32)}
    track = policy_features(np.full((9, 16), 10.0), obs, "track")
    assert track.shape == (POLICY_INPUTS["track"],)
    assert np.array_equal(track[:160], policy_features(np.full((9, 16), 10.0), obs, "paper"))
    with pytest.raises(ValueError, match="policy inputs must be one of"):
        policy_features(np.zeros((9, 16)), obs, "edges")


def test_the_averaged_network_follows_the_online_one_at_its_decay():
    import torch

    from monoavoid.policy.agent import RainbowAgent, RainbowConfig

    agent = RainbowAgent(RainbowConfig(ema_decay=0.9))
    assert agent.ema is not None
    before = {k: v.clone() for k, v in agent.ema.state_dict().items()}
    with torch.no_grad():
        for p in agent.online.parameters():
            p.add_(1.0)
    agent.update_ema()
    for name, value in agent.ema.named_parameters():
        assert torch.allclose(value, before[name] + 0.1, atol=1e-6), name
    assert RainbowAgent(RainbowConfig(ema_decay=0.0)).ema is None


def test_the_return_support_covers_the_schedules_largest_penalty_and_the_seed_reaches_torch():
    from monoavoid.policy.training import TrainPolicyConfig

    assert TrainPolicyConfig(penalty_schedule="20:1000").rainbow.v_min == -25.0  # as before for lambda 20
    curriculum = TrainPolicyConfig(penalty_schedule="20:1000,30:1000,40:1000", seed=3)
    assert curriculum.rainbow.v_min == -45.0 and curriculum.rainbow.seed == 3
    # a collision at lambda 40 is seen as -40, not clipped to the support's end
    support = torch.linspace(curriculum.rainbow.v_min, curriculum.rainbow.v_max, curriculum.rainbow.atoms)
    target = project_distribution(torch.full((1, len(support)), 1 / len(support)), torch.tensor([-40.0]),
                                  torch.tensor([0.0]), support)
    assert float((target * support).sum()) == pytest.approx(-40.0, abs=1e-4)
    first, second = RainbowAgent(replace(curriculum.rainbow, seed=0)), RainbowAgent(curriculum.rainbow)
    assert not torch.equal(next(first.online.parameters()), next(second.online.parameters()))


def test_a_resumed_run_keeps_the_support_and_seed_it_was_started_with(tmp_path):
    import json

    from monoavoid.policy.training import TrainPolicyConfig, _as_the_network_began

    config = TrainPolicyConfig(penalty_schedule="20:1000,40:1000", seed=1, out_dir=str(tmp_path))
    checkpoint = tmp_path / "checkpoint.safetensors"
    assert _as_the_network_began(config, checkpoint) is config  # nothing to resume
    checkpoint.write_bytes(b"")
    old = {"config": {"rainbow": {"v_max": 35.0, "atoms": 51}}}  # from before v_min and the seed were derived
    checkpoint.with_suffix(".json").write_text(json.dumps(old))
    resumed = _as_the_network_began(config, checkpoint)
    assert (resumed.rainbow.v_min, resumed.rainbow.seed) == (-25.0, 0)


def test_projection_at_the_supports_ends_stays_on_its_atoms():
    support = torch.linspace(-45.0, 35.0, 51)
    probs = torch.full((3, 51), 1 / 51)
    target = project_distribution(probs, torch.tensor([35.0, 1e6, -1e6]), torch.tensor([0.0, 0.0, 0.0]), support)
    assert torch.allclose(target.sum(1), torch.ones(3)) and target[0, -1] == pytest.approx(1.0)
    assert target[1, -1] == pytest.approx(1.0) and target[2, 0] == pytest.approx(1.0)


def test_sampling_never_returns_a_slot_past_the_stored_transitions():
    replay = PrioritizedReplay(1000, 4, 0.5, seed=0)
    for _ in range(3):
        replay.add(np.zeros(4, np.float32), 0, 0.0, 0.99, np.zeros(4, np.float32))
    for _ in range(200):
        index, weights = replay.sample(64, 0.4)
        assert index.max() < 3 and np.isfinite(weights).all()
    # where rounding in the descent lands on an empty slot (priority 0: an infinite weight, a NaN batch)
    replay.tree.find = lambda mass: np.full(len(mass), 999)
    index, weights = replay.sample(8, 0.4)
    assert (index == 2).all() and np.isfinite(weights).all()


def test_a_resumed_older_run_keeps_its_stage_optimiser_and_beta_and_a_fine_tune_its_support(tmp_path):
    import json

    from monoavoid.policy.training import TrainPolicyConfig, _as_the_network_began

    checkpoint = tmp_path / "checkpoint.safetensors"
    checkpoint.write_bytes(b"")
    checkpoint.with_suffix(".json").write_text(json.dumps({"config": {"rainbow": {"v_min": -25.0, "seed": 0}}}))
    resumed = _as_the_network_began(TrainPolicyConfig(penalty_schedule="20:1000,40:1000"), checkpoint)
    assert not resumed.fresh_optimizer_per_stage and not resumed.beta_over_schedule
    assert TrainPolicyConfig().fresh_optimizer_per_stage and TrainPolicyConfig().beta_over_schedule
    init = tmp_path / "shipped.safetensors"
    init.with_suffix(".json").write_text(json.dumps({"config": {"rainbow": {"v_min": -25.0, "v_max": 35.0,
                                                                            "atoms": 51, "seed": 0}}}))
    fine_tune = TrainPolicyConfig(penalty_schedule="40:1000", init_weights=str(init), seed=2)
    adopted = _as_the_network_began(fine_tune, tmp_path / "none" / "checkpoint.safetensors")
    assert (adopted.rainbow.v_min, adopted.rainbow.seed) == (-25.0, 2)  # the network's support, the run's seed


def test_the_fused_adam_makes_the_per_tensor_update_and_survives_a_restore():
    """The fused kernel is the same Adam (to rounding); a restored state keeps it fused, not the saved flags."""
    import torch

    from monoavoid.policy.agent import RainbowAgent, RainbowConfig
    from monoavoid.weights_io import optimizer_tensors, restore_optimizer

    fused, loop = RainbowAgent(RainbowConfig(v_min=-25.0), 162), RainbowAgent(RainbowConfig(v_min=-25.0), 162)
    for group in loop.optimizer.param_groups:
        group["foreach"], group["fused"] = False, None
    for agent in (fused, loop):
        for p in agent.online.parameters():
            p.grad = torch.ones_like(p) * 0.1
        agent.optimizer.step()
    for a, b in zip(fused.online.parameters(), loop.online.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)
    tensors, meta = optimizer_tensors(loop.optimizer)  # saved with the per-tensor flags
    restored = RainbowAgent(RainbowConfig(v_min=-25.0), 162)
    restore_optimizer(restored.optimizer, tensors, meta)
    assert restored.optimizer.param_groups[0]["fused"] is None
    restored.fuse_optimizer()
    assert restored.optimizer.param_groups[0]["fused"] is True
    assert restored.optimizer.state_dict()["state"][0]["step"] == 1
