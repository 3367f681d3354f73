"""`monoavoid reproduce`: every table of the paper from the shipped weights (or, with `--retrain`, from
scratch), written to REPORT.md beside the paper's figures.

Each part writes its JSON (and the evaluations their per-episode CSVs) under `out_dir`; a rerun skips parts
whose JSON exists and resumes evaluations from their CSVs, so an interrupted run loses nothing.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from monoavoid.system.evaluation import EvaluateConfig, evaluate
from monoavoid.system.systems import SystemConfig
from monoavoid.weights_io import atomic_write_text, git_revision

log = logging.getLogger(__name__)
PARTS = ("depth", "policy", "collision", "systems", "sweep")
TABLE6 = ("hybrid-astar", "hybrid-expert", "rl", "expert-only")
WEIGHT_NAMES = ("depth", "policy_l20", "policy_l30", "policy", "policy_true_l20", "collision_rl", "collision_rl_3frame",
                "collision_rl_4frame", "collision_rl_ensemble", "collision_rl_ema", "collision_rl_paper",
                "collision_straight")
COLLISION_RECIPES: dict[str, dict[str, Any]] = {  # how the shipped predictors were made (docs/safety.md)
    # The hybrids' predictor: single frame, the first 1000 episodes, kept by average precision.
    "collision_rl": dict(pilot="rl", episodes=1000, batches=6000, eval_every=1000, history=(),
                         select_by="average_precision"),
    "collision_rl_3frame": dict(pilot="rl", episodes=2000, batches=8000, eval_every=500, history=(10, 20),
                                select_by="protocol_f1"),
    # Four frames (now, 0.5 s, 1 s and 2 s before), 3000 episodes.
    "collision_rl_4frame": dict(pilot="rl", episodes=3000, batches=8000, eval_every=500, history=(5, 10, 20),
                                select_by="protocol_f1"),
    # Six 4-frame networks (seeds 0-5, one validation split) averaged, 5000 episodes.
    "collision_rl_ensemble": dict(pilot="rl", episodes=5000, batches=8000, eval_every=500, history=(5, 10, 20),
                                  select_by="protocol_f1", members=6),
    # Six 4-frame members, each kept as the moving average of its weights, 20000 batches, 6000 episodes (the shipped
    # one drew its validation episodes from the first 5000 only: docs/safety.md).
    "collision_rl_ema": dict(pilot="rl", episodes=6000, batches=20000, eval_every=500, history=(5, 10, 20),
                             select_by="protocol_f1", members=6, ema=0.999),
    "collision_rl_paper": dict(pilot="rl", episodes=2000, batches=8000, eval_every=500, history=(),
                               select_by="protocol_f1"),
    "collision_straight": dict(pilot="straight", episodes=1000, batches=8000, eval_every=1000, history=(),
                               select_by="average_precision"),
}
TABLE5 = {"rl": ("rl", "collision_rl"), "rl_3frame": ("rl", "collision_rl_3frame"),
          "rl_4frame": ("rl", "collision_rl_4frame"),
          "rl_ensemble": ("rl", "collision_rl_ensemble"), "rl_ema": ("rl", "collision_rl_ema"),
          "rl_paper": ("rl", "collision_rl_paper"),
          "straight": ("straight", "collision_straight")}
"""Table 5 columns: name -> (pilot that flies the fresh episodes, predictor weights)."""


@dataclass(frozen=True)
class ReproduceConfig:
    episodes: int = 1000
    """Episodes of the rows with bars: hybrid-expert and the final (lambda 40) RL policy (Tables 3 and 6)."""
    other_episodes: int = 1000
    """Episodes of every other row: hybrid-astar, expert-only, lambda 20 and 30 estimated, lambda 20 true."""
    sweep_episodes: int = 100
    sweep_thresholds: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
    seed: int = 10_000
    """Course seeds seed .. seed + episodes - 1 for every system (paired)."""
    collision_seed: int = 3_000_000
    collision_episodes: int = 1000
    """Fresh episodes (seeds collision_seed ..) per pilot for Table 5: 1000 hold about 130 RL-pilot collisions, and
    the F1 interval over episodes spans about 0.02 (450 episodes: about 0.035; docs/safety.md)."""
    depth_frames: int = 1405
    depth_seed: int = 1_000_000
    workers: int = 2
    out_dir: str = "out/reproduce"
    parts: tuple[str, ...] = PARTS
    retrain: bool = False
    runs_dir: str = "runs/reproduce"
    weights: dict[str, str] = field(default_factory=dict)
    """Overrides of the weight files by name (see WEIGHT_NAMES); default: shipped (or retrained)."""

    def __post_init__(self) -> None:
        unknown = set(self.parts) - set(PARTS)
        if unknown:
            raise ValueError(f"unknown parts {sorted(unknown)}; choose from {', '.join(PARTS)}")
        if self.episodes < 1 or self.other_episodes < 1 or self.sweep_episodes < 1:
            raise ValueError("episode counts must be >= 1")
        if not all(0 <= t <= 1 for t in self.sweep_thresholds):
            raise ValueError(f"sweep thresholds must lie in [0, 1], got {list(self.sweep_thresholds)}")


def shipped_weights() -> dict[str, str]:
    """The registry's file of every name the report reads that it knows (the Table 5 variants live in
    extras/weights/ of a source checkout; a wheel install lacks them)."""
    from monoavoid.registry import list_weights, weights_path

    available = set(list_weights())
    return {name: str(weights_path(name)) for name in WEIGHT_NAMES if name in available}


def retrain_all(config: ReproduceConfig, progress: Callable[[str], None]) -> dict[str, str]:
    """The whole pipeline from nothing, with the settings the shipped weights were made with."""
    from monoavoid.perception.collection import CollectConfig, collect_depth
    from monoavoid.perception.training import TrainDepthConfig, export_depth_weights, train_depth
    from monoavoid.policy.training import TrainPolicyConfig, export_policy, train_policy
    from monoavoid.safety.training import TrainCollisionConfig, export_collision_weights, train_collision
    from monoavoid.system.collect_collision import CollectCollisionConfig, collect_collision

    runs = Path(config.runs_dir)
    weights = {}
    progress("retrain: depth data")
    collect_depth(CollectConfig(frames=14_048, seed=0, out_dir=str(runs / "data_depth")))
    train_depth(TrainDepthConfig(data_dir=str(runs / "data_depth"), out_dir=str(runs / "depth"), epochs=10), progress)
    weights["depth"] = str(export_depth_weights(runs / "depth", runs / "weights" / "depth.safetensors"))
    progress("retrain: Rainbow, estimated depth, lambda 20 -> 30 -> 40")
    train_policy(TrainPolicyConfig(depth="estimated", penalty_schedule="20:70000,30:30000,40:30000",
                                   out_dir=str(runs / "policy"), eval_episodes=10,
                                   depth_weights=weights["depth"]), progress)
    for stage, name in enumerate(("policy_l20", "policy_l30", "policy")):
        weights[name] = str(export_policy(runs / "policy", stage, runs / "weights" / f"{name}.safetensors"))
    progress("retrain: Rainbow, true depth, lambda 20")
    train_policy(TrainPolicyConfig(depth="true", penalty_schedule="20:50000", out_dir=str(runs / "policy_true"),
                                   eval_episodes=10), progress)
    weights["policy_true_l20"] = str(export_policy(runs / "policy_true", 0,
                                                   runs / "weights" / "policy_true_l20.safetensors"))
    for name, recipe in COLLISION_RECIPES.items():
        recipe = dict(recipe)
        pilot, episodes = recipe.pop("pilot"), recipe.pop("episodes")
        progress(f"retrain: collision data ({pilot} pilot) and the {name} predictor")
        data = str(runs / f"data_collision_{pilot}_{episodes}")
        collect_collision(CollectCollisionConfig(pilot=pilot, episodes=episodes, seed=0, out_dir=data,
                                                 policy_weights=weights["policy"], depth_weights=weights["depth"]))
        run = runs / name
        train_collision(TrainCollisionConfig(data=(data,), out_dir=str(run), **recipe), progress)
        weights[name] = str(export_collision_weights(run, runs / "weights" / f"{name}.safetensors"))
    return weights


def _cached(path: Path, make: Callable[[], dict]) -> dict:
    if path.exists():
        return json.loads(path.read_text())
    result = make()
    atomic_write_text(path, json.dumps(result, indent=2))
    return result


TABLE6_THRESHOLD = 0.5
"""The paper's threshold, at which Table 6's hybrids fly (and from which the sweep's higher thresholds reuse)."""


def _evaluate(config: ReproduceConfig, weights: dict[str, str], name: str, system: str, episodes: int,
              depth: str = "estimated", policy: str = "policy", threshold: float = TABLE6_THRESHOLD,
              reuse: tuple[str, ...] = ()) -> dict:
    out = Path(config.out_dir) / "evaluations"
    collision = weights["collision_straight" if system == "expert-only" else "collision_rl"]
    # The paper's pipeline as it was reproduced: the paper-course networks and the improved expert (the defaults
    # moved to the course-family pilot, its predictor and the remembering expert since).
    system_config = SystemConfig(system=system, depth=depth, threshold=threshold, depth_weights=weights["depth"],
                                 policy_weights=weights[policy], collision_weights=collision,
                                 expert="improved" if system in ("hybrid-expert", "expert-only") else
                                 SystemConfig.expert, shield="off" if system != "rl" else None)
    json_path = out / f"{name}.json"
    if json_path.exists():
        summary = json.loads(json_path.read_text())
        if summary["episodes"] == episodes:
            return summary
    evaluation = EvaluateConfig(system=system_config, episodes=episodes, seed=config.seed, workers=config.workers,
                                csv_path=str(out / f"{name}.csv"), reuse=tuple(r for r in reuse if Path(r).exists()))
    try:
        return evaluate(evaluation, json_path)
    except ValueError as error:
        if not evaluation.reuse or "--reuse" not in str(error):
            raise
        # A source flown otherwise (an older run's CSV in out_dir, other weights): fly everything instead.
        log.warning("%s: %s; flying every episode", name, error)
        return evaluate(replace(evaluation, reuse=()), json_path)


def machine_description() -> dict:
    import mujoco
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "torch": torch.__version__,
            "mujoco": mujoco.__version__, "platform": platform.platform(), "gl": os.environ.get("MUJOCO_GL", "")}


