import csv
import json

import imageio.v3 as iio
import pytest

from monoavoid.cli import main


@pytest.mark.slow
def test_demo_writes_video_plot_and_summary(tmp_path, capsys):
    args = ["demo", "--seed", "0", "--out", str(tmp_path), "--format", "mp4"]  # default: the hybrid system
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "outcome:" in printed and "hybrid-expert" in printed
    summary = json.loads((tmp_path / "demo_hybrid-expert_estimated_seed0.json").read_text())
    assert summary["outcome"] in ("collision", "completed", "timeout", "out_of_bounds")
    assert summary["frames"] == summary["steps"] and summary["system"] == "hybrid-expert"
    first = iio.imread(tmp_path / "demo_hybrid-expert_estimated_seed0.mp4", index=0)
    assert first.shape == (288, 1536, 3) and first.std() > 20
    assert (tmp_path / "demo_hybrid-expert_estimated_seed0_topdown.png").stat().st_size > 10_000


@pytest.mark.slow
def test_demo_of_expert_only_shows_the_contingency_taking_over(tmp_path):
    args = ["demo", "--system", "expert-only", "--depth", "true", "--seed", "0", "--out", str(tmp_path), "--format", "gif"]
    assert main(args) == 0
    summary = json.loads((tmp_path / "demo_expert-only_true_seed0.json").read_text())
    assert summary["activations"] >= 1  # straight flight meets a car: the predictor hands over at least once


@pytest.mark.slow
def test_benchmark_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    assert main(["benchmark", "--json", str(out), "--steps", "5", "--resets", "12", "--plans", "3", "--predictor-steps", "3",
                 "--all-cores"]) == 0
    figures = json.loads(out.read_text())["env"]
    assert figures["env_steps_per_s"] > 0 and figures["reset_ms_median"] > 0
    assert figures["rss_growth_mb"] is not None
    planner = json.loads(out.read_text())["planner"]
    assert planner["astar_plans"] == 3 and planner["astar_plan_ms_median"] > 0
    predictor = json.loads(out.read_text())["collision_predictor"]
    assert set(predictor) == {"collision_mix_ms_per_step", "collision_rl_ms_per_step", "collision_rl_4frame_ms_per_step",
                              "collision_rl_ensemble_ms_per_step", "collision_rl_ema_ms_per_step"}
    assert all(ms > 0 for ms in predictor.values())
    assert main(["benchmark", "--predictor-steps", "0"]) == 2  # a clear message, not a ZeroDivisionError




@pytest.mark.slow
def test_evaluate_writes_contract_fields_and_resumes(tmp_path, capsys):
    out = tmp_path / "straight.json"
    args = ["evaluate", "--system", "straight", "--episodes", "2", "--seed", "5", "--workers", "1", "--json", str(out)]
    assert main(args) == 0
    summary = json.loads(out.read_text())
    for field in ("episodes", "completion_rate", "collision_rate", "contingency_collision_rate", "out_of_bounds_rate",
                  "timeout_rate", "episode_length_mean", "episode_length_se", "contingency_activation_rate",
                  "activations_per_episode", "handback_alarms_per_episode", "releases_per_episode"):
        assert field in summary
    assert summary["handback_alarms_per_episode"] == 0.0  # the straight pilot never hands over
    assert 0.0 < summary["depth_mae_m"] < 5.0  # the depth CNN's error on the frames flown (estimated depth)
    assert summary["episodes"] == 2
    rows = (tmp_path / "straight.csv").read_text().splitlines()
    assert len(rows) == 3
    # A kill mid-write leaves a half line; the rerun keeps the whole rows, drops the half one, flies the rest.
    (tmp_path / "straight.csv").write_text("\n".join(rows[:2]) + "\n6,coll")
    args[4] = "3"
    assert main(args) == 0
    rows_after = (tmp_path / "straight.csv").read_text().splitlines()
    assert rows_after[1] == rows[1] and len(rows_after) == 4
    assert json.loads(out.read_text())["episodes"] == 3
    assert "| straight | 3 |" in capsys.readouterr().out
    args[4] = "1"  # a shorter rerun into the same CSV summarises its seed and keeps every row flown
    assert main(args) == 0
    assert json.loads(out.read_text())["episodes"] == 1
    assert (tmp_path / "straight.csv").read_text().splitlines() == rows_after[:1] + sorted(rows_after[1:])


