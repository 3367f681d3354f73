"""Collision predictor: labels, network, metrics, training and collection."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from monoavoid.safety.labels import collision_labels, episode_labels
from monoavoid.safety.metrics import (
    alarm_statistics,
    average_precision,
    natural_balance,
    paper_protocol,
    protocol_interval,
    roc_auc,
)
from monoavoid.safety.network import CollisionNet
from monoavoid.sim.actions import PaperAction, nearest_paper_action, paper_action_to_velocity, velocity_action
from monoavoid.weights_io import load_tensors
from tests.synthetic import retrain_in_place, synthetic_collision_shards


def test_labels_mark_the_ten_steps_before_a_collision():
    flags = np.zeros(15, bool)
    flags[-1] = True
    labels = collision_labels(flags)
    assert labels.tolist() == [False] * 5 + [True] * 10


def test_labels_of_an_episode_shorter_than_the_horizon():
    assert collision_labels(np.array([0, 0, 0, 1], bool)).tolist() == [True] * 4
    assert collision_labels(np.array([0, 0, 0], bool)).tolist() == [False] * 3  # no collision: all negative


def test_labels_with_another_horizon_and_a_single_step():
    assert collision_labels(np.array([0, 0, 0, 0, 1], bool), horizon=2).tolist() == [False, False, False, True, True]
    assert collision_labels(np.array([1], bool)).tolist() == [True]


def test_labels_never_cross_episode_boundaries():
    collided = np.array([0, 0, 1, 0, 0, 0], bool)  # episode 7 collides at its last step; episode 8 completes
    episode = np.array([7, 7, 7, 8, 8, 8])
    assert episode_labels(collided, episode).tolist() == [True, True, True, False, False, False]


def test_bad_label_input_is_named():
    with pytest.raises(ValueError, match="horizon"):
        collision_labels(np.zeros(3, bool), horizon=0)
    with pytest.raises(ValueError, match="1-D"):
        collision_labels(np.zeros((2, 3), bool))


def test_network_follows_table_4_and_reads_the_action():
    net = CollisionNet()
    linears = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [
        (160, 256), (256, 256), (256, 128), (128, 32), (36, 32), (32, 32), (32, 32), (32, 2)]
    torch.manual_seed(0)
    x = torch.randn(5, 160)
    logits = [net(x, torch.full((5,), a)) for a in range(4)]
    assert logits[0].shape == (5, 2)
    assert not torch.allclose(logits[0], logits[3])  # the one-hot action changes the output
    p = net.collision_probability(x, torch.zeros(5, dtype=torch.long))
    assert torch.all((p > 0) & (p < 1))


def test_nearest_paper_action_inverts_the_paper_table():
    for action in PaperAction:
        assert nearest_paper_action(velocity_action(*paper_action_to_velocity(action))) == action
    assert nearest_paper_action(velocity_action(2.0, 0.0)) == PaperAction.FORWARD


def test_paper_protocol_of_a_perfect_and_of_a_blind_predictor():
    labels = np.r_[np.ones(20, bool), np.zeros(200, bool)]
    perfect = paper_protocol(labels.astype(float), labels, batches=500)
    assert perfect["f1"] == 1.0 and perfect["recall"] == 1.0
    assert perfect["tpr"] == pytest.approx(8 / 32) and perfect["tnr"] == pytest.approx(24 / 32)
    blind = paper_protocol(np.zeros(len(labels)), labels, batches=500)
    assert blind["recall"] == 0.0 and blind["fnr"] == pytest.approx(8 / 32)
    with pytest.raises(ValueError, match="positive"):
        paper_protocol(np.zeros(5), np.zeros(5, bool))


def test_protocol_interval_reflects_which_episodes_the_test_set_holds():
    rng = np.random.default_rng(0)
    # 40 episodes of 50 frames, the last 10 of each positive; every episode alike: 2 of its positives missed and
    # 1 of its negatives alarmed, so resampling episodes cannot move the figures.
    labels = np.tile(np.r_[np.zeros(40, bool), np.ones(10, bool)], 40)
    episode = np.repeat(np.arange(40), 50)
    p = np.tile(np.r_[0.9, np.zeros(39), 0.1, 0.1, np.full(8, 0.9)], 40)
    alike = protocol_interval(p, labels, episode, resamples=200)
    recall, fpr = 0.8, 1 / 40
    f1 = 2 * 8 * recall / (2 * 8 * recall + 24 * fpr + 8 * (1 - recall))  # by hand
    assert alike["recall"] == pytest.approx(recall) and alike["f1"] == pytest.approx(f1)
    assert alike["f1_95"] == pytest.approx([f1, f1]) and alike["episodes"] == 40
    # The expectation it resamples is what the protocol's batches estimate.
    assert paper_protocol(p, labels, batches=25_000)["f1"] == pytest.approx(f1, abs=0.003)
    # Misses concentrated in a few episodes: the same pooled recall, but a wide interval around it.
    lumpy = p.copy()
    lumpy[labels] = 0.9
    for e in rng.choice(40, 8, replace=False):
        lumpy[e * 50 + 40: e * 50 + 50] = 0.1  # 8 episodes missed entirely: recall 0.8 again
    wide = protocol_interval(lumpy, labels, episode, resamples=500)
    assert wide["recall"] == pytest.approx(recall)
    low, high = wide["recall_95"]
    assert low < recall - 0.08 and high > recall + 0.08


def test_auroc_and_average_precision_against_hand_worked_values():
    p = np.array([0.9, 0.8, 0.7, 0.6, 0.2])
    y = np.array([1, 0, 1, 0, 0], bool)
    # positive pairs ranked above negatives: 0.9 > all 3; 0.7 > 0.6, 0.2 -> 5 of 6
    assert roc_auc(p, y) == pytest.approx(5 / 6)
    # precision at the positives: 1/1, 2/3
    assert average_precision(p, y) == pytest.approx((1 + 2 / 3) / 2)
    assert natural_balance(p, y)["recall"] == 1.0


def test_lead_time_and_false_alarms_by_hand():
    # episode 0: alarm at steps 1 (false: far from the collision) and 6..8, collision at step 8
    # episode 1: completes, one false alarm run
    p = np.array([0, 0.9, 0, 0, 0, 0, 0.8, 0.9, 0.7, 0, 0.6, 0.6, 0])
    collided = np.zeros(13, bool)
    collided[8] = True
    episode = np.array([0] * 9 + [1] * 4)
    labels = episode_labels(collided, episode, horizon=3)  # steps 6, 7, 8 positive
    stats = alarm_statistics(p, labels, collided, episode)
    assert stats["lead_time_steps"] == [3]
    assert stats["missed_collisions"] == 0
    assert stats["false_alarms_per_episode"] == pytest.approx(1.0)  # one per episode
    assert stats["episodes_with_false_alarm_rate"] == 1.0
    # An alarm run that starts one step before the horizon and runs into it is an early warning, not a false one.
    early = p.copy()
    early[5] = 0.9
    stats = alarm_statistics(early, labels, collided, episode)
    assert stats["lead_time_steps"] == [4] and stats["false_alarms_per_episode"] == pytest.approx(1.0)
    assert stats["undetermined_alarms"] == 0
    # A run over a step whose label was never computed (--label-every) is undetermined, not false.
    known = np.ones(13, bool)
    known[11] = False
    stats = alarm_statistics(p, labels, collided, episode, known=known)
    assert stats["false_alarms_per_episode"] == pytest.approx(0.5) and stats["undetermined_alarms"] == 1
    assert stats["lead_time_steps"] == [3]


def test_training_learns_a_separable_signal_and_resumes(tmp_path):
    from monoavoid.safety.data import load_collision_data
    from monoavoid.safety.evaluation import evaluate_collision, load_net
    from monoavoid.safety.training import TrainCollisionConfig, split_by_episode, train_collision

    synthetic_collision_shards(tmp_path / "data")
    data = load_collision_data(tmp_path / "data")
    assert data.episodes == 40 and data.labels.sum() == 20 * 10
    train, val = split_by_episode(data, 0.25, 0)
    assert not set(data.episode[train]) & set(data.episode[val])  # split by episode, never by frame
    config = TrainCollisionConfig(data=(str(tmp_path / "data"),), out_dir=str(tmp_path / "run"), batches=300,
                                  eval_every=150, val_fraction=0.25)
    first = train_collision(TrainCollisionConfig(**{**config.__dict__, "batches": 150}))
    assert first["batches"] == 150
    summary = train_collision(config)  # resumes from batch 150
    assert summary["batches"] == 300 and [h["batches"] for h in summary["history"]] == [150, 300]
    # ... to the very network an uninterrupted run trains (the batch sampler's state is checkpointed)
    straight = train_collision(TrainCollisionConfig(**{**config.__dict__, "out_dir": str(tmp_path / "straight")}))
    assert straight["history"] == summary["history"]
    resumed, _ = load_tensors(tmp_path / "run" / "checkpoint.safetensors", "train")
    uninterrupted, _ = load_tensors(tmp_path / "straight" / "checkpoint.safetensors", "train")
    assert all(torch.equal(resumed[k], uninterrupted[k]) for k in uninterrupted if k.startswith("net."))
    figures, _ = evaluate_collision(load_net(tmp_path / "run" / "best.safetensors"), data, batches=200)
    assert figures["recall"] > 0.9 and figures["natural"]["auroc"] > 0.95


def test_training_without_positives_says_what_to_do(tmp_path):
    from monoavoid.safety.training import TrainCollisionConfig, train_collision

    folder = tmp_path / "data"
    folder.mkdir()
    np.savez(folder / "shard_00000.npz", features=np.zeros((5, 160), np.float32), actions=np.ones(5, np.int8),
             collided=np.zeros(5, bool), episode=np.full(5, 1), step=np.arange(5), outcome=np.array(["completed"]))
    with pytest.raises(ValueError, match="collect more episodes"):
        train_collision(TrainCollisionConfig(data=(str(folder),), out_dir=str(tmp_path / "run")))
    with pytest.raises(FileNotFoundError, match="collect-collision"):
        train_collision(TrainCollisionConfig(data=(str(tmp_path / "empty"),), out_dir=str(tmp_path / "run")))


@pytest.mark.slow
def test_collection_resumes_and_refuses_other_settings(tmp_path):
    from monoavoid.safety.data import load_collision_data
    from monoavoid.system.collect_collision import CollectCollisionConfig, collect_collision

    config = CollectCollisionConfig(pilot="straight", episodes=2, seed=0, out_dir=str(tmp_path), depth="true",
                                    workers=1, episodes_per_shard=1)
    sizes = collect_collision(config)
    assert sizes["episodes"] == 2 and sizes["collisions"] >= 1
    first = load_collision_data(tmp_path)
    assert first.features.shape[1] == 160 and set(first.actions.tolist()) == {1}  # straight = FORWARD
    assert np.all(first.track_half_width == 5.0)  # the paper's track, kept per step for the "track" inputs
    (tmp_path / "shard_00001.npz").unlink()  # as if killed before the second shard landed
    (tmp_path / "shard_00000.npz").touch()  # the kept shard is not rewritten
    mtime = (tmp_path / "shard_00000.npz").stat().st_mtime_ns
    collect_collision(config)
    again = load_collision_data(tmp_path)
    assert (tmp_path / "shard_00000.npz").stat().st_mtime_ns == mtime
    np.testing.assert_array_equal(first.features, again.features)
    np.testing.assert_array_equal(first.labels, again.labels)
    with pytest.raises(ValueError, match="pilot"):
        collect_collision(CollectCollisionConfig(**{**config.__dict__, "pilot": "rl"}))


def test_folders_loaded_together_keep_their_episodes_apart(tmp_path):
    from monoavoid.safety.data import load_collision_data

    synthetic_collision_shards(tmp_path / "a", episodes=10)
    synthetic_collision_shards(tmp_path / "b", episodes=10, seed=1)  # the same course seeds 100..109
    both = load_collision_data(tmp_path / "a", tmp_path / "b")
    assert both.episodes == 20
    assert both.labels.sum() == load_collision_data(tmp_path / "a").labels.sum() * 2



def test_no_frame_of_a_validation_course_trains_whichever_folder_flew_it(tmp_path):
    from monoavoid.safety.data import SOURCE_SHIFT, load_collision_data
    from monoavoid.safety.training import TrainCollisionConfig, _split

    synthetic_collision_shards(tmp_path / "a", episodes=20)
    synthetic_collision_shards(tmp_path / "b", episodes=20, seed=1)  # the same course seeds, flown again
    synthetic_collision_shards(tmp_path / "c", episodes=20, seed=2)  # and again, as --train-only
    config = TrainCollisionConfig(data=(str(tmp_path / "a"), str(tmp_path / "b")), train_only=(str(tmp_path / "c"),),
                                  out_dir=str(tmp_path / "run"), val_fraction=0.25)
    data = load_collision_data(*config.data, *config.train_only)
    train, val, sizes = _split(config, data)
    course = (1 << SOURCE_SHIFT) - 1
    assert val.episodes >= 1 and not set((train.episode & course).tolist()) & set((val.episode & course).tolist())
    assert sizes["frames_sharing_a_validation_course"] > 0
    assert sizes["train_frames"] + sizes["val_frames"] + sizes["frames_sharing_a_validation_course"] == sizes["frames"]


def test_ensemble_probability_is_the_members_mean():
    import torch

    from monoavoid.safety.network import CollisionEnsemble

    torch.manual_seed(0)
    ensemble = CollisionEnsemble(3, history=(10,))
    features, actions = torch.randn(5, 320), torch.tensor([0, 1, 2, 3, 1])
    members = torch.stack([m.collision_probability(features, actions) for m in ensemble.members])
    assert not torch.allclose(members[0], members[1])  # independently initialised
    assert torch.allclose(ensemble.collision_probability(features, actions), members.mean(0))
    with torch.no_grad():
        assert torch.allclose(torch.softmax(ensemble(features, actions), 1)[:, 1], members.mean(0), atol=1e-6)
    with pytest.raises(ValueError, match=">= 2 members"):
        CollisionEnsemble(1)


def test_ensemble_training_shares_one_split_saves_every_member_and_resumes(tmp_path):
    import json

    from monoavoid.safety.data import load_collision_data
    from monoavoid.safety.evaluation import evaluate_collision
    from monoavoid.safety.network import CollisionEnsemble
    from monoavoid.safety.predictor import load_collision_net
    from monoavoid.safety.training import TrainCollisionConfig, train_collision

    synthetic_collision_shards(tmp_path / "data")
    config = TrainCollisionConfig(data=(str(tmp_path / "data"),), out_dir=str(tmp_path / "run"), batches=200,
                                  eval_every=100, val_fraction=0.25, history=(5,), members=2, seed=7)
    summary = train_collision(config)
    assert [m["seed"] for m in summary["member_summaries"]] == [7, 8]
    assert summary["member_summaries"][0]["data"] == summary["member_summaries"][1]["data"] == summary["data"]  # one split
    net, sidecar = load_collision_net(tmp_path / "run" / "best.safetensors")
    assert isinstance(net, CollisionEnsemble) and len(net.members) == 2 and net.history == (5,)
    first, second = (m.state[0].weight for m in net.members)
    assert not first.allclose(second)
    assert sidecar["members"] == 2 and len(sidecar["member_validation"]) == 2
    assert 0 <= sidecar["validation"]["val_protocol_f1"] <= 1
    figures, _ = evaluate_collision(net, load_collision_data(tmp_path / "data"), batches=200)
    assert figures["recall"] > 0.9 and figures["natural"]["auroc"] > 0.95
    # A rerun finds both members finished: nothing is retrained, the same ensemble comes back.
    member_checkpoint = tmp_path / "run" / "member_1" / "checkpoint.safetensors"
    before = member_checkpoint.stat().st_mtime_ns
    again = train_collision(config)
    assert member_checkpoint.stat().st_mtime_ns == before
    assert again["validation"] == summary["validation"]
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["best_batches"] == summary["best_batches"]
    # Members trained otherwise are not passed off as this ensemble's.
    with pytest.raises(ValueError, match=r"other settings \(lr: 0.001 -> 0.0005\)"):
        train_collision(TrainCollisionConfig(**{**config.__dict__, "lr": 5e-4}))


def test_weight_averaging_keeps_the_moving_average_and_resumes_it(tmp_path):
    from monoavoid.safety.data import load_collision_data
    from monoavoid.safety.evaluation import evaluate_collision, load_net
    from monoavoid.safety.training import TrainCollisionConfig, train_collision
    from monoavoid.weights_io import load_tensors

    synthetic_collision_shards(tmp_path / "data")
    config = TrainCollisionConfig(data=(str(tmp_path / "data"),), out_dir=str(tmp_path / "run"), batches=300,
                                  eval_every=300, val_fraction=0.25, ema=0.9)
    train_collision(config)
    checkpoint = tmp_path / "run" / "checkpoint.safetensors"
    before, _ = load_tensors(checkpoint, "test")
    name = "head.6.weight"
    assert not before[f"net.{name}"].allclose(before[f"ema.{name}"])  # the average is not the trained weights
    best, _ = load_tensors(tmp_path / "run" / "best.safetensors", "test")
    assert best[name].equal(before[f"ema.{name}"])  # the average is what is kept
    figures, _ = evaluate_collision(load_net(tmp_path / "run" / "best.safetensors"), load_collision_data(tmp_path / "data"), batches=200)
    assert figures["recall"] > 0.9 and figures["natural"]["auroc"] > 0.95
    # One more batch after a resume: average <- 0.9 average + 0.1 weights, from the average that was saved.
    train_collision(TrainCollisionConfig(**{**config.__dict__, "batches": 301}))
    after, _ = load_tensors(checkpoint, "test")
    expected = 0.9 * before[f"ema.{name}"] + 0.1 * after[f"net.{name}"]
    assert after[f"ema.{name}"].allclose(expected, atol=1e-6)
    with pytest.raises(ValueError, match=r"other settings \(ema: 0.9 -> 0.0\)"):
        train_collision(TrainCollisionConfig(**{**config.__dict__, "ema": 0.0}))
    with pytest.raises(ValueError, match=r"ema must lie in \[0, 1\)"):
        TrainCollisionConfig(ema=1.0)


def test_a_setting_newer_than_the_checkpoint_counts_at_its_default():
    from monoavoid.weights_io import changed_settings

    saved = {"lr": 0.001, "history": [5, 10]}  # written before `ema` existed
    defaults = {"lr": 0.001, "history": (), "ema": 0.0}
    assert changed_settings(saved, {"lr": 0.001, "history": (5, 10), "ema": 0.0}, defaults=defaults) == []
    assert changed_settings(saved, {"lr": 0.001, "history": (5, 10), "ema": 0.999}, defaults=defaults) == ["ema"]
    assert changed_settings(saved, {"lr": 0.001, "history": (5, 10), "ema": 0.999}) == []  # without defaults: not compared
    assert "ema" not in saved


def test_failure_labels_also_warn_of_leaving_the_track(tmp_path):
    from monoavoid.safety.data import load_collision_data

    folder = tmp_path / "data"
    folder.mkdir()
    n = 30
    outcomes = ["collision", "out_of_bounds", "completed"]
    parts = {"features": np.zeros((3 * n, 160), np.float32), "actions": np.ones(3 * n, np.int8),
             "collided": np.zeros(3 * n, bool), "episode": np.repeat(np.arange(3), n).astype(np.int64),
             "step": np.tile(np.arange(n), 3).astype(np.int32), "outcome": np.array(outcomes)}
    parts["collided"][n - 1] = True
    np.savez(folder / "shard_00000.npz", **parts)
    collision = load_collision_data(folder)
    failure = load_collision_data(folder, labels="failure")
    per_episode = [(collision.labels[e * n:(e + 1) * n].sum(), failure.labels[e * n:(e + 1) * n].sum()) for e in range(3)]
    assert per_episode == [(10, 10), (0, 10), (0, 0)]  # the last 10 steps before the crash / the exit
    with pytest.raises(ValueError, match="labels must be one of collision, failure"):
        load_collision_data(folder, labels="oob")


def test_a_collection_shrunk_below_its_shards_is_refused(tmp_path):
    from monoavoid.system.collect_collision import _refuse_extra_shards

    synthetic_collision_shards(tmp_path, episodes=40)  # shards of 10 episodes: shard_00000..shard_00003
    shards = sorted(p.name for p in tmp_path.glob("shard_*.npz"))
    _refuse_extra_shards(tmp_path, len(shards), 40)
    with pytest.raises(ValueError, match="past --episodes 20"):
        _refuse_extra_shards(tmp_path, 2, 20)


def test_a_collection_resume_refuses_a_policy_retrained_in_place(tmp_path):
    import shutil
    from dataclasses import replace

    from monoavoid.registry import weights_path
    from monoavoid.system.collect_collision import CollectCollisionConfig, _check_manifest

    policy = tmp_path / "policy.safetensors"
    shutil.copy(weights_path("policy"), policy)
    config = CollectCollisionConfig(pilot="rl", depth="true", policy_weights=str(policy), out_dir=str(tmp_path / "d"))
    (tmp_path / "d").mkdir()
    _check_manifest(tmp_path / "d", config)
    _check_manifest(tmp_path / "d", config)  # unchanged: resumes
    (tmp_path / "moved").mkdir()  # the same network at another path (another checkout): resumes
    shutil.copy(policy, tmp_path / "moved" / "policy.safetensors")
    moved = replace(config, policy_weights=str(tmp_path / "moved" / "policy.safetensors"))
    _check_manifest(tmp_path / "d", moved)
    retrain_in_place(policy)
    with pytest.raises(ValueError, match=r"other policy weights \(policy_weights: \S*/moved/policy.safetensors then"):
        _check_manifest(tmp_path / "d", config)


def _edge_shards(folder, episodes=40):
    """Every episode drifts to p_y = 3 m; on a narrow track (3.2 m, even episodes) that leaves it, on a wide one
    (6 m) it does not. The 160-vector is the same for both: only the track's width tells them apart."""
    folder.mkdir(parents=True, exist_ok=True)
    n = 30
    parts = []
    for e in range(episodes):
        features = np.zeros((n, 160), np.float32)
        features[:, 144] = np.linspace(0, 3.0, n) / 5  # p_y / KINEMATICS_SCALE[0]
        narrow = e % 2 == 0
        parts.append({"features": features, "actions": np.ones(n, np.int8), "collided": np.zeros(n, bool),
                      "episode": np.full(n, e, np.int64), "step": np.arange(n, dtype=np.int32),
                      "track_half_width": np.full(n, 3.2 if narrow else 6.0, np.float32),
                      "outcome": np.array(["out_of_bounds" if narrow else "completed"])})
    np.savez(folder / "shard_00000.npz", **{k: np.concatenate([p[k] for p in parts]) for k in parts[0]})


