"""`monoavoid sweep`: seeds x a grid of train-collision, one trial per worker, each resuming from its --out."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from monoavoid.cli import main
from monoavoid.system.sweep import SweepConfig, trials
from tests.synthetic import synthetic_collision_shards


def test_trials_cover_every_seed_and_grid_combination_with_their_own_folder():
    config = SweepConfig(command="train-collision", seeds=(0, 1), grid=("lr=1e-3,3e-4", "batch-size=32,64"),
                         args=("--data", "d"), out_dir="runs/s")
    plan = trials(config)
    assert len(plan) == 8 and len({name for name, _ in plan}) == 8
    name, args = plan[-1]
    assert name == "seed1_lr3e-4_batch-size64"
    assert args == ["train-collision", "--data", "d", "--lr", "3e-4", "--batch-size", "64", "--seed", "1", "--out",
                    str(Path("runs/s").resolve() / "seed1_lr3e-4_batch-size64")]


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"command": "train-depth"}, "command must be one of train-policy, train-collision"),
    ({"grid": ("seed=1,2",)}, "not seed or out"),
    ({"grid": ("--lr=1",)}, "must read FLAG=V1,V2"),
    ({"args": ("--out", "x")}, "--out is set by the sweep"),
])
def test_bad_sweeps_are_refused_naming_what_is_wrong(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SweepConfig(**{"command": "train-collision", **kwargs})


def test_the_swept_commands_args_pass_on_after_a_global_flag_too(tmp_path, capsys):
    # `-v sweep ... -- ARGS`: ARGS reach the sweep (here, a refused --out), not argparse's "unrecognized arguments"
    assert main(["-v", "sweep", "train-collision", "--seeds", "0", "--out", str(tmp_path), "--", "--out", "x"]) == 2
    assert "--out is set by the sweep" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["local", "ray"])
def test_a_sweep_trains_every_trial_and_a_rerun_resumes_them(tmp_path, backend):
    if backend == "ray":
        pytest.importorskip("ray")
    synthetic_collision_shards(tmp_path / "data")
    argv = ["sweep", "train-collision", "--seeds", "0", "1", "--grid", "lr=1e-3,3e-3", "--out", str(tmp_path / "s"),
            "--workers", "2", "--backend", backend, "--", "--data", str(tmp_path / "data"), "--batches", "60",
            "--eval-every", "30"]
    assert main(argv) == 0
    report = json.loads((tmp_path / "s" / "sweep.json").read_text())
    assert list(report["trials"]) == ["seed0_lr1e-3", "seed0_lr3e-3", "seed1_lr1e-3", "seed1_lr3e-3"]
    assert all(t["returncode"] == 0 and t["summary"]["batches"] == 60 for t in report["trials"].values())
    first = {name: t["summary"]["history"] for name, t in report["trials"].items()}
    assert main([*argv[:argv.index("--batches") + 1], "90", "--eval-every", "30"]) == 0  # resume: 60 -> 90 batches
    resumed = json.loads((tmp_path / "s" / "sweep.json").read_text())["trials"]
    for name, trial in resumed.items():
        assert trial["summary"]["batches"] == 90 and trial["summary"]["history"][:2] == first[name]
        log = (tmp_path / "s" / name / "trial.log").read_text()
        assert log.count("--- ") == 2 and "--batches 90" in log  # both runs, each headed by its command


def test_a_failing_trial_keeps_its_output_in_its_log(tmp_path):
    argv = ["sweep", "train-collision", "--seeds", "0", "--out", str(tmp_path / "s"), "--workers", "1", "--",
            "--data", str(tmp_path / "nothing"), "--batches", "5"]
    main(argv)
    trial = json.loads((tmp_path / "s" / "sweep.json").read_text())["trials"]["seed0"]
    assert trial["returncode"] != 0
    assert "nothing" in trial["output_tail"] and trial["output_tail"] in (tmp_path / "s" / "seed0" / "trial.log").read_text()
