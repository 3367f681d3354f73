"""`monoavoid evaluate`: fly a system on N paired courses (episode i uses course seed S + i), in parallel worker
processes, one CSV row per episode (appended and fsynced as episodes finish, so a rerun with the same --csv
resumes), a JSON summary with the contract fields of docs/DESIGN.md, and a Markdown table.

A worker that raises mid-episode is reported with the seed and the episode is rerun once; if it fails again
the episode is counted as outcome "error": the summary never drops an episode.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import multiprocessing as mp
import os
import queue
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from monoavoid.sim.rollout import rollout
from monoavoid.system.systems import SystemConfig, make_system
from monoavoid.weights_io import atomic_write_text, git_revision

log = logging.getLogger(__name__)
FIELDS = ["seed", "outcome", "steps", "nominal_steps", "contingency_steps", "activations", "final_x_m",
          "collision_with", "collided_after_contingency", "wall_s", "error"]


@dataclass(frozen=True)
class EvaluateConfig:
    system: SystemConfig
    episodes: int = 100
    seed: int = 0
    workers: int = 2
    csv_path: str | None = None

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")


def fly_episode(env, pilot, seed: int) -> dict:
    """One episode through `rollout`, as a CSV row."""
    row = rollout(env, pilot, seed)
    return {**{k: row[k] for k in FIELDS if k in row}, "error": ""}


def _maybe_crash_for_test(seed: int) -> None:
    """Fault injection for the test of a dying worker: MONOAVOID_CRASH_ONCE=SEED:MARKER_FILE kills this process
    (once: the marker file records it) when it starts flying course SEED."""
    spec = os.environ.get("MONOAVOID_CRASH_ONCE")
    if spec:
        crash_seed, marker = spec.split(":", 1)
        if int(crash_seed) == seed and not os.path.exists(marker):
            Path(marker).write_text("crashed")
            time.sleep(0.5)  # mid-episode, as a real crash: the "started" message has long left the queue's feeder
            os._exit(3)


def _worker(config: SystemConfig, tasks: mp.Queue, results: mp.Queue) -> None:
    import torch

    # One thread per worker: W workers with torch's default of one thread per core oversubscribe the cores
    # (measured: true-depth rl episodes, which load no depth CNN to set it, ran 8x slower with 2 workers).
    torch.set_num_threads(1)
    env, pilot = make_system(config)
    parent = mp.parent_process()
    while True:
        # Checked before every episode, not only when the queue is empty: every seed is queued up front, so a
        # worker whose evaluation was killed would otherwise fly the rest of them as an orphan (measured: two
        # orphans kept both cores busy for 35 minutes after a 1000-course evaluation was killed).
        if parent is not None and not parent.is_alive():
            break
        try:
            seed = tasks.get(timeout=5)
        except queue.Empty:
            continue
        if seed is None:
            break
        results.put({"started": seed, "pid": os.getpid()})  # so the parent knows what a dead worker was flying
        _maybe_crash_for_test(seed)
        try:
            results.put(fly_episode(env, pilot, seed))
        except Exception:  # report any failure with its seed; the parent reruns it once
            results.put({"seed": seed, "outcome": "error", "error": traceback.format_exc(limit=3)})
            env.close()
            env, pilot = make_system(config)
    env.close()


def _read_rows(path: Path, seeds: set[int]) -> dict[int, dict]:
    """Rows already written for these seeds (a half-written last line from a kill is ignored)."""
    rows: dict[int, dict] = {}
    if not path.exists():
        return rows
    with open(path, newline="") as handle:
        for row in csv.DictReader(handle):
            if None in row or any(row.get(f) is None for f in FIELDS) or row["outcome"] in ("", "error"):
                continue
            try:
                seed = int(row["seed"])
            except ValueError:
                continue
            if seed in seeds:
                rows[seed] = row
    return rows


def _summarise(rows: list[dict], config: EvaluateConfig, wall_s: float) -> dict:
    n = len(rows)
    outcomes = [r["outcome"] for r in rows]

    def rate(name: str) -> float:
        return outcomes.count(name) / n

    completed = np.array([int(r["steps"]) for r in rows if r["outcome"] == "completed"], float)
    activations = np.array([int(r["activations"]) for r in rows])
    activated = activations > 0
    collided_activated = sum(int(r["collided_after_contingency"]) for r in rows)
    return {
        "system": config.system.system,
        "system_config": asdict(config.system),
        "episodes": n,
        "seed": config.seed,
        "completion_rate": rate("completed"),
        "collision_rate": rate("collision"),
        "out_of_bounds_rate": rate("out_of_bounds"),
        "timeout_rate": rate("timeout"),
        "error_rate": rate("error"),
        "contingency_collision_rate": (collided_activated / activated.sum()) if activated.any() else None,
        "contingency_activation_rate": float(activated.mean()),
        "activations_per_episode": float(activations.mean()),
        "episode_length_mean": float(completed.mean()) if len(completed) else None,
        "episode_length_se": float(completed.std(ddof=1) / math.sqrt(len(completed))) if len(completed) > 1 else None,
        "completion_rate_se": math.sqrt(rate("completed") * (1 - rate("completed")) / n),
        "wall_clock_s": wall_s,
        "workers": config.workers,
        "git_revision": git_revision(),
        "definitions": {
            "episode_length": "total 10 Hz steps, over completed episodes",
            "contingency_collision_rate": "collisions among episodes in which the contingency activated at least once",
        },
    }


def markdown_table(summary: dict) -> str:
    def pct(value: float | None) -> str:
        return "-" if value is None else f"{100 * value:.1f} %"

    length = summary["episode_length_mean"]
    length_text = "-" if length is None else f"{length:.1f} +- {summary['episode_length_se'] or 0:.1f}"
    header = ("| system | episodes | completion | collision | contingency collision | OOB | timeout | activated "
              "| length |")
    line = (f"| {summary['system']} | {summary['episodes']} | {pct(summary['completion_rate'])} | "
            f"{pct(summary['collision_rate'])} | {pct(summary['contingency_collision_rate'])} | "
            f"{pct(summary['out_of_bounds_rate'])} | {pct(summary['timeout_rate'])} | "
            f"{pct(summary['contingency_activation_rate'])} | {length_text} |")
    return "\n".join([header, "|" + "---|" * 9, line])


def evaluate(config: EvaluateConfig, json_path: str | Path | None = None,
             progress: Callable[[int, int], None] | None = None) -> dict:
    """Fly all episodes (resuming from the CSV), write CSV + JSON, return the summary."""
    seeds = [config.seed + i for i in range(config.episodes)]
    csv_path = (Path(config.csv_path) if config.csv_path
                else (Path(json_path).with_suffix(".csv") if json_path else None))
    done = _read_rows(csv_path, set(seeds)) if csv_path else {}
    todo = [s for s in seeds if s not in done]
    start = time.perf_counter()
    handle = None
    writer = None
    if csv_path is not None:
        csv_path.parent.mkdir(parents=True, exist_ok=True)
        if done:  # rewrite the rows kept (drops a half-written line), then append
            tmp = csv_path.with_name(csv_path.name + ".tmp")
            with open(tmp, "w", newline="") as rewrite:
                w = csv.DictWriter(rewrite, FIELDS)
                w.writeheader()
                for s in seeds:
                    if s in done:
                        w.writerow({k: done[s].get(k, "") for k in FIELDS})
            os.replace(tmp, csv_path)
            handle = open(csv_path, "a", newline="")  # noqa: SIM115 - closed in the finally below
            writer = csv.DictWriter(handle, FIELDS)
        else:
            handle = open(csv_path, "w", newline="")  # noqa: SIM115 - closed in the finally below
            writer = csv.DictWriter(handle, FIELDS)
            writer.writeheader()
    finished = dict(done)
    retried: set[int] = set()
    if progress:
        progress(len(finished), len(seeds))
    try:
        if todo:
            context = mp.get_context("spawn")  # GL contexts do not survive fork()
            tasks: mp.Queue = context.Queue()
            results: mp.Queue = context.Queue()
            for s in todo:
                tasks.put(s)
            def start_worker():
                worker = context.Process(target=_worker, args=(config.system, tasks, results), daemon=True)
                worker.start()
                return worker

            workers = [start_worker() for _ in range(min(config.workers, len(todo)))]
            flying: dict[int, int] = {}  # worker pid -> seed it is flying
            pending = len(todo)
            while pending:
                try:
                    row = results.get(timeout=5)
                except queue.Empty:
                    for i, worker in enumerate(workers):
                        if worker.is_alive() or worker.exitcode == 0:
                            continue
                        seed = flying.pop(worker.pid, None)
                        log.warning("worker %d died (exit code %s) flying course seed %s; starting another",
                                    worker.pid, worker.exitcode, seed)
                        workers[i] = start_worker()
                        if seed is not None:
                            results.put({"seed": seed, "outcome": "error",
                                         "error": f"worker process died with exit code {worker.exitcode}"})
                    continue
                if "started" in row:
                    flying[row["pid"]] = row["started"]
                    continue
                seed = int(row["seed"])
                if row["outcome"] == "error" and seed not in retried:
                    log.warning("episode with course seed %d failed, rerunning once:\n%s", seed, row["error"])
                    retried.add(seed)
                    tasks.put(seed)
                    continue
                pending -= 1
                row = {k: row.get(k, "") for k in FIELDS}
                finished[seed] = row
                if writer is not None:
                    assert handle is not None  # opened with the writer
                    writer.writerow(row)
                    handle.flush()
                    os.fsync(handle.fileno())
                if progress:
                    progress(len(finished), len(seeds))
            for _ in workers:
                tasks.put(None)
            for w in workers:
                w.join(timeout=30)
    finally:
        if handle is not None:
            handle.close()
    rows = [finished[s] for s in seeds]
    summary = _summarise(rows, config, time.perf_counter() - start)
    if json_path is not None:
        atomic_write_text(Path(json_path), json.dumps(summary, indent=2))
    return summary


def record_episodes(system: SystemConfig, seeds: list[int]) -> list[dict]:
    """Fly `seeds` in this process and keep what `plot_controlled_episodes` draws."""
    from monoavoid.contingency.astar import AStarPlanner

    env, pilot = make_system(system)
    episodes = []
    try:
        for seed in seeds:
            episode = {**rollout(env, pilot, seed, record=True), "plans": []}
            xy, controllers = episode["xy"], episode["controllers"]
            contingency = getattr(pilot, "contingency", None)
            if isinstance(contingency, AStarPlanner):
                # World x where each activation began (the planner dead-reckons x from there).
                starts = [xy[i, 0] for i in range(len(controllers))
                          if controllers[i] == "contingency" and (i == 0 or controllers[i - 1] != "contingency")]
                first = contingency.activations - len(starts)
                for plan in contingency.all_plans:
                    k = plan.activation - first
                    if not 0 <= k < len(starts):
                        continue
                    shift = np.array([starts[k] + plan.origin[0], 0.0])
                    squares = [sq.corners + shift for sq in plan.squares]
                    planned = None if plan.path is None else plan.path + shift
                    episode["plans"].append((squares, planned))
                contingency.all_plans.clear()
            episodes.append(episode)
    finally:
        env.close()
    return episodes