def test_evaluate_records_the_depth_cnns_precision_and_says_when_a_resume_mixes_two(tmp_path, monkeypatch, caplog):
    """bf16 and fp32 (of each instruction set) fly the same system but not the same flights: the summary and the
    settings say which flew the rows, and a resume on a CPU of another kind is told, not refused."""
    import monoavoid.perception.estimator as estimator

    out = tmp_path / "straight.json"
    args = ["evaluate", "--system", "straight", "--episodes", "1", "--seed", "5", "--workers", "1", "--json", str(out)]
    assert main(args) == 0
    here = estimator.depth_precision()
    assert json.loads(out.read_text())["depth_precision"] == here
    settings = tmp_path / "straight.csv.settings.json"
    assert json.loads(settings.read_text())["depth_precisions"] == [here]
    monkeypatch.setattr(estimator, "depth_precision", lambda: "fp32-ELSEWHERE")
    args[4] = "2"
    with caplog.at_level("WARNING"):
        assert main(args) == 0
    assert f"depth CNN ran in {here} with fp32-ELSEWHERE" in caplog.text
    assert json.loads(settings.read_text())["depth_precisions"] == [here, "fp32-ELSEWHERE"]
    assert json.loads(out.read_text())["depth_precision"] == "fp32-ELSEWHERE"  # the precision of this run
    assert json.loads(out.read_text())["depth_precisions"] == [here, "fp32-ELSEWHERE"]  # and of its rows


