import json

import pytest

from monoavoid.cli import main
from monoavoid.policy.training import TrainPolicyConfig, parse_schedule, train_policy


def test_schedule_parses_and_malformed_ones_are_clear():
    assert parse_schedule("20:300000,30:100000,40:100000") == [(20.0, 300000), (30.0, 100000), (40.0, 100000)]
    with pytest.raises(ValueError, match="malformed --penalty-schedule entry '20-300'"):
        parse_schedule("20-300")
    with pytest.raises(ValueError, match="steps >= 1"):
        parse_schedule("20:0")
    assert main(["train-policy", "--penalty-schedule", "x:y"]) == 2


@pytest.mark.slow
def test_curriculum_runs_both_stages_and_resumes(tmp_path):
    out = tmp_path / "policy"
    config = TrainPolicyConfig(penalty_schedule="20:120,30:60", out_dir=str(out), envs=1, learning_starts=40,
                               eval_every=100, eval_episodes=1, checkpoint_every=50)
    summary = train_policy(config)
    assert summary["env_steps"] == 180 and summary["updates"] > 0
    assert [e["penalty"] for e in summary["evaluations"]] == [20.0]
    state = json.loads((out / "checkpoint.json").read_text())["state"]
    assert state["stage"] == 2
    longer = TrainPolicyConfig(**{**config.__dict__, "penalty_schedule": "20:120,30:60,40:20"})
    resumed = train_policy(longer)
    assert resumed["env_steps"] == 200  # carried on from the checkpoint with the new third stage


@pytest.mark.slow
def test_steps_budget_stops_mid_stage_and_resumes_there(tmp_path):
    out = tmp_path / "policy"
    config = TrainPolicyConfig(penalty_schedule="20:60,30:40", out_dir=str(out), envs=1, learning_starts=20,
                               eval_every=1000, eval_episodes=1, checkpoint_every=1000, max_steps=40)
    first = train_policy(config)
    assert first["env_steps"] == 40 and first["stage"] == 0
    from monoavoid.policy.agent import RainbowConfig

    lower = RainbowConfig(learning_rate=1e-4)  # a resumed run trains at the rate it is given, not the saved one
    rest = train_policy(TrainPolicyConfig(**{**config.__dict__, "max_steps": None, "rainbow": lower}))
    assert rest["env_steps"] == 100 and rest["stage"] == 2
    saved = json.loads((out / "checkpoint.json").read_text())["optimizer"]["param_groups"]
    assert [group["lr"] for group in saved] == [1e-4]


def test_a_resume_on_another_course_or_depth_is_refused(tmp_path):
    import torch

    from monoavoid.policy.training import _refuse_another_recipe
    from monoavoid.sim.courses import load_course
    from monoavoid.weights_io import save_tensors

    course = tmp_path / "street.toml"
    course.write_text("[course]\ncar_x_m = [20, 40]\n")
    out = tmp_path / "run"
    began = TrainPolicyConfig(course=str(course), depth="estimated", depth_weights="depth_mix", inputs="track",
                              out_dir=str(out))
    checkpoint = out / "checkpoint.safetensors"
    save_tensors(checkpoint, {"x": torch.zeros(1)}, {"config": began.__dict__ | {"rainbow": {}},
                                                     "course_config": load_course(course).to_dict()})
    _refuse_another_recipe(began, checkpoint)  # the same recipe resumes
    for changed, message in [({"course": "paper"}, "another course"), ({"depth": "true"}, "another depth"),
                             ({"depth_weights": "depth"}, "another depth_weights"),
                             ({"inputs": "paper"}, "another inputs")]:
        with pytest.raises(ValueError, match=f"began with --course {course}.*; resuming it with {message}"):
            _refuse_another_recipe(TrainPolicyConfig(**{**began.__dict__, **changed}), checkpoint)
    course.write_text("[course]\ncar_x_m = [20, 60]\n")  # the same file name, edited
    with pytest.raises(ValueError, match="its file's values have changed"):
        _refuse_another_recipe(began, checkpoint)


def test_a_resume_with_another_n_step_or_replay_capacity_is_refused(tmp_path):
    from dataclasses import asdict, replace

    import torch

    from monoavoid.policy.training import _refuse_another_recipe
    from monoavoid.weights_io import save_tensors

    began = TrainPolicyConfig(out_dir=str(tmp_path))
    checkpoint = tmp_path / "checkpoint.safetensors"
    save_tensors(checkpoint, {"x": torch.zeros(1)}, {"config": asdict(began)})
    _refuse_another_recipe(began, checkpoint)  # n 3 resumes as n 3
    five = TrainPolicyConfig(out_dir=str(tmp_path), rainbow=replace(began.rainbow, n_step=5))
    with pytest.raises(ValueError, match="--n-step 3; resuming it with another n_step"):
        _refuse_another_recipe(five, checkpoint)
    bigger = TrainPolicyConfig(out_dir=str(tmp_path), replay_capacity=300_000)
    with pytest.raises(ValueError, match=r"--replay-capacity 200000.*; resuming it with another replay_capacity"):
        _refuse_another_recipe(bigger, checkpoint)
    remembering = TrainPolicyConfig(out_dir=str(tmp_path), history=(3,))
    with pytest.raises(ValueError, match=r"--history none.*; resuming it with another history"):
        _refuse_another_recipe(remembering, checkpoint)
    save_tensors(checkpoint, {"x": torch.zeros(1)}, {"config": asdict(remembering) | {"history": [3]}})  # as JSON
    _refuse_another_recipe(remembering, checkpoint)
    save_tensors(checkpoint, {"x": torch.zeros(1)}, {"config": asdict(began)})
    older = asdict(began)
    del older["history"]  # before --history: one frame
    del older["rainbow"]["n_step"]  # a checkpoint that never said: every run before the flag had n = 3
    save_tensors(checkpoint, {"x": torch.zeros(1)}, {"config": older})
    _refuse_another_recipe(began, checkpoint)
    with pytest.raises(ValueError, match="--n-step 3; resuming it with another n_step"):
        _refuse_another_recipe(five, checkpoint)
    with pytest.raises(ValueError, match="resuming it with another history"):  # it read one frame
        _refuse_another_recipe(remembering, checkpoint)


