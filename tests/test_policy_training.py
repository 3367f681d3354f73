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


def test_steps_budget_stops_mid_stage_and_resumes_there(tmp_path):
    out = tmp_path / "policy"
    config = TrainPolicyConfig(penalty_schedule="20:60,30:40", out_dir=str(out), envs=1, learning_starts=20,
                               eval_every=1000, eval_episodes=1, checkpoint_every=1000, max_steps=40)
    first = train_policy(config)
    assert first["env_steps"] == 40 and first["stage"] == 0
    rest = train_policy(TrainPolicyConfig(**{**config.__dict__, "max_steps": None}))
    assert rest["env_steps"] == 100 and rest["stage"] == 2