def test_evaluate_rejects_unknown_system(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", "--system", "teleport", "--episodes", "1"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'teleport'" in err and "hybrid-expert" in err  # names the choices


def test_evaluate_rejects_an_unknown_expert_change(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", "--system", "hybrid-expert", "--expert", "remembering+wobble", "--episodes", "1"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "'wobble'" in err and "replan" in err  # names what is wrong and what is allowed


@pytest.mark.slow
def test_workers_of_a_killed_evaluation_stop(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    csv_path = tmp_path / "straight.csv"
    parent = subprocess.Popen([sys.executable, "-m", "monoavoid.cli", "evaluate", "--system", "straight", "--depth", "true",
                               "--episodes", "500", "--workers", "2", "--csv", str(csv_path)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not (csv_path.exists() and len(csv_path.read_text().splitlines()) > 3):
            assert time.monotonic() < deadline and parent.poll() is None, "the evaluation never got going"
            time.sleep(0.5)
        children = [int(p) for p in subprocess.run(["pgrep", "-P", str(parent.pid)], capture_output=True, text=True).stdout.split()]
        assert children, "no worker processes found"
    finally:
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
    deadline = time.monotonic() + 30
    while any(os.path.exists(f"/proc/{pid}") for pid in children) and time.monotonic() < deadline:
        time.sleep(0.5)
    alive = [pid for pid in children if os.path.exists(f"/proc/{pid}")]
    for pid in alive:
        os.kill(pid, signal.SIGKILL)
    assert not alive, f"workers {alive} kept flying the queued courses after their evaluation was killed"


@pytest.mark.slow
def test_evaluate_reruns_an_episode_whose_worker_died(tmp_path, monkeypatch, capsys):
    marker = tmp_path / "crashed"
    monkeypatch.setenv("MONOAVOID_CRASH_ONCE", f"6:{marker}")  # the worker dies as it starts course 6
    out = tmp_path / "straight.json"
    args = ["evaluate", "--system", "straight", "--depth", "true", "--episodes", "3", "--seed", "5", "--workers", "1",
            "--json", str(out)]
    assert main(args) == 0
    assert marker.exists()
    summary = json.loads(out.read_text())
    assert summary["episodes"] == 3 and summary["error_rate"] == 0.0
    seeds = sorted(int(line.split(",")[0]) for line in (tmp_path / "straight.csv").read_text().splitlines()[1:])
    assert seeds == [5, 6, 7]


@pytest.mark.slow
def test_an_episode_that_fails_twice_is_counted_as_an_error_not_a_crash(tmp_path, monkeypatch):
    monkeypatch.setenv("MONOAVOID_FAIL_SEED", "6")  # every attempt at course 6 raises in the worker
    out = tmp_path / "straight.json"
    args = ["evaluate", "--system", "straight", "--depth", "true", "--episodes", "2", "--seed", "5", "--workers", "1",
            "--json", str(out)]
    assert main(args) == 0
    summary = json.loads(out.read_text())
    assert summary["episodes"] == 2 and summary["error_rate"] == 0.5
    with open(tmp_path / "straight.csv", newline="") as handle:
        rows = {int(r["seed"]): r for r in csv.DictReader(handle)}
    assert rows[6]["outcome"] == "error" and "MONOAVOID_FAIL_SEED" in rows[6]["error"]  # the traceback is kept
    assert rows[5]["outcome"] != "error"


def test_the_summary_counts_an_error_row_and_averages_over_the_flown_ones():
    from monoavoid.system.evaluation import FIELDS, EvaluateConfig, _summarise
    from monoavoid.system.systems import SystemConfig

    flown = {k: "0" for k in FIELDS} | {"seed": "0", "outcome": "completed", "steps": "200", "activations": "2"}
    error = {k: "" for k in FIELDS} | {"seed": "1", "outcome": "error", "error": "boom"}
    summary = _summarise([flown, error], EvaluateConfig(system=SystemConfig("straight", depth="true"), episodes=2), 1.0)
    assert summary["error_rate"] == 0.5 and summary["completion_rate"] == 0.5
    assert summary["activations_per_episode"] == 2.0 and summary["episode_length_mean"] == 200.0
    crashes = [{k: "0" for k in FIELDS} | {"seed": str(s), "outcome": "collision", "last_controller": who}
               for s, who in enumerate(["contingency", "nominal", "contingency", ""], start=2)]
    by_who = _summarise([flown, *crashes], EvaluateConfig(system=SystemConfig("straight", depth="true"), episodes=5),
                        1.0)["collisions_by_controller"]
    assert by_who == {"contingency": 2, "nominal": 1, "unknown": 1}  # the last row predates the column
    only_errors = _summarise([error], EvaluateConfig(system=SystemConfig("straight", depth="true"), episodes=1), 1.0)
    assert only_errors["error_rate"] == 1.0 and only_errors["activations_per_episode"] is None


def test_an_evaluation_csv_from_before_the_hand_back_columns_still_resumes(tmp_path):
    import csv

    from monoavoid.system.evaluation import FIELDS, REQUIRED_FIELDS, _mean_of_known, read_rows

    assert set(FIELDS) - set(REQUIRED_FIELDS) == {"handback_alarms", "releases", "depth_mae_m", "reused_from",
                                                  "shield_steps", "last_controller"}
    path = tmp_path / "old.csv"
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, REQUIRED_FIELDS)  # the header an older release wrote
        writer.writeheader()
        writer.writerow({**dict.fromkeys(REQUIRED_FIELDS, "0"), "seed": "7", "outcome": "completed", "error": ""})
    rows = read_rows(path, {7, 8})
    assert list(rows) == [7]  # kept, not flown again
    new = tmp_path / "new.csv"  # today's header; the last line cut by a kill inside the later columns
    full = {**dict.fromkeys(FIELDS, "0"), "outcome": "completed", "error": "", "handback_alarms": "12"}
    with open(new, "w", newline="") as handle:
        writer = csv.DictWriter(handle, FIELDS)
        writer.writeheader()
        writer.writerow({**full, "seed": "7"})
        writer.writerow({**full, "seed": "8"})
    new.write_text(new.read_text().rstrip("\r\n")[:-3])  # "...,12,0" -> "...,1"
    assert list(read_rows(new, {7, 8})) == [7]
    assert _mean_of_known(list(rows.values()), "handback_alarms") is None  # unknown, not zero
    assert _mean_of_known([{"handback_alarms": "2"}, {"handback_alarms": ""}, {"handback_alarms": "0"}],
                          "handback_alarms") == 1.0


def test_a_resume_refuses_rows_flown_by_a_weights_file_since_retrained_in_place(tmp_path):
    import shutil

    from monoavoid.registry import weights_path
    from monoavoid.system.evaluation import EvaluateConfig, _check_settings
    from monoavoid.system.systems import SystemConfig
    from tests.synthetic import retrain_in_place

    policy = tmp_path / "policy.safetensors"
    shutil.copy(weights_path("policy"), policy)
    config = EvaluateConfig(system=SystemConfig(system="rl", policy_weights=str(policy)), episodes=2)
    csv_path = tmp_path / "rl.csv"
    _check_settings(csv_path, config, resuming=False)
    _check_settings(csv_path, config, resuming=True)  # the same file: resumes
    settings = json.loads((tmp_path / "rl.csv.settings.json").read_text())
    assert set(settings["weights_sha256"]) == {"depth", "policy"}
    retrain_in_place(policy)
    with pytest.raises(ValueError, match="other policy weights"):
        _check_settings(csv_path, config, resuming=True)
    del settings["weights_sha256"]  # settings written before digests were kept: nothing to compare, resumes
    (tmp_path / "rl.csv.settings.json").write_text(json.dumps(settings))
    _check_settings(csv_path, config, resuming=True)


def test_a_resume_compares_weights_by_content_so_rows_written_in_another_checkout_resume(tmp_path):
    import shutil

    from monoavoid.registry import weights_path
    from monoavoid.system.evaluation import EvaluateConfig, _check_settings
    from monoavoid.system.systems import SystemConfig

    here, elsewhere, other = (tmp_path / name for name in ("here", "elsewhere", "other"))
    for folder, source in ((here, "policy"), (elsewhere, "policy"), (other, "policy_l20")):
        folder.mkdir()
        shutil.copy(weights_path(source), folder / "policy.safetensors")
    csv_path = tmp_path / "rl.csv"

    def flown_with(folder):
        return EvaluateConfig(system=SystemConfig(system="rl", policy_weights=str(folder / "policy.safetensors")),
                              episodes=2)

    _check_settings(csv_path, flown_with(here), resuming=False)
    _check_settings(csv_path, flown_with(elsewhere), resuming=True)  # the same network at another path
    with pytest.raises(ValueError, match=r"other policy weights \(policy_weights: \S*/elsewhere/policy.safetensors then"):
        _check_settings(csv_path, flown_with(other), resuming=True)
    settings = csv_path.with_name(csv_path.name + ".settings.json")
    saved = json.loads(settings.read_text())
    del saved["weights_sha256"]  # a record from before digests: its paths are all there is to compare
    settings.write_text(json.dumps(saved))
    _check_settings(csv_path, flown_with(elsewhere), resuming=True)  # the path it names
    settings.write_text(json.dumps(saved))
    with pytest.raises(ValueError, match=r"system\.policy_weights"):
        _check_settings(csv_path, flown_with(here), resuming=True)


def test_train_collision_refuses_a_threshold_fold_without_an_export_before_training(tmp_path, capsys):
    assert main(["train-collision", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "run"),
                 "--alarm-at", "0.9"]) == 2
    assert "--export PATH" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()  # refused before anything was read or trained


def test_eval_collision_collects_its_fresh_episodes_through_the_depth_cnn_asked_for(tmp_path, monkeypatch):
    import monoavoid.system.collect_collision as collector

    seen = []

    class Stop(Exception):
        pass

    def capture(config, *args, **kwargs):
        seen.append(config)
        raise Stop  # before anything is flown

    monkeypatch.setattr(collector, "collect_collision", capture)
    with pytest.raises(Stop):
        main(["eval-collision", "--pilot", "straight", "--depth-weights", "depth_mix", "--episodes", "2",
              "--data", str(tmp_path / "fresh")])
    assert seen[0].depth_weights == "depth_mix" and seen[0].pilot == "straight"


def test_eval_collision_refuses_a_depth_cnn_for_folders_already_collected(tmp_path, capsys):
    from tests.synthetic import synthetic_collision_shards

    synthetic_collision_shards(tmp_path / "done")
    assert main(["eval-collision", "--pilot", "straight", "--depth-weights", "depth_mix",
                 "--data", str(tmp_path / "done")]) == 2
    assert "--depth-weights" in capsys.readouterr().err