def test_a_predictor_reading_the_track_edges_warns_where_the_paper_vector_cannot(tmp_path):
    """Leaving a track of unknown width: with inputs "track" the predictor separates the failing drifts from the
    harmless ones (the paper's vector holds nothing that can), reads the edges in flight as it did in training,
    and is refused data that lack the track's width."""
    from monoavoid.features import policy_features
    from monoavoid.safety.data import load_collision_data
    from monoavoid.safety.evaluation import evaluate_collision, load_net
    from monoavoid.safety.predictor import LearnedPredictor
    from monoavoid.safety.training import TrainCollisionConfig, network_inputs, train_collision
    from monoavoid.sim.actions import velocity_action

    _edge_shards(tmp_path / "data")
    data = load_collision_data(tmp_path / "data", labels="failure")
    ap = {}
    for inputs in ("paper", "track"):
        train_collision(TrainCollisionConfig(data=(str(tmp_path / "data"),), out_dir=str(tmp_path / inputs),
                                             batches=400, eval_every=200, val_fraction=0.25, labels="failure",
                                             inputs=inputs))
        net = load_net(tmp_path / inputs / "best.safetensors")
        assert net.inputs == inputs
        ap[inputs] = evaluate_collision(net, data, batches=100)[0]["natural"]["average_precision"]
    assert ap["track"] > 0.95 and ap["paper"] < 0.8, ap
    # In flight: the frame the predictor builds from an observation is the one it was trained on.
    net = load_net(tmp_path / "track" / "best.safetensors")
    kinematics = np.zeros(16, np.float32)
    kinematics[0] = 3.0
    obs = {"depth_estimate": np.zeros((9, 16), np.float32), "kinematics": kinematics,
           "track_half_width": np.array([3.2], np.float32)}
    trained_frame = network_inputs(net, data)[29]  # episode 0's last step: p_y 3 m on the 3.2 m track
    flown_frame = policy_features(obs["depth_estimate"], obs, "track")
    np.testing.assert_allclose(flown_frame[144:], trained_frame[144:], atol=1e-6)
    predictor = LearnedPredictor(tmp_path / "track" / "best.safetensors")
    assert predictor.probability(obs, velocity_action(3.0, 0.0)) > 0.5  # forward, the action of the data
    synthetic_collision_shards(tmp_path / "old")  # a collection from before the width was kept
    with pytest.raises(ValueError, match="track half width"):
        network_inputs(net, load_collision_data(tmp_path / "old"))
    with pytest.raises(ValueError, match=f"{tmp_path / 'old'} lack"):  # named before any training
        train_collision(TrainCollisionConfig(data=(str(tmp_path / "data"), str(tmp_path / "old")),
                                             out_dir=str(tmp_path / "mixed"), labels="failure", inputs="track"))


