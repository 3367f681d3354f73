"""`monoavoid benchmark`: environment speed and memory figures (medians), as JSON.

Speed targets are checked here, not in timed tests: these machines are shared and noisy.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from monoavoid.sim.actions import velocity_action
from monoavoid.sim.env import StreetCourseEnv


@dataclass(frozen=True)
class BenchmarkConfig:
    steps: int = 300
    """Env steps timed (camera on)."""
    resets: int = 300
    """Resets for the reset time and the memory-growth figure."""
    one_core: bool = True
    """Pin this process (and the renderer's threads) to one CPU core."""
    seed: int = 0
    plans: int = 200
    """A* planning calls timed."""
    predictor_steps: int = 500
    """Collision-predictor steps timed per repeat and shipped predictor."""

    def __post_init__(self) -> None:
        for name in ("steps", "resets", "plans", "predictor_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"benchmark {name} must be >= 1 (e.g. --{name.replace('_', '-')} 100), "
                                 f"got {getattr(self, name)}")


def _rss_mb() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def run_env_benchmark(config: BenchmarkConfig) -> dict:
    if config.one_core and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    env = StreetCourseEnv()
    rng = np.random.default_rng(config.seed)
    env.reset(seed=config.seed)
    step_s, physics_s, render_s = [], [], []
    model, data = env.model, env.data
    for i in range(config.steps):
        command = velocity_action(3.0, rng.uniform(-1.0, 1.0))
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(command)
        step_s.append(time.perf_counter() - start)
        if terminated or truncated:
            env.reset(seed=config.seed + i + 1)
    # Physics and rendering alone, on the same scene.
    env.reset(seed=config.seed)
    for _ in range(100):
        start = time.perf_counter()
        env.controller.set_command(3.0, 0.0, 0.0)
        for _ in range(env.config.physics_substeps):
            data.ctrl[:] = env.controller.thrusts(data.qpos, data.qvel)
            mujoco.mj_step(model, data)
        physics_s.append(time.perf_counter() - start)
        start = time.perf_counter()
        env._place_cameras()
        env.renderer.render_front(data)
        render_s.append(time.perf_counter() - start)
    reset_s = []
    rss_after_10 = None
    for i in range(config.resets):
        start = time.perf_counter()
        env.reset(seed=config.seed + 1000 + i)
        reset_s.append(time.perf_counter() - start)
        if i == 9:
            rss_after_10 = _rss_mb()
    rss_end = _rss_mb()
    env.close()
    step_ms = float(np.median(step_s) * 1e3)
    return {
        "env_step_ms_median": step_ms,
        "env_steps_per_s": 1000.0 / step_ms,
        "env_steps_per_s_mean": float(len(step_s) / np.sum(step_s)),
        "render_ms_median": float(np.median(render_s) * 1e3),
        "physics_ms_per_control_step_median": float(np.median(physics_s) * 1e3),
        "reset_ms_median": float(np.median(reset_s) * 1e3),
        "reset_ms_p95": float(np.percentile(reset_s, 95) * 1e3),
        "rss_mb_after_10_resets": rss_after_10,
        "rss_mb_after_all_resets": rss_end,
        "rss_growth_mb": None if rss_after_10 is None else rss_end - rss_after_10,
        "resets": config.resets,
        "steps": config.steps,
    }


def run_planner_benchmark(config: BenchmarkConfig, plans: int = 200) -> dict:
    """A* Procedure A (occupancy, squares, search) on depth maps from seeded courses, one call each."""
    from monoavoid.contingency.astar import AStarPlanner
    from monoavoid.sim.pilots import DepthDodgePilot

    env = StreetCourseEnv()
    planner = AStarPlanner(env.config)
    maps: list[dict[str, np.ndarray]] = []
    seed = config.seed
    while len(maps) < plans:
        obs, _ = env.reset(seed=seed)
        pilot = DepthDodgePilot(env.config)
        for _ in range(120):
            obs, _, terminated, truncated, _ = env.step(pilot.act(obs))
            if terminated or truncated:
                break
            if (obs["depth"][3:6] < 10).any():
                maps.append(obs)
        seed += 1
    env.close()
    times, statuses = [], []
    planner.start(maps[0])
    for obs in maps[:plans]:
        start = time.perf_counter()
        plan = planner.procedure_a(obs)
        times.append(time.perf_counter() - start)
        statuses.append(plan.status)
    return {"astar_plan_ms_median": float(np.median(times) * 1e3),
            "astar_plan_ms_p95": float(np.percentile(times, 95) * 1e3),
            "astar_plans": len(times), "astar_found_path_fraction": statuses.count("path") / len(statuses)}


def run_depth_net_benchmark(batch: int = 8, repeats: int = 30) -> dict | None:
    """Depth CNN inference per image at batch 8 on one thread, bf16 (where supported) and fp32."""
    try:
        import torch

        from monoavoid.perception.estimator import DepthEstimator
    except ImportError:
        return None
    images = np.random.default_rng(0).integers(0, 255, (batch, 144, 256, 3), dtype=np.uint8)
    out: dict[str, Any] = {}
    for precision in ("bf16", "fp32"):
        estimator = DepthEstimator(precision=precision, threads=1)
        if precision == "bf16" and not estimator.use_bf16:
            continue
        estimator(images)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            estimator(images)
            times.append(time.perf_counter() - start)
        out[f"depth_net_ms_per_image_{precision}_batch{batch}"] = float(np.median(times) * 1e3 / batch)
    out["torch_threads"] = 1
    out["torch"] = torch.__version__
    return out


def run_training_benchmark(depth: str = "true", steps: int = 6000, envs: int = 2) -> dict:
    """Rainbow training throughput: env steps per second of wall-clock including the gradient updates
    (1 per 2 env steps, as in training) over `steps` steps, both cores, no evaluation."""
    import tempfile

    from monoavoid.policy.training import TrainPolicyConfig, train_policy

    with tempfile.TemporaryDirectory() as tmp:
        summary = train_policy(TrainPolicyConfig(depth=depth, penalty_schedule=f"20:{steps}", out_dir=tmp, envs=envs,
                                                 learning_starts=256, eval_every=10**9, checkpoint_every=10**9))
    return {f"train_{depth}_env_steps_per_s": summary["env_steps"] / summary["wall_s"], "steps": summary["env_steps"],
            "updates": summary["updates"], "envs": envs}


def run_evaluation_benchmark(system: str = "hybrid-expert", episodes: int = 20, workers: int = 2,
                             seed: int = 10_000) -> dict:
    """Wall-clock of `monoavoid evaluate` for `episodes` episodes, projected to 1000 (both cores)."""
    from monoavoid.registry import DEFAULT_POLICY
    from monoavoid.system.evaluation import EvaluateConfig, evaluate
    from monoavoid.system.systems import SystemConfig

    summary = evaluate(EvaluateConfig(system=SystemConfig(system=system, depth="estimated"), episodes=episodes,
                                      seed=seed, workers=workers))
    return {"system": system, "policy": DEFAULT_POLICY["estimated"], "episodes": episodes, "workers": workers,
            "wall_s": summary["wall_clock_s"],
            "projected_min_per_1000_episodes": summary["wall_clock_s"] * 1000 / episodes / 60}


def machine_info(one_core: bool) -> dict:
    return {
        "cpu": _cpu_name(),
        "logical_cpus": os.cpu_count(),
        "pinned_to_one_core": one_core,
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
        "gl_backend": os.environ.get("MUJOCO_GL"),
    }


PREDICTORS = ("collision_mix", "collision_rl", "collision_rl_4frame", "collision_rl_ensemble", "collision_rl_ema")
"""Shipped collision predictors timed per step: the default (single frame, track inputs), the paper-course single
frame, four frames, six four-frame networks (plain and with averaged weights)."""


def run_predictor_benchmark(steps: int = 500, repeats: int = 7) -> dict | None:
    """One hybrid step of each shipped collision predictor (feature vector, history, forward pass), one thread."""
    try:
        import torch

        from monoavoid.safety.predictor import LearnedPredictor
    except ImportError:
        return None
    torch.set_num_threads(1)
    from monoavoid.registry import list_weights

    obs = {"depth_estimate": np.full((9, 16), 8.0, np.float32), "kinematics": np.zeros(16, np.float32),
           "track_half_width": np.array([5.0], np.float32)}
    forward = np.array([0.75, 0.0, 0.0], np.float32)
    out = {}
    for name in PREDICTORS:
        if name not in list_weights():  # the variants live in extras/weights/ of a source checkout
            continue
        predictor = LearnedPredictor(name)
        predictor.reset()
        for _ in range(50):  # fill the history, warm up
            predictor.probability(obs, forward)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            for _ in range(steps):
                predictor.probability(obs, forward)
            times.append((time.perf_counter() - start) / steps)
        out[f"{name}_ms_per_step"] = float(np.median(times) * 1e3)
    return out


def run_benchmark(config: BenchmarkConfig, json_path: str | Path | None = None, training: bool = False,
                  evaluation: bool = False) -> dict:
    results = {"machine": machine_info(config.one_core), "env": run_env_benchmark(config),
               "planner": run_planner_benchmark(config, plans=config.plans)}
    depth_net = run_depth_net_benchmark()
    if depth_net is not None:
        results["depth_net"] = depth_net
    predictor = run_predictor_benchmark(steps=config.predictor_steps)
    if predictor is not None:
        results["collision_predictor"] = predictor
    if config.one_core and (training or evaluation):
        os.sched_setaffinity(0, range(os.cpu_count() or 1))  # these use every core
    if training:
        results["training"] = {**run_training_benchmark("true"), **run_training_benchmark("estimated")}
    if evaluation:
        results["evaluation"] = run_evaluation_benchmark()
    if json_path is not None:
        path = Path(json_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(results, indent=2))
        tmp.replace(path)
    return results