def test_train_policy_flags_reach_the_config(monkeypatch):
    from monoavoid.cli import build_parser
    from monoavoid.policy import training
    from monoavoid.policy.agent import RainbowConfig

    received = []
    monkeypatch.setattr(training, "train_policy", lambda config, progress=None: received.append(config) or {
        "env_steps": 0, "updates": 0, "episodes": 0, "wall_s": 0.0, "first_80_steps": None})
    defaults = build_parser().parse_args(["train-policy"])
    assert (defaults.n_step, defaults.replay_capacity) == (RainbowConfig.n_step, TrainPolicyConfig.replay_capacity)
    assert defaults.history == TrainPolicyConfig.history
    args = build_parser().parse_args(["train-policy", "--n-step", "5", "--replay-capacity", "50000", "--history", "3"])
    assert args.func(args) == 0
    assert (received[0].rainbow.n_step, received[0].replay_capacity, received[0].history) == (5, 50000, (3,))
    for flags, message in [(["--n-step", "0"], "--n-step must be >= 1"),
                           (["--replay-capacity", "1999"], "--replay-capacity must be >= 2000"),
                           (["--history", "0"], "history offsets are whole numbers of steps >= 1")]:
        with pytest.raises(ValueError, match=message):
            bad = build_parser().parse_args(["train-policy", *flags])
            bad.func(bad)
    assert len(received) == 1


def test_a_stage_keeps_the_most_completing_then_the_shortest_evaluation():
    from monoavoid.policy.training import NO_SCORE, selection_score

    def ev(completion, length):
        return {"completion_rate": completion, "episode_length_mean": length}

    ranked = sorted([ev(0.9, 350.0), ev(0.95, 360.0), ev(0.9, 341.0), ev(0.0, None)], key=selection_score, reverse=True)
    assert [(e["completion_rate"], e["episode_length_mean"]) for e in ranked] == [(0.95, 360.0), (0.9, 341.0), (0.9, 350.0), (0.0, None)]
    assert selection_score(ev(0.0, None)) > NO_SCORE  # any evaluation beats none


@pytest.mark.slow
def test_training_can_start_from_given_weights(tmp_path):
    import torch

    from monoavoid.policy.network import RainbowNet
    from monoavoid.weights_io import load_tensors, save_tensors

    torch.manual_seed(5)
    start = RainbowNet()
    save_tensors(tmp_path / "start.safetensors", start.state_dict())
    config = TrainPolicyConfig(penalty_schedule="40:30", out_dir=str(tmp_path / "ft"), envs=1, learning_starts=1000,
                               eval_every=30, eval_episodes=1, init_weights=str(tmp_path / "start.safetensors"))
    train_policy(config)  # no update happens before learning_starts: the stage's best is the starting network
    best, _ = load_tensors(tmp_path / "ft" / "best_stage0.safetensors", "test")
    assert all(torch.equal(best[k], v) for k, v in start.state_dict().items() if "eps" not in k)


@pytest.mark.slow
def test_estimated_depth_track_inputs_train_resume_with_the_average_and_fly(tmp_path):
    """The family recipe end to end: the depth CNN in the workers, track-edge inputs on the mix course, the
    averaged copy checkpointed (a resume restores it, not a fresh copy) and snapshotted; the snapshot flies."""
    import torch

    from monoavoid.policy.pilot import RLPilot
    from monoavoid.sim.env import StreetCourseEnv
    from monoavoid.weights_io import load_tensors

    out = tmp_path / "mix"
    config = TrainPolicyConfig(depth="estimated", inputs="track", course="mix", penalty_schedule="20:60",
                               out_dir=str(out), envs=2, learning_starts=20, eval_every=40, eval_episodes=1,
                               checkpoint_every=1000, max_steps=40)
    train_policy(config)
    tensors, _ = load_tensors(out / "checkpoint.safetensors", "test")
    ema = {k[4:]: v for k, v in tensors.items() if k.startswith("ema.")}
    online = {k[7:]: v for k, v in tensors.items() if k.startswith("online.")}
    assert ema and online["trunk.0.weight"].shape == (128, 162)
    assert not torch.equal(ema["trunk.0.weight"], online["trunk.0.weight"])  # averaged, not a copy
    assert (out / "snapshots" / "ema_steps_0000040.safetensors").exists()
    train_policy(TrainPolicyConfig(**{**config.__dict__, "max_steps": 42}))  # one more step: one update
    after, _ = load_tensors(out / "checkpoint.safetensors", "test")
    # Restored, then averaged once (moves by 0.0005 of the gap); a fresh copy of the online net would sit there.
    drift = (after["ema.trunk.0.weight"] - ema["trunk.0.weight"]).abs().max()
    assert drift < 1e-3 < (ema["trunk.0.weight"] - online["trunk.0.weight"]).abs().max()
    rest = train_policy(TrainPolicyConfig(**{**config.__dict__, "max_steps": None}))
    assert rest["env_steps"] == 60
    pilot = RLPilot(out / "snapshots" / "steps_0000040.safetensors", depth_key="depth")
    assert pilot.inputs == "track"
    env = StreetCourseEnv(course="mix")
    obs, _ = env.reset(seed=3)
    assert env.action_space.contains(pilot.act(obs))
    env.close()