def reproduce(config: ReproduceConfig, progress: Callable[[str], None] = print) -> Path:
    """Run the parts, write `out_dir/REPORT.md`; returns its path."""
    from monoavoid.system.report import write_report

    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    weights = shipped_weights()
    if config.retrain:
        weights.update(retrain_all(config, progress))
    weights.update(config.weights)
    missing = [name for name in WEIGHT_NAMES if name not in weights] + [
        f"{name} ({path})" for name, path in weights.items() if not Path(path).exists()]
    if missing:
        raise FileNotFoundError(f"weights not found: {', '.join(missing)}; run from a source checkout (the Table 5 "
                                "variants live in extras/weights/), pass --weights NAME=PATH, or --retrain")
    results: dict = {"config": asdict(config), "weights": weights, "machine": machine_description(),
                     "git_revision": git_revision(), "wall_clock_s": {}}
    if "depth" in config.parts:
        start = time.perf_counter()
        progress("Table 2: depth CNN on fresh frames")
        from monoavoid.perception.evaluation import EvalDepthConfig, depth_figure, evaluate_depth

        results["depth"] = _cached(out / "depth.json", lambda: evaluate_depth(EvalDepthConfig(
            frames=config.depth_frames, seed=config.depth_seed, weights=weights["depth"])))
        if not (out / "depth_figure.png").exists():
            depth_figure(out / "depth_figure.png", seed=config.depth_seed + 1_000_000, frames=4,
                         weights=weights["depth"])
        results["wall_clock_s"]["depth"] = time.perf_counter() - start
    if "policy" in config.parts:
        start = time.perf_counter()
        from monoavoid.policy.learning_curve import plot_learning_curve
        from monoavoid.weights_io import load_tensors

        results["policy"] = {}
        for label, policy, depth, episodes in (("20 estimated", "policy_l20", "estimated", config.other_episodes),
                                               ("30 estimated", "policy_l30", "estimated", config.other_episodes),
                                               ("40 estimated", "policy", "estimated", config.episodes),
                                               ("20 true", "policy_true_l20", "true", config.other_episodes)):
            progress(f"Table 3: Rainbow lambda {label}, {episodes} episodes")
            name = "rl" if policy == "policy" else f"rl_{policy}"
            results["policy"][label] = _evaluate(config, weights, name, "rl", episodes, depth, policy)
        curves = {}
        for label, policy in (("estimated depth", "policy"), ("true depth, lambda 20", "policy_true_l20")):
            _, sidecar = load_tensors(weights[policy], "monoavoid export-policy")
            curves[label] = sidecar.get("training_evaluations", [])
            results["policy"].setdefault("training", {})[label] = {
                k: sidecar.get(k) for k in ("training_env_steps_run", "training_wall_clock_s", "first_80_steps",
                                            "selected_at_env_steps", "machine")}
        plot_learning_curve(curves, out / "learning_curve.png")
        results["wall_clock_s"]["policy"] = time.perf_counter() - start
    if "collision" in config.parts:
        start = time.perf_counter()
        from monoavoid.safety.data import load_collision_data
        from monoavoid.safety.evaluation import collision_figure, evaluate_collision, load_net
        from monoavoid.system.collect_collision import CollectCollisionConfig, collect_collision

        results["collision"] = {}
        for column, (pilot, predictor) in TABLE5.items():
            progress(f"Table 5: {predictor}, {pilot} pilot, {config.collision_episodes} fresh episodes")

            def run(pilot: str = pilot, predictor: str = predictor) -> dict:
                data = out / f"collision_data_{pilot}"
                collect_collision(CollectCollisionConfig(
                    pilot=pilot, episodes=config.collision_episodes, seed=config.collision_seed, out_dir=str(data),
                    workers=config.workers, policy_weights=weights["policy"], depth_weights=weights["depth"]))
                figures, _ = evaluate_collision(load_net(weights[predictor]), load_collision_data(data),
                                                seed=config.collision_seed)
                return figures

            results["collision"][column] = _cached(out / f"{predictor}.json", run)
            collision_figure(results["collision"][column], out / f"{predictor}.png",
                             f"{predictor}, {pilot} pilot, fresh seeds")
        results["wall_clock_s"]["collision"] = time.perf_counter() - start
    hybrid_expert = str(out / "evaluations" / "hybrid-expert.csv")  # Table 6's row; a missing one is not offered
    if "systems" in config.parts:
        results["systems"] = {}
        # hybrid-expert first: the courses it never handed over on are hybrid-astar's flights too (`system.reuse`),
        # so it flies only the others; rl's too, where Table 3 (which writes the same rl row) has not flown it.
        for system in sorted(TABLE6, key=lambda name: name != "hybrid-expert"):
            start = time.perf_counter()
            episodes = config.episodes if system in ("hybrid-expert", "rl") else config.other_episodes
            progress(f"Table 6: {system}, {episodes} episodes")
            reuse = (hybrid_expert,) if system in ("rl", "hybrid-astar") else ()
            results["systems"][system] = _evaluate(config, weights, system, system, episodes, reuse=reuse)
            results["wall_clock_s"][f"systems/{system}"] = time.perf_counter() - start
        results["systems"] = {system: results["systems"][system] for system in TABLE6}
    if "sweep" in config.parts:
        start = time.perf_counter()
        from monoavoid.system.report import plot_threshold_sweep

        sweep = {}
        lower: list[str] = []  # thresholds already flown: a course they never alarmed on is this one's flight too
        for threshold in sorted(config.sweep_thresholds):
            progress(f"threshold sweep: hybrid-expert at {threshold:g}, {config.sweep_episodes} episodes")
            sources = [*lower, *([hybrid_expert] if threshold >= TABLE6_THRESHOLD else [])]
            name = f"sweep_hybrid-expert_{threshold:g}"
            sweep[f"{threshold:g}"] = _evaluate(config, weights, name, "hybrid-expert", config.sweep_episodes,
                                                threshold=threshold, reuse=tuple(sources))
            lower.append(str(out / "evaluations" / f"{name}.csv"))
        results["sweep"] = sweep
        plot_threshold_sweep(sweep, out / "threshold_sweep.png")
        results["wall_clock_s"]["sweep"] = time.perf_counter() - start
    atomic_write_text(out / "results.json", json.dumps(results, indent=2, default=str))
    return write_report(results, out / "REPORT.md")