def test_a_threshold_folded_into_the_exported_network_alarms_where_the_trained_one_did_at_it(tmp_path):
    import json

    from monoavoid.registry import weights_path
    from monoavoid.safety.evaluation import load_net
    from monoavoid.safety.training import TrainCollisionConfig, export_collision_weights, predict, train_collision

    synthetic_collision_shards(tmp_path / "data")
    train_collision(TrainCollisionConfig(data=(str(tmp_path / "data"),), out_dir=str(tmp_path / "run"), batches=100,
                                         eval_every=100))
    export_collision_weights(tmp_path / "run", tmp_path / "folded.safetensors", alarm_at=0.8)
    assert "depth_weights" not in load_tensors(tmp_path / "folded.safetensors", "")[1]  # its data names no CNN
    (tmp_path / "data" / "manifest.json").write_text(json.dumps(  # as a collector on depth_mix writes it
        {"config": {"depth": "estimated", "depth_weights": str(weights_path("depth_mix"))}}))
    export_collision_weights(tmp_path / "run", tmp_path / "named.safetensors")
    assert load_tensors(tmp_path / "named.safetensors", "")[1]["depth_weights"] == "depth_mix"
    trained, folded = load_net(tmp_path / "run" / "best.safetensors"), load_net(tmp_path / "folded.safetensors")
    rng = np.random.default_rng(0)  # frames between the classes, so that probabilities spread over (0, 1)
    frames = (rng.normal(0, 0.1, (4000, 160)) + rng.uniform(0, 1.5, (4000, 1)) * np.eye(160)[0]).astype(np.float32)
    actions = np.ones(len(frames), np.int64)
    p, q = predict(trained, frames, actions), predict(folded, frames, actions)
    inside = (p > 1e-6) & (p < 1 - 1e-4)  # float32 saturates at 0 and 1
    odds = p[inside] / (1 - p[inside]) / 4  # logit lowered by logit(0.8) = log 4
    np.testing.assert_allclose(q[inside], odds / (1 + odds), rtol=1e-3, atol=1e-6)
    far = np.abs(p - 0.8) > 1e-4  # away from float ties at the threshold itself
    assert np.array_equal((q >= 0.5)[far], (p >= 0.8)[far])
    assert (p >= 0.8).any() and ((p >= 0.5) & (p < 0.8)).any()  # both sides of the fold were tried
    with pytest.raises(ValueError, match="alarm_at"):
        export_collision_weights(tmp_path / "run", tmp_path / "bad.safetensors", alarm_at=1.0)


