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
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from monoavoid.sim.courses import load_course
from monoavoid.sim.rollout import rollout
from monoavoid.system.reuse import reusable_rows
from monoavoid.system.systems import (
    RECORDED_SINCE,
    SystemConfig,
    depth_weights_for,
    make_system,
    predictor_for,
    unused_settings,
)
from monoavoid.system.workers import check_backend, run_tasks
from monoavoid.weights_io import (
    WEIGHTS_ROLES,
    atomic_write_text,
    differing_weights,
    git_revision,
    read_json,
    weights_digests,
)

log = logging.getLogger(__name__)
REQUIRED_FIELDS = ["seed", "outcome", "steps", "nominal_steps", "contingency_steps", "activations", "final_x_m",
                   "collision_with", "collided_after_contingency", "wall_s", "error"]
# Added later: a CSV written before them still resumes (its rows read them as empty).
LATER_FIELDS = ["handback_alarms", "releases", "depth_mae_m", "reused_from", "shield_steps", "last_controller"]
FIELDS = REQUIRED_FIELDS + LATER_FIELDS


@dataclass(frozen=True)
class EvaluateConfig:
    system: SystemConfig
    episodes: int = 100
    seed: int = 0
    workers: int = 2
    csv_path: str | None = None
    backend: str = "local"
    """Where the workers run: "local" (spawned processes) or "ray" (Ray actors; docs/ray.md)."""
    address: str | None = None
    """--backend ray: the cluster to join (None: start a local Ray)."""
    reuse: tuple[str, ...] = ()
    """CSVs of other evaluations whose episodes with no hand-over or shield step are this one's flights
    (`system.reuse`): taken, not flown. Not a setting of the rows (a reused row is the flight these settings fly)."""

    def __post_init__(self) -> None:
        check_backend(self.backend, self.address)
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0 (course seeds are non-negative integers), got {self.seed}")


def fly_episode(env, pilot, seed: int) -> dict:
    """One episode through `rollout`, as a CSV row; on estimated depth with the depth CNN's error on the frames
    the system flew (`depth_mae_m`: |estimate - true depth| over the 9x16 cells, averaged over the episode's
    steps), so every evaluation says how well it saw, on exactly the courses and frames it flew."""
    errors: list[float] = []

    def depth_error(obs: dict, action: object, controller: str) -> None:
        if "depth_estimate" in obs:
            errors.append(float(np.abs(obs["depth_estimate"] - obs["depth"]).mean()))

    row = rollout(env, pilot, seed, on_step=depth_error)
    row["depth_mae_m"] = float(np.mean(errors)) if errors else ""
    return {**{k: row[k] for k in FIELDS if k in row}, "error": ""}


def _maybe_crash_for_test(seed: int) -> None:
    """Fault injection for the tests of a failing worker: MONOAVOID_CRASH_ONCE=SEED:MARKER_FILE kills this process
    (once: the marker file records it) when it starts flying course SEED; MONOAVOID_FAIL_SEED=SEED raises there
    on every attempt."""
    if os.environ.get("MONOAVOID_FAIL_SEED") == str(seed):
        raise RuntimeError(f"injected failure on course seed {seed} (MONOAVOID_FAIL_SEED)")
    spec = os.environ.get("MONOAVOID_CRASH_ONCE")
    if spec:
        crash_seed, marker = spec.split(":", 1)
        if int(crash_seed) == seed and not os.path.exists(marker):
            Path(marker).write_text("crashed")
            time.sleep(0.5)  # mid-episode, as a real crash: the "started" message has long left the queue's feeder
            os._exit(3)


def _fly(state: tuple, seed: int) -> dict:
    """A worker's task: one episode on course `seed` with the worker's env and pilot (`workers.run_tasks`)."""
    _maybe_crash_for_test(seed)
    env, pilot = state
    return fly_episode(env, pilot, seed)


def read_rows(path: Path, seeds: set[int] | None = None) -> dict[int, dict]:
    """Rows already written for these seeds, or all (a half-written last line from a kill is ignored)."""
    rows: dict[int, dict] = {}
    if not path.exists():
        return rows
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        # Every column the header has must be there (a line cut by a kill lacks its last ones); a header from
        # before the later-added columns needs only the required ones.
        expected = REQUIRED_FIELDS + [f for f in LATER_FIELDS if f in (reader.fieldnames or [])]
        for row in reader:
            if None in row or any(row.get(f) is None for f in expected) or row["outcome"] in ("", "error"):
                continue
            try:
                seed = int(row["seed"])
            except ValueError:
                continue
            if seeds is None or seed in seeds:
                rows[seed] = row
    return rows


