"""`monoavoid sweep`: several seeds (and a grid of flag values) of `train-policy` or `train-collision`, one trial
per worker, on this machine or on a Ray cluster (`--backend ray`).

A trial is the training command itself, run as a child process with its own `--seed` and `--out DIR/TRIAL`:
the commands already resume from their checkpoint in `--out`, so a killed sweep, rerun with the same arguments,
finishes each trial from where it stopped (a finished trial returns at once). On a cluster, DIR must be a folder
every node sees (a shared file system). The sweep writes `DIR/sweep.json` (each trial's arguments, exit status,
wall-clock and its `summary.json`, atomically after every trial) and prints a table of the trials' best figures.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from monoavoid.system.workers import check_backend, run_tasks
from monoavoid.weights_io import atomic_write_text, git_revision

COMMANDS = ("train-policy", "train-collision")
RESERVED = ("--seed", "--out")


@dataclass(frozen=True)
class SweepConfig:
    command: str
    seeds: tuple[int, ...] = (0, 1)
    grid: tuple[str, ...] = ()
    """FLAG=V1,V2,...: every combination of the values is a trial (with every seed), e.g. "lr=1e-3,3e-4" for the
    command's --lr."""
    args: tuple[str, ...] = ()
    """The command's other arguments, the same for every trial."""
    out_dir: str = "runs/sweep"
    workers: int = 2
    backend: str = "local"
    address: str | None = None

    def __post_init__(self) -> None:
        check_backend(self.backend, self.address)
        if self.command not in COMMANDS:
            raise ValueError(f"command must be one of {', '.join(COMMANDS)}, got {self.command!r}")
        if not self.seeds:
            raise ValueError("seeds: give at least one seed")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        for item in self.grid:
            flag, _, values = item.partition("=")
            if not flag or flag.startswith("-") or not values or f"--{flag}" in RESERVED:
                raise ValueError(f"grid entry {item!r} must read FLAG=V1,V2,... for the command's --FLAG (not seed "
                                 "or out: the sweep sets them)")
        for arg in self.args:
            if arg.split("=")[0] in RESERVED:
                raise ValueError(f"{arg.split('=')[0]} is set by the sweep per trial; leave it out of the arguments")


def trials(config: SweepConfig) -> list[tuple[str, list[str]]]:
    """(trial name, the command's arguments) for every seed and grid combination, in a fixed order."""
    axes = [("--" + item.partition("=")[0], item.partition("=")[2].split(",")) for item in config.grid]
    out = []
    for seed in config.seeds:
        for values in itertools.product(*(v for _, v in axes)):
            chosen = [(flag, value) for (flag, _), value in zip(axes, values, strict=True)]
            name = "_".join([f"seed{seed}"] + [f"{flag.lstrip('-')}{value}" for flag, value in chosen])
            extra = [item for pair in chosen for item in pair]
            # Absolute: a trial on another machine of a Ray cluster runs in its own working directory.
            args = [config.command, *config.args, *extra, "--seed", str(seed), "--out",
                    str(Path(config.out_dir).resolve() / name)]
            out.append((name, args))
    return out


def _build() -> None:
    return None


def _run_trial(_state: None, trial: tuple[str, tuple[str, ...]]) -> dict[str, Any]:
    """A worker's task: the training command as a child process (it resumes from its --out)."""
    name, args = trial
    start = time.perf_counter()
    out_dir = Path(args[args.index("--out") + 1])
    out_dir.mkdir(parents=True, exist_ok=True)
    # The trial's own output goes to OUT/TRIAL/trial.log as it runs (a training prints at every evaluation), and
    # a resumed trial appends: hours-long trials can be followed, and a failed one read, from the file.
    log_path = out_dir / "trial.log"
    with open(log_path, "a") as log:
        log.write(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')}: monoavoid {' '.join(args)}\n")
        log.flush()
        result = subprocess.run([sys.executable, "-m", "monoavoid.cli", *args], stdout=log,
                                stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    summary_path = out_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if result.returncode == 0 and summary_path.exists() else None
    return {"trial": name, "args": list(args), "returncode": result.returncode,
            "wall_s": round(time.perf_counter() - start, 1), "summary": summary, "log": str(log_path),
            "output_tail": log_path.read_text()[-1500:] if result.returncode else ""}


def run_sweep(config: SweepConfig, progress: Callable[[str], None] | None = None) -> dict:
    """Run (or resume) every trial; write DIR/sweep.json after each; return it."""
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plan = trials(config)
    results: dict[str, dict] = {}
    report: dict[str, Any] = {"config": asdict(config), "git_revision": git_revision(), "trials": results}

    def done(trial: tuple[str, tuple[str, ...]], result: dict | None, error: str | None) -> None:
        name = trial[0]
        results[name] = result if result is not None else {"trial": name, "args": list(trial[1]), "returncode": None,
                                                           "error": error}
        atomic_write_text(out / "sweep.json", json.dumps(report, indent=2, default=str))
        if progress:
            status = "ok" if results[name].get("returncode") == 0 else "FAILED"
            progress(f"trial {name}: {status} ({len(results)} of {len(plan)})")

    run_tasks(_build, (), _run_trial, [(name, tuple(args)) for name, args in plan], config.workers, done,
              config.backend, config.address)
    report["trials"] = {name: results[name] for name, _ in plan}  # in plan order
    atomic_write_text(out / "sweep.json", json.dumps(report, indent=2, default=str))
    return report