def test_an_exploring_pilot_flies_random_paper_actions_on_a_seeded_fraction_of_steps():
    from monoavoid.sim.actions import PaperAction, nearest_paper_action
    from monoavoid.sim.pilots import StraightPilot
    from monoavoid.system.collect_collision import ExploringPilot

    def fly(seed):
        pilot = ExploringPilot(StraightPilot(), explore=0.25)
        pilot.reset(seed)
        return [nearest_paper_action(pilot.act({})) for _ in range(400)], pilot.explored

    actions, explored = fly(5)
    assert (actions, explored) == fly(5) and actions != fly(6)[0]  # seeded by the course seed
    assert 0.2 < np.mean(explored) < 0.3
    assert all(a == PaperAction.FORWARD for a, e in zip(actions, explored, strict=True) if not e)  # the pilot's own
    random = [a for a, e in zip(actions, explored, strict=True) if e]
    assert set(random) == set(PaperAction)  # every action, the pilot's included


def test_exploration_is_checked_and_kept_in_the_manifest(tmp_path):
    from monoavoid.system.collect_collision import CollectCollisionConfig

    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ValueError, match="explore"):
            CollectCollisionConfig(pilot="straight", explore=bad, out_dir=str(tmp_path))
    with pytest.raises(ValueError, match="explore is for the pilot flying alone"):
        CollectCollisionConfig(hybrid="expert-only", explore=0.1, out_dir=str(tmp_path))