def _collisions_by_controller(rows: list[dict]) -> dict[str, int]:
    """{who flew the step: collisions}, from each row's last_controller ("unknown" where a row predates it)."""
    counts: dict[str, int] = {}
    for row in rows:
        if row["outcome"] == "collision":
            who = row.get("last_controller") or "unknown"
            counts[who] = counts.get(who, 0) + 1
    return counts


def _mean_of_known(rows: list[dict], field: str) -> float | None:
    """The mean of a later-added column over the rows that have it (None if none do)."""
    known = [float(r[field]) for r in rows if r.get(field) not in (None, "")]
    return float(np.mean(known)) if known else None


def _summarise(rows: list[dict], config: EvaluateConfig, wall_s: float) -> dict:
    n = len(rows)
    outcomes = [r["outcome"] for r in rows]

    def rate(name: str) -> float:
        return outcomes.count(name) / n

    # An episode that failed twice (outcome "error") counts in n and in error_rate; it has no flight to count.
    flown = [r for r in rows if r["outcome"] != "error"]
    completed = np.array([int(r["steps"]) for r in flown if r["outcome"] == "completed"], float)
    activations = np.array([int(r["activations"]) for r in flown], dtype=float)
    activated = activations > 0
    collided_activated = sum(int(r["collided_after_contingency"]) for r in flown)
    return {
        "system": config.system.system,
        "system_config": asdict(config.system),
        "course": config.system.course,
        "course_config": load_course(config.system.course).to_dict(),
        "episodes": n,
        "seed": config.seed,
        "completion_rate": rate("completed"),
        "collision_rate": rate("collision"),
        "out_of_bounds_rate": rate("out_of_bounds"),
        "timeout_rate": rate("timeout"),
        "error_rate": rate("error"),
        "contingency_collision_rate": (collided_activated / activated.sum()) if activated.any() else None,
        "contingency_activation_rate": float(activated.mean()) if flown else None,
        "activations_per_episode": float(activations.mean()) if flown else None,
        "handback_alarms_per_episode": _mean_of_known(flown, "handback_alarms"),
        "releases_per_episode": _mean_of_known(flown, "releases"),
        "shield_steps_per_episode": _mean_of_known(flown, "shield_steps"),
        "collisions_by_controller": _collisions_by_controller(flown),
        "depth_mae_m": _mean_of_known(flown, "depth_mae_m"),
        "reused_episodes": sum(bool(r.get("reused_from")) for r in rows),
        "reused_from": sorted({r["reused_from"] for r in rows if r.get("reused_from")}),
        "episode_length_mean": float(completed.mean()) if len(completed) else None,
        "episode_length_se": float(completed.std(ddof=1) / math.sqrt(len(completed))) if len(completed) > 1 else None,
        "completion_rate_se": math.sqrt(rate("completed") * (1 - rate("completed")) / n),
        "wall_clock_s": wall_s,
        "workers": config.workers,
        "backend": config.backend,
        "git_revision": git_revision(),
        "depth_precision": _depth_precision(config),  # this run's; `depth_precisions`: every one the rows had
        "definitions": {
            "episode_length": "total 10 Hz steps, over completed episodes",
            "contingency_collision_rate": "collisions among episodes in which the contingency activated at least once",
            "handback_alarms": "activations that began the step after a hand-back: the hand-back guard firing "
                               "(a released alarm, --handback-cap, is not one)",
            "releases": "times the hand-back cap let the nominal pilot fly unchecked (--handback-cap)",
            "shield_steps": "steps the shield flew the paper action the predictor rated safest instead of the "
                            "pilot's (--shield)",
            "depth_mae_m": "the depth CNN's mean absolute error (m) over the 9x16 cells of the frames flown, "
                           "mean over episodes (None on true depth)",
            "collisions_by_controller": "collisions counted by who flew the step they happened on (nominal, "
                                        "shield, contingency; unknown for rows from before it was kept)",
            "reused_episodes": "episodes with no hand-over or shield step taken from another evaluation's CSV "
                               "(--reuse): the same flights, not flown again (monoavoid.system.reuse)",
            "reused_from": "the CSVs that flew the reused episodes (each row's reused_from column)",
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


def resolved_settings(config: EvaluateConfig) -> dict:
    """What the rows of a CSV depend on: the system with every weights file spelled out (so that a default and
    its path compare equal) and the first course seed. A resume with other settings is refused."""
    from monoavoid.registry import DEFAULT_POLICY, weights_path

    system = asdict(config.system)
    depth = depth_weights_for(config.system)
    system["depth_weights"] = str(weights_path(depth).resolve()) if depth is not None else None
    system["policy_weights"] = (str(weights_path(config.system.policy_weights or DEFAULT_POLICY[config.system.depth])
                                    .resolve()) if config.system.nominal == "rl" else None)
    learned = config.system.trigger == "learned" and config.system.system not in ("rl", "straight", "dodge")
    system["collision_weights"] = (str(weights_path(config.system.collision_weights
                                                    or predictor_for(config.system)).resolve())
                                   if learned else None)
    digests = weights_digests({role: system[f"{role}_weights"] for role in ("depth", "policy", "collision")})
    return {"system": system, "seed": config.seed, "course": load_course(config.system.course).to_dict(),
            "weights_sha256": digests}


def settings_mismatch(csv_path: Path, saved: dict, config: EvaluateConfig, wanted: dict | None = None) -> str | None:
    """Why the rows of `csv_path`, flown with the `saved` settings (its `.settings.json`), are not what `config`
    flies (None: they are): a resume refuses them, and `evaluate-suite` leaves such a course out of its table."""
    wanted = wanted or resolved_settings(config)
    # A setting added since the rows were flown compares as its default then (what flew them); one the
    # system never reads is not compared.
    defaults = {**asdict(SystemConfig()), **RECORDED_SINCE}
    unused = unused_settings(config.system.system, config.system.trigger)
    # Since digests are kept, a weights file is compared by its content, not its path: the same networks in
    # another checkout (a clone elsewhere, CI) resume the rows; older settings compare the paths.
    by_content = {f"{role}_weights" for role in WEIGHTS_ROLES} if saved.get("weights_sha256") is not None else set()
    changed = [f"system.{k}" for k in sorted(wanted["system"])
               if k not in unused | by_content and saved["system"].get(k, defaults.get(k)) != wanted["system"][k]]
    changed += [key for key in ("seed", "course") if saved.get(key) != json.loads(json.dumps(wanted[key]))]
    if changed:
        then = ", ".join(f"{_saved_value(saved, k, defaults)!r}" for k in changed)
        return (f"{csv_path} was flown with other settings ({', '.join(changed)}: {then}); resume "
                "with the same settings or evaluate into a new --csv")
    other = differing_weights(saved.get("weights_sha256"), wanted["weights_sha256"],
                              tuple(role for role in WEIGHTS_ROLES if f"{role}_weights" not in unused))
    if other:
        return (f"{csv_path} was flown with other {', '.join(other)} weights (" + "; ".join(
            f"{r}_weights: {saved['system'].get(f'{r}_weights')} then, {wanted['system'][f'{r}_weights']} now"
            for r in other) + "; a file of the same name retrained, or another file); resume with the "
            "networks that flew it or evaluate into a new --csv")
    return None


def _check_settings(csv_path: Path, config: EvaluateConfig, resuming: bool) -> None:
    """Keep the settings beside the CSV (`NAME.csv.settings.json`); refuse to resume rows flown otherwise."""
    path = csv_path.with_name(csv_path.name + ".settings.json")
    revision = git_revision()
    precision = _depth_precision(config)
    wanted = {**resolved_settings(config), "git_revisions": [revision], "depth_precisions": [precision]}
    if resuming:
        if not path.exists():
            raise ValueError(f"{csv_path} holds rows but no {path.name}, so what flew them is unknown; "
                             "evaluate into a new --csv (or delete this one)")
        saved = read_json(path, f"restore it, or evaluate into a new --csv (or delete {csv_path} and it)")
        problem = settings_mismatch(csv_path, saved, config, wanted)
        if problem:
            raise ValueError(problem)
        # every revision that flew rows is kept; told, not refused: most commits change no flight
        flown_by = saved.get("git_revisions") or ["unrecorded"]
        if revision not in flown_by:
            log.warning("%s: resuming rows flown at revision(s) %s with revision %s; if the code that flies changed "
                        "in between, evaluate into a new --csv", csv_path, ", ".join(flown_by), revision)
        wanted["git_revisions"] = merged(flown_by, [revision])
        # likewise the depth CNN's precision (bf16, or fp32 of an instruction set): rows of another one are
        # the same system on another CPU, but not the same flights
        precisions = saved.get("depth_precisions") or ["unrecorded"]
        if precision not in precisions:
            log.warning("%s: resuming rows whose depth CNN ran in %s with %s here (%s); their flights may "
                        "differ in places: evaluate into a new --csv to keep one precision", csv_path,
                        ", ".join(map(str, precisions)), precision, _which_cpu(precisions, precision))
        wanted["depth_precisions"] = merged(precisions, [precision])
    atomic_write_text(path, json.dumps(wanted, indent=2))


def merged(kept: list, new: list) -> list:
    """`kept` then the values of `new` it lacks, in order (the revisions or precisions that flew a file's rows)."""
    return list(kept) + [v for i, v in enumerate(new) if v not in kept and v not in new[:i]]


def _depth_precision(config: EvaluateConfig) -> str | None:
    """What the depth CNN ran in (None where every part reads the true depth)."""
    if config.system.depth != "estimated":
        return None
    from monoavoid.perception.estimator import depth_precision

    return depth_precision()


def _saved_value(saved: dict, key: str, defaults: dict) -> object:
    """What flew the rows: a setting recorded before it existed reads as its default then (`RECORDED_SINCE`)."""
    section, _, name = key.partition(".")
    return saved[section].get(name, defaults.get(name)) if name else saved.get(section)


def json_text(value: dict) -> str:
    """Strict JSON: NaN and infinities become null (Python's json writes bare NaN, which is not JSON)."""
    def clean(item: object) -> object:
        if isinstance(item, float) and not math.isfinite(item):
            return None
        if isinstance(item, dict):
            return {k: clean(v) for k, v in item.items()}
        if isinstance(item, (list, tuple)):
            return [clean(v) for v in item]
        return item

    return json.dumps(clean(value), indent=2, allow_nan=False)


def _reused(config: EvaluateConfig, seeds: list[int]) -> tuple[dict[int, dict], dict[str, list[str]]]:
    """The rows `config.reuse` gives for `seeds` (the first source that has a seed's flight gives it), and what
    flew them (`git_revisions`, `depth_precisions`); told, not refused, when this revision or this CPU's
    precision is not among them (as a resume)."""
    reused: dict[int, dict] = {}
    flown_by: dict[str, list[str]] = {"git_revisions": [], "depth_precisions": []}
    if not config.reuse:
        return reused, flown_by
    wanted = resolved_settings(config)
    for source in config.reuse:
        rows, revisions, precisions = reusable_rows(source, wanted, set(seeds) - set(reused))
        if rows:
            log.info("%s: %d episode(s) taken (no hand-over or shield step: the same flights)", source, len(rows))
            reused |= rows
            for key, values in (("git_revisions", revisions), ("depth_precisions", precisions)):
                flown_by[key] = merged(flown_by[key], values)
    if reused and git_revision() not in flown_by["git_revisions"]:
        log.warning("reusing episodes flown at revision(s) %s with revision %s; if the code that flies changed in "
                    "between, fly them instead", ", ".join(flown_by["git_revisions"]), git_revision())
    here = _depth_precision(config)
    if reused and here is not None and flown_by["depth_precisions"] != [here]:
        log.warning("reusing episodes whose depth CNN ran in %s with %s here (%s): the same system, but their "
                    "flights may differ in places; fly them instead to keep one precision",
                    ", ".join(flown_by["depth_precisions"]), here, _which_cpu(flown_by["depth_precisions"], here))
    return reused, flown_by


def _which_cpu(precisions: list[str], here: str | None) -> str:
    """Why rows' precisions differ from this run's: another kind of CPU, or rows from before they were recorded."""
    if set(precisions) - {"unrecorded", here}:
        return "another kind of CPU"
    return "some flown before evaluations recorded it"


def _add_provenance(csv_path: Path, flown_by: dict[str, list[str]]) -> None:
    """Keep the revisions and depth precisions that flew the reused rows in the settings beside the CSV."""
    path = csv_path.with_name(csv_path.name + ".settings.json")
    saved = read_json(path, "evaluate into a new --csv")
    for key, values in flown_by.items():
        saved[key] = merged(saved.get(key) or [], values)
    atomic_write_text(path, json.dumps(saved, indent=2))


def _check_output_path(path: Path | None, flag: str) -> None:
    if path is not None and path.is_dir():
        raise ValueError(f"{flag} {path} is a directory; give a file path (e.g. {path / 'summary.json'})")


def evaluate(config: EvaluateConfig, json_path: str | Path | None = None,
             progress: Callable[[int, int], None] | None = None) -> dict:
    """Fly all episodes (resuming from the CSV), write CSV + JSON, return the summary.

    Settings and weights are checked here, in this process, before any worker starts (a bad one is a ValueError
    or WeightsError naming it); a worker that cannot start is fatal (workers.WorkerStartupError)."""
    seeds = [config.seed + i for i in range(config.episodes)]
    csv_path = (Path(config.csv_path) if config.csv_path
                else Path(json_path).with_suffix(".csv") if json_path else None)
    _check_output_path(Path(json_path) if json_path is not None else None, "--json")
    _check_output_path(csv_path, "--csv")
    env, _ = make_system(config.system)  # loads and checks every weights file once, here
    env.close()
    # Every row on file is kept, the seeds asked for or not: a shorter rerun (--episodes 20 into a CSV of 200)
    # summarises its seeds and loses none of the others.
    kept = read_rows(csv_path) if csv_path else {}
    done = {s: kept[s] for s in seeds if s in kept}
    if csv_path is not None:
        _check_settings(csv_path, config, resuming=csv_path.exists() and csv_path.stat().st_size > 0)
    todo = [s for s in seeds if s not in done]
    reused, reused_provenance = _reused(config, todo)
    todo = [s for s in todo if s not in reused]
    if csv_path is not None and reused:
        _add_provenance(csv_path, reused_provenance)
    start = time.perf_counter()
    handle = None
    writer = None
    if csv_path is not None:
        csv_path.parent.mkdir(parents=True, exist_ok=True)
        # Rewrite the rows kept (drops a half-written line from a kill), then append.
        tmp = csv_path.with_name(csv_path.name + ".tmp")
        with open(tmp, "w", newline="") as rewrite:
            w = csv.DictWriter(rewrite, FIELDS)
            w.writeheader()
            for s in sorted(kept):
                w.writerow({k: kept[s].get(k, "") for k in FIELDS})
        os.replace(tmp, csv_path)
        handle = open(csv_path, "a", newline="")  # noqa: SIM115 - appended to as episodes finish; closed below
        writer = csv.DictWriter(handle, FIELDS)
    finished = dict(done)
    if progress:
        progress(len(finished), len(seeds))

    def record(seed: int, row: dict | None, error: str | None) -> None:
        if row is None:
            log.warning("episode with course seed %d failed twice; counted as an error:\n%s", seed, error)
            row = {"seed": seed, "outcome": "error", "error": error or ""}
        row = {k: row.get(k, "") for k in FIELDS}
        finished[seed] = row
        if writer is not None and handle is not None:
            writer.writerow(row)
            handle.flush()
            os.fsync(handle.fileno())
        if progress:
            progress(len(finished), len(seeds))

    for seed in sorted(reused):
        record(seed, reused[seed], None)
    try:
        run_tasks(make_system, (config.system,), _fly, todo, config.workers, record, config.backend, config.address)
    finally:
        if handle is not None:
            handle.close()
    rows = [finished[s] for s in seeds]
    summary = _summarise(rows, config, time.perf_counter() - start)
    if csv_path is not None and summary["depth_precision"] is not None:
        # the rows may be older than this run, or reused: say every precision that flew them, not only this CPU's
        saved = read_json(csv_path.with_name(csv_path.name + ".settings.json"), "evaluate into a new --csv")
        summary["depth_precisions"] = saved.get("depth_precisions") or [summary["depth_precision"]]
    if json_path is not None:
        atomic_write_text(Path(json_path), json_text(summary))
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
                # World x where each activation began (the planner dead-reckons x from there): from the hybrid's
                # log, since an activation restarted at once (the hand-back guard, the step limit) runs on from
                # the last with no nominal step between them.
                steps = pilot.log.activation_steps if hasattr(pilot, "log") else [
                    i for i in range(len(controllers))
                    if controllers[i] == "contingency" and (i == 0 or controllers[i - 1] != "contingency")]
                starts = [xy[i, 0] for i in steps]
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
