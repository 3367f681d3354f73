"""select-policy: candidates by in-training evaluation with their averaged twins, the written rule, the export."""

import json

import pytest
import torch

from monoavoid.policy.network import RainbowNet
from monoavoid.system.select_policy import SelectPolicyConfig, candidates, rank_key, select_policy
from monoavoid.weights_io import save_tensors


def _fake_run(tmp_path, completions):
    run = tmp_path / "seed0"
    config = {"depth": "estimated", "inputs": "paper", "depth_weights": None, "rainbow": {}}
    for i, completion in enumerate(completions):
        torch.manual_seed(i)
        steps = (i + 1) * 1000
        evaluation = {"completion_rate": completion, "episode_length_mean": 340.0 + i}
        save_tensors(run / "snapshots" / f"steps_{steps:07d}.safetensors", RainbowNet().state_dict(),
                     {"config": config, "evaluation": evaluation, "penalty": 20.0})
        save_tensors(run / "snapshots" / f"ema_steps_{steps:07d}.safetensors", RainbowNet().state_dict(),
                     {"config": config, "penalty": 20.0, "ema_decay": 0.9995})
    save_tensors(run / "checkpoint.safetensors", {"x": torch.zeros(1)},
                 {"state": {"evaluations": [], "env_steps": 3000, "wall_s": 1.0}})
    return run


def test_candidates_are_the_best_in_training_snapshots_each_with_its_average(tmp_path):
    run = _fake_run(tmp_path, [0.2, 0.9, 0.5])
    assert [p.name for p in candidates(run, 2)] == [
        "steps_0002000.safetensors", "ema_steps_0002000.safetensors",
        "steps_0003000.safetensors", "ema_steps_0003000.safetensors"]
    with pytest.raises(FileNotFoundError, match="no snapshots"):
        candidates(tmp_path / "nothing", 1)


def test_the_rule_ranks_completion_then_collision_then_length():
    def row(completion, collision, length):
        return {"completion_mean": completion, "collision_mean": collision, "length_mean": length}

    rows = [row(0.9, 0.05, 350.0), row(0.9, 0.02, 360.0), row(0.95, 0.04, 370.0), row(0.9, 0.02, 345.0),
            row(0.9, 0.02, None)]
    ranked = sorted(rows, key=rank_key, reverse=True)
    assert [(r["completion_mean"], r["collision_mean"], r["length_mean"]) for r in ranked] == [
        (0.95, 0.04, 370.0), (0.9, 0.02, 345.0), (0.9, 0.02, 360.0), (0.9, 0.02, None), (0.9, 0.05, 350.0)]


@pytest.mark.slow
def test_select_policy_flies_every_candidate_and_exports_the_choice(tmp_path):
    from monoavoid.cli import main
    from monoavoid.policy.pilot import RLPilot

    run = _fake_run(tmp_path, [0.2, 0.9])
    out = tmp_path / "select"
    result = select_policy(SelectPolicyConfig(runs=(str(run),), courses=("paper",), episodes=2, top=1,
                                              out_dir=str(out), workers=1))
    assert {row["label"] for row in result["candidates"]} == {"seed0/steps_0002000", "seed0/ema_steps_0002000"}
    assert result["chosen"] == result["candidates"][0]["weights"]
    assert (out / "selection.md").read_text().startswith("| candidate |")
    assert json.loads((out / "selection.json").read_text())["flown"] == \
        "2 validation courses of each of paper (course seeds 5,500,000+), 2 a candidate"
    dest = tmp_path / "policy.safetensors"
    assert main(["export-policy", "--snapshot", result["chosen"], "--selection", str(out / "selection.json"),
                 "--dest", str(dest)]) == 0
    sidecar = json.loads(dest.with_suffix(".json").read_text())
    assert sidecar["selected_at_env_steps"] == 2000 and sidecar["selection"]["chosen"] == result["chosen"]
    RLPilot(dest)


def test_learning_curve_reads_a_run_folder_and_draws_the_validation(tmp_path):
    from monoavoid.cli import main

    run = _fake_run(tmp_path, [0.5])
    evaluations = [{"env_steps": s, "completion_rate": c, "collision_rate": 0.1, "penalty": p}
                   for s, c, p in [(1000, 0.5, 20.0), (2000, 0.7, 30.0)]]
    save_tensors(run / "checkpoint.safetensors", {"x": torch.zeros(1)},
                 {"state": {"evaluations": evaluations, "env_steps": 2000, "wall_s": 1.0}})
    selection = tmp_path / "selection.json"
    selection.write_text(json.dumps({"candidates": [
        {"weights": str(run / "snapshots" / "ema_steps_0001000.safetensors"), "completion_mean": 0.6}]}))
    out = tmp_path / "curve.png"
    assert main(["learning-curve", f"seed 0={run}", "--selection", str(selection), "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000
    save_tensors(run / "checkpoint.safetensors", {"x": torch.zeros(1)},  # a run that names its curriculum
                 {"config": {"penalty_schedule": "20:1500,30:1500"},
                  "state": {"evaluations": evaluations, "env_steps": 2000, "wall_s": 1.0}})
    assert main(["learning-curve", f"seed 0={run}", "--selection", str(selection), "--out", str(out)]) == 0


def test_stages_begin_where_the_schedule_says_not_at_the_last_evaluation_before():
    from monoavoid.policy.learning_curve import stage_starts

    assert stage_starts("20:200000,30:200000,40:200000") == [(200000, 30.0), (400000, 40.0)]
    assert stage_starts("20:80000") == []


def test_the_ship_rule_needs_the_test_protocol_and_beats_the_shipped_policy():
    from monoavoid.system.select_policy import SHIPPED_TEST_COLLISION, SHIPPED_TEST_COMPLETION, ship_verdict

    def summary(completion, collision, **changes):
        base = {"system": "rl", "course": "paper", "episodes": 1000, "seed": 10000,
                "system_config": {"depth": "estimated"}, "completion_rate": completion, "collision_rate": collision}
        return base | changes

    better = SHIPPED_TEST_COMPLETION + 0.005
    assert ship_verdict(summary(better, 0.0))[0]
    assert not ship_verdict(summary(SHIPPED_TEST_COMPLETION, 0.0))[0]           # not above: a tie does not ship
    assert ship_verdict(summary(better, SHIPPED_TEST_COLLISION))[0]             # at most the shipped collision
    assert not ship_verdict(summary(better, SHIPPED_TEST_COLLISION + 0.001))[0]
    assert not ship_verdict(summary(0.90, 0.05))[0]  # what beat the paper-course policy no longer beats the default
    for changes in ({"episodes": 999}, {"seed": 5_500_000}, {"course": "mix"},
                    {"system_config": {"depth": "true"}}, {"system": "hybrid-expert"}):
        ships, why = ship_verdict(summary(0.99, 0.0, **changes))
        assert not ships and "not the test protocol" in why