@pytest.mark.slow
def test_an_exploring_collection_stores_what_was_flown_and_refuses_another_fraction(tmp_path):
    from monoavoid.safety.data import load_collision_data
    from monoavoid.system.collect_collision import CollectCollisionConfig, collect_collision

    config = CollectCollisionConfig(pilot="straight", episodes=2, seed=0, out_dir=str(tmp_path), depth="true",
                                    workers=1, episodes_per_shard=1, explore=0.3)
    collect_collision(config)
    data = load_collision_data(tmp_path)
    explored = np.concatenate([np.load(s)["explored"] for s in sorted(tmp_path.glob("shard_*.npz"))])
    assert explored.shape == data.actions.shape and 0.1 < explored.mean() < 0.5
    assert set(data.actions[~explored].tolist()) == {1} and set(data.actions[explored].tolist()) - {1}
    with pytest.raises(ValueError, match="explore"):
        collect_collision(CollectCollisionConfig(**{**config.__dict__, "explore": 0.1}))


def test_the_explore_flag_reaches_the_collection(monkeypatch, tmp_path):
    from monoavoid import cli
    from monoavoid.system import collect_collision as module

    seen = {}
    monkeypatch.setattr(module, "collect_collision", lambda config, progress=None: seen.setdefault("c", config) and {
        "episodes": 0, "frames": 0, "collisions": 0, "positive_frames": 0})
    cli.main(["collect-collision", "--pilot", "straight", "--explore", "0.2", "--episodes", "1", "--out",
              str(tmp_path)])
    assert seen["c"].explore == 0.2
