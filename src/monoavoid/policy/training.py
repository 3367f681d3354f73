"""`monoavoid train-policy`: Rainbow on the paper's Discrete(4) street course, with the lambda curriculum.

Env workers run in spawned processes (gymnasium AsyncVectorEnv); with `--depth estimated` each worker runs the
depth CNN on its own image and ships only the 9x16 estimate, and the gradient updates run while the workers step
(`step_async` / `step_wait`): on 2 cores that took 32 env steps/s to 46 (docs/policy.md). Greedy evaluation on
fixed held-out seeds every `eval_every` steps keeps the best checkpoint (the surrogate study saw greedy
completion swing between 0.2 and 1.0 from one evaluation to the next). Checkpoints (network, optimiser,
counters, stage) are written atomically and resume after a kill, with the replay buffer saved beside them
(`save_replay`).
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from monoavoid.features import FrameHistory, check_history, check_policy_inputs, policy_features
from monoavoid.policy.agent import RainbowAgent, RainbowConfig
from monoavoid.policy.replay import PrioritizedReplay
from monoavoid.sim.rollout import rollout
from monoavoid.weights_io import (
    atomic_write_text,
    git_revision,
    load_tensors,
    optimizer_tensors,
    read_json,
    restore_optimizer,
    save_tensors,
)

log = logging.getLogger(__name__)
EVAL_SEED = 5_000_000  # held-out seeds for greedy evaluation during training; final evaluations use others


def parse_schedule(text: str) -> list[tuple[float, int]]:
    """"20:300000,30:100000" -> [(20.0, 300000), (30.0, 100000)] (penalty, env steps per stage)."""
    stages = []
    for part in text.split(","):
        try:
            penalty, steps = part.split(":")
            stage = (float(penalty), int(steps))
        except ValueError:
            raise ValueError(f"malformed --penalty-schedule entry {part!r}; expected LAMBDA:STEPS, "
                             "e.g. 20:300000,30:100000,40:100000") from None
        if stage[0] < 0 or stage[1] < 1:
            raise ValueError(f"--penalty-schedule entry {part!r}: lambda must be >= 0 and steps >= 1")
        stages.append(stage)
    return stages


@dataclass(frozen=True)
class TrainPolicyConfig:
    depth: str = "true"
    """"true" or "estimated" (the shipped depth CNN)."""
    penalty_schedule: str = "20:200000"
    out_dir: str = "runs/policy"
    envs: int = 2
    seed: int = 0
    replay_capacity: int = 200_000
    learning_starts: int = 2_000
    train_every: int = 2
    """Env steps (summed over workers) per gradient update."""
    eval_every: int = 10_000
    eval_episodes: int = 20
    checkpoint_every: int = 10_000
    depth_weights: str | None = None
    """Depth CNN weights for `depth="estimated"` (default: the shipped ones)."""
    save_replay: bool = True
    """Save the replay buffer beside each checkpoint (~1.3 kB per transition, times 1 + len(history)), so a resumed
    run samples as before."""
    max_steps: int | None = None
    """Stop (with a checkpoint to resume from) once this many env steps are done in all; None: the whole schedule."""
    init_weights: str | None = None
    """Start the first stage from these policy weights (e.g. a shipped policy, to fine-tune it) instead of from
    scratch; ignored when resuming from a checkpoint."""
    rainbow: RainbowConfig = RainbowConfig()
    course: str = "paper"
    """The course trained on (and greedily evaluated on): a shipped course name or a .toml course file."""
    fresh_optimizer_per_stage: bool = True
    """A new curriculum stage starts from the last stage's best policy with a fresh Adam (False: the moments of the
    last weights, as runs before 2026-12-17 did; a resumed older run keeps that)."""
    beta_over_schedule: bool = True
    """Anneal the importance-sampling exponent to 1 over the whole schedule (False: over 500k env steps, as runs
    before 2026-12-17 did; a resumed older run keeps that)."""
    inputs: str = "paper"
    """What the network reads (`monoavoid.features.POLICY_INPUTS`): "paper", the 160-vector; "track", + the
    distances to the track's edges (for a course family whose track width varies)."""
    history: tuple[int, ...] = ()
    """Earlier frames the network reads beside the current one, in steps back (`monoavoid.features`, as
    the collision predictor's): one frame cannot show how fast a crossing person moves. (): the paper's."""

    def __post_init__(self) -> None:
        worst = max(penalty for penalty, _ in parse_schedule(self.penalty_schedule))
        # The network's noise and initial weights follow the run's seed (they were always torch seed 0 before).
        rainbow = replace(self.rainbow, seed=self.seed)
        if rainbow.v_min is None:
            rainbow = replace(rainbow, v_min=-(worst + 5.0))
        elif rainbow.v_min > -worst:  # told, not refused: a run started before the support followed the schedule
            log.warning("the return support starts at v_min %g, above -%g (the schedule's largest collision penalty): "
                        "targets are clipped there, so penalties above %g train as %g", rainbow.v_min, worst,
                        -rainbow.v_min, -rainbow.v_min)
        object.__setattr__(self, "rainbow", rainbow)
        check_policy_inputs(self.inputs)
        object.__setattr__(self, "history", check_history(self.history))
        if self.depth not in ("true", "estimated"):
            raise ValueError(f"depth must be 'true' or 'estimated', got {self.depth!r}")
        if self.envs < 1:
            raise ValueError(f"envs must be >= 1, got {self.envs}")
        for name in ("eval_every", "eval_episodes", "checkpoint_every", "train_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"--steps must be >= 1, got {self.max_steps}")
        from monoavoid.sim.courses import course_path

        course_path(self.course)  # refused here, not in a spawned worker


class _DropImage(gym.ObservationWrapper):
    """The policy never reads the image (with estimated depth the worker has already turned it into
    `depth_estimate`): do not ship 110 kB per step between processes."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        space = env.observation_space
        assert isinstance(space, gym.spaces.Dict)  # wraps StreetCourseEnv
        self.observation_space = gym.spaces.Dict({k: v for k, v in space.spaces.items() if k != "image"})

    def observation(self, observation: dict) -> dict:
        return {k: v for k, v in observation.items() if k != "image"}


def _make_env(penalty: float, depth: str, depth_weights: str | None, course: str = "paper") -> Callable[[], gym.Env]:
    def thunk() -> gym.Env:
        import monoavoid  # noqa: F401 - GL backend in the worker
        from monoavoid.sim.env import StreetCourseEnv

        env: gym.Env = StreetCourseEnv(course=course, action_mode="discrete", collision_penalty=penalty)
        if depth == "estimated":
            from monoavoid.perception.estimator import with_estimated_depth

            torch.set_num_threads(1)
            env = with_estimated_depth(env, depth_weights)
        return _DropImage(env)

    return thunk


class _DepthSource:
    """Features from observations that carry the depth the policy reads: `depth_estimate` where the env computed
    it (the training workers), else the true `depth` or, given an `estimator`, the estimate of `image`."""

    def __init__(self, depth: str, weights: str | None = None, inputs: str = "paper", in_env: bool = False) -> None:
        self.estimator = None
        self.inputs = inputs
        self.key = "depth_estimate" if depth == "estimated" and in_env else "depth"
        if depth == "estimated" and not in_env:
            from monoavoid.perception.estimator import DepthEstimator

            self.estimator = DepthEstimator(weights, threads=1)

    def features(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        depth = obs[self.key] if self.estimator is None else self.estimator(obs["image"])
        return policy_features(depth, obs, self.inputs)


class _EnvHistories:
    """Each env worker's episode so far, for a network that reads earlier frames (`history`): `push` the
    workers' newest frames, get what the network reads; `finish` an episode with its last frame."""

    def __init__(self, history: tuple[int, ...], envs: int) -> None:
        self.frames = [FrameHistory(history) for _ in range(envs)]

    def push(self, frames: np.ndarray) -> np.ndarray:
        """[envs, F] newest frames -> [envs, F * (1 + len(history))]."""
        for history, frame in zip(self.frames, frames, strict=True):
            history.push(frame)
        return np.stack([history.stacked() for history in self.frames])

    def finish(self, env: int, last_frame: np.ndarray) -> np.ndarray:
        """The stacked vector of an episode's last frame; the worker's next push starts a new episode."""
        history = self.frames[env]
        history.push(last_frame)
        stacked = history.stacked()
        history.reset()
        return stacked


_EVAL_WORKER: dict = {}


def _init_eval_worker(depth: str, depth_weights: str | None, penalty: float, atoms: int, course: str,
                      inputs: str, history: tuple[int, ...] = ()) -> None:
    import monoavoid  # noqa: F401 - GL backend in the worker
    from monoavoid.policy.network import RainbowNet
    from monoavoid.sim.env import StreetCourseEnv

    torch.set_num_threads(1)
    env = StreetCourseEnv(course=course, action_mode="discrete", collision_penalty=penalty)
    if depth == "estimated":  # the same estimate (and its guard against non-finite cells) as the training workers
        from monoavoid.perception.estimator import with_estimated_depth

        env = with_estimated_depth(env, depth_weights)
    _EVAL_WORKER.update(env=env, source=_DepthSource(depth, depth_weights, inputs, in_env=True), history=history,
                        net=RainbowNet(check_policy_inputs(inputs) * (1 + len(history)), atoms=atoms))


class _GreedyPilot:
    """The online network, noise off, as a pilot of the discrete env: the action of highest expected return."""

    def __init__(self, net: torch.nn.Module, support: torch.Tensor, source: _DepthSource,
                 history: tuple[int, ...] = ()) -> None:
        self.net, self.support, self.source = net, support, source
        self.frames = FrameHistory(history)

    def reset(self, seed: int | None = None) -> None:
        self.frames.reset()

    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray]) -> int:
        self.frames.push(self.source.features({k: v[None] for k, v in obs.items()})[0])
        features = torch.from_numpy(self.frames.stacked())[None]
        return int((self.net(features) * self.support).sum(-1).argmax(dim=1)[0])


def _eval_episode(task: tuple[int, dict, list[float]]) -> tuple[str, int]:
    seed, weights, support = task
    env, source, net = _EVAL_WORKER["env"], _EVAL_WORKER["source"], _EVAL_WORKER["net"]
    net.load_state_dict(weights)
    net.set_noise(False)
    row = rollout(env, _GreedyPilot(net, torch.tensor(support), source, _EVAL_WORKER["history"]), seed)
    return row["outcome"], row["steps"]


def greedy_evaluation(agent: RainbowAgent, config: TrainPolicyConfig, penalty: float, episodes: int, seed: int,
                      net: torch.nn.Module | None = None) -> dict:
    """Greedy (noise off) episodes of `net` (default: the online network) on course seeds seed .. seed +
    episodes - 1, in `config.envs` spawned workers (the training workers idle meanwhile, so the evaluation costs
    wall-clock, not extra cores)."""
    import multiprocessing as mp

    weights = {k: v.detach().clone() for k, v in (net or agent.online).state_dict().items()}
    support = agent.support.tolist()
    context = mp.get_context("spawn")
    with context.Pool(min(config.envs, episodes), initializer=_init_eval_worker,
                      initargs=(config.depth, config.depth_weights, penalty, len(support), config.course,
                                config.inputs, config.history)) as pool:
        results = pool.map(_eval_episode, [(seed + i, weights, support) for i in range(episodes)], chunksize=1)
    outcomes = [o for o, _ in results]
    completed = [n for o, n in results if o == "completed"]
    return {"completion_rate": outcomes.count("completed") / episodes,
            "collision_rate": outcomes.count("collision") / episodes,
            "out_of_bounds_rate": outcomes.count("out_of_bounds") / episodes,
            "timeout_rate": outcomes.count("timeout") / episodes,
            "episode_length_mean": float(np.mean(completed)) if completed else None}


NO_SCORE = (-1.0, -1e9)  # below any evaluation (finite: checkpoint metadata is JSON)


def selection_score(evaluation: dict) -> tuple[float, float]:
    """How greedy evaluations rank for keeping a stage's best: highest completion, then the shortest mean
    completed episode (the Table 3 bar asks for both)."""
    length = evaluation["episode_length_mean"]
    return evaluation["completion_rate"], -length if length is not None else NO_SCORE[1]


def _outcome(infos: dict, i: int) -> str:
    final = infos.get("final_info")
    if isinstance(final, dict) and "outcome" in final:
        return str(final["outcome"][i])
    return str(infos.get("outcome", [""] * (i + 1))[i])


def _as_the_network_began(config: TrainPolicyConfig, checkpoint: Path) -> TrainPolicyConfig:
    """`config` with the return support (and, resumed, the seed and the stage settings) of the network the run
    starts from: its checkpoint when resuming, else `init_weights` when fine-tuning. The atoms mean those
    returns, and every snapshot's sidecar must say so for `RLPilot` to read them right."""
    sidecar = checkpoint.with_suffix(".json")
    if not checkpoint.exists() or not sidecar.exists():
        if config.init_weights is None:
            return config
        # a fine-tune starts from a network whose atoms mean its own support: keep it (not its seed)
        sidecar = Path(config.init_weights).with_suffix(".json")
        if not sidecar.exists():
            return config
        saved = dict(json.loads(sidecar.read_text()).get("config", {}).get("rainbow", {}), seed=config.seed)
    else:
        saved_config = json.loads(sidecar.read_text()).get("config", {})
        saved = saved_config.get("rainbow", {})
        # a run started before these were settings goes on as it began
        legacy: dict[str, Any] = {k: False for k in ("fresh_optimizer_per_stage", "beta_over_schedule")
                                  if k not in saved_config}
        if legacy:
            log.warning("resuming %s with its own stage optimiser and beta schedule (%s)", checkpoint.parent, legacy)
            config = replace(config, **legacy)
    keep = {k: saved[k] for k in ("v_min", "v_max", "atoms", "seed") if k in saved}
    keep.setdefault("v_min", -25.0)  # checkpoints from before the support followed the schedule
    keep.setdefault("seed", 0)  # ... and before the seed reached torch
    if all(getattr(config.rainbow, k) == v for k, v in keep.items()):
        return config
    log.warning("%s goes on with the support and seed of the network it starts from (%s), not %s",
                checkpoint.parent, keep, {k: getattr(config.rainbow, k) for k in keep})
    resumed = replace(config, rainbow=replace(config.rainbow, **keep))
    object.__setattr__(resumed, "rainbow", replace(config.rainbow, **keep))  # __post_init__ re-derived them
    return resumed


RESUME_KEEPS = ("course", "depth", "depth_weights", "inputs", "replay_capacity", "history")
"""What a resumed run must train on as it began: its replay and its snapshots' sidecars are of these (and its
saved replay buffer is of that capacity). The n of its n-step targets too (`RainbowConfig.n_step`)."""
N_STEP_BEFORE_THE_FLAG = 3  # every run before `--n-step` trained with n = 3


def _refuse_another_recipe(config: TrainPolicyConfig, checkpoint: Path) -> None:
    """A resume with another course, depth source, depth CNN or inputs is refused (before, it carried on and
    mixed two recipes in one run); the course is compared by its resolved values too, so an edited course file
    is caught. A longer schedule, a budget or a learning rate may change."""
    sidecar = checkpoint.with_suffix(".json")
    if not checkpoint.exists() or not sidecar.exists():
        return
    from monoavoid.sim.courses import course_values

    meta = read_json(sidecar, "restore it, or start again with another --out")
    saved = meta.get("config", {})

    def same(key: str) -> bool:
        old, new = saved.get(key, asdict(config)[key]), asdict(config)[key]
        if key == "history":  # JSON keeps the tuple as a list; a run from before the flag read one frame
            old, new = tuple(saved.get(key, ())), tuple(new)
        if key == "depth_weights" and old is not None and new is not None:
            return _resolved(old) == _resolved(new)
        return bool(old == new)

    changed = [key for key in RESUME_KEEPS if not same(key)]
    # the replay's targets are n-step returns: another n would mix two kinds of target in one buffer
    n_step = saved.get("rainbow", {}).get("n_step", N_STEP_BEFORE_THE_FLAG)
    if n_step != config.rainbow.n_step:
        changed.append("n_step")
    if not changed and "course_config" in meta and meta["course_config"] != course_values(config.course):
        changed = ["course (its file's values have changed)"]
    if changed:
        def flag(key: str) -> str:
            value = saved.get(key)
            if key == "history":  # as --history takes it
                value = ",".join(str(v) for v in value) or "none"
            return f"--{key.replace('_', '-')} {value}"

        began = ", ".join([flag(k) for k in RESUME_KEEPS if k in saved] + [f"--n-step {n_step}"])
        raise ValueError(f"{checkpoint.parent} began with {began}; resuming it with another {changed[0]} would mix "
                         "two recipes in one run: give the same, or another --out for a new run")


def _resolved(weights: str) -> str:
    from monoavoid.registry import weights_path
    from monoavoid.weights_io import WeightsError

    try:
        return str(weights_path(weights).resolve())
    except WeightsError:  # a name that no longer resolves compares as written
        return weights


def train_policy(config: TrainPolicyConfig, progress: Callable[[str], None] | None = None) -> dict:
    from torch.utils.tensorboard import SummaryWriter

    torch.set_num_threads(1)
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stages = parse_schedule(config.penalty_schedule)
    inputs = check_policy_inputs(config.inputs) * (1 + len(config.history))  # the stacked vector's length
    checkpoint = out / "checkpoint.safetensors"
    _refuse_another_recipe(config, checkpoint)
    config = _as_the_network_began(config, checkpoint)
    agent = RainbowAgent(config.rainbow, inputs)
    state: dict[str, Any] = {"stage": 0, "stage_steps": 0, "env_steps": 0, "updates": 0, "episodes": 0,
                             "wall_s": 0.0, "best_score": list(NO_SCORE), "first_80_steps": None, "evaluations": []}
    if checkpoint.exists():
        tensors, meta = load_tensors(checkpoint, f"monoavoid train-policy --out {out}")
        agent.online.load_state_dict({k[7:]: v for k, v in tensors.items() if k.startswith("online.")})
        agent.target.load_state_dict({k[7:]: v for k, v in tensors.items() if k.startswith("target.")})
        if agent.ema is not None:
            ema = {k[4:]: v for k, v in tensors.items() if k.startswith("ema.")}
            if ema:
                agent.ema.load_state_dict(ema)
            else:  # a checkpoint from before the averaged copy
                agent.reset_ema()
        restore_optimizer(agent.optimizer, tensors, meta["optimizer"])
        agent.fuse_optimizer()
        for group in agent.optimizer.param_groups:  # the configured rate, not the saved one (train-policy --lr)
            group["lr"] = config.rainbow.learning_rate
        state = meta["state"]
        agent.updates = state["updates"]  # the target syncs keep their phase across a resume
        # checkpoints before selection_score
        state.setdefault("best_score", [state.pop("best_completion", -1.0), NO_SCORE[1]])
        log.info("resumed at %d env steps (stage %d)", state["env_steps"], state["stage"])
    elif config.init_weights:
        weights, _ = load_tensors(config.init_weights,
                                  "a policy .safetensors, e.g. src/monoavoid/weights/policy.safetensors")
        agent.online.load_state_dict(weights)
        agent.target.load_state_dict(weights)
        agent.reset_ema()
        log.info("starting from %s", config.init_weights)
    source = _DepthSource(config.depth, config.depth_weights, config.inputs, in_env=True)
    replay = PrioritizedReplay(config.replay_capacity, inputs, config.rainbow.priority_alpha, seed=config.seed)
    replay_path = out / "replay.npz"
    if checkpoint.exists() and replay_path.exists():
        replay.load(replay_path)
        log.info("replay buffer restored: %d transitions", len(replay))
    writer = SummaryWriter(str(out / "tensorboard"))
    gamma, n = config.rainbow.gamma, config.rainbow.n_step
    returns: deque[float] = deque(maxlen=50)
    completions: deque[bool] = deque(maxlen=50)

    def save(path: Path) -> None:
        opt_tensors, opt_meta = optimizer_tensors(agent.optimizer)
        tensors = {**{f"online.{k}": v for k, v in agent.online.state_dict().items()},
                   **{f"target.{k}": v for k, v in agent.target.state_dict().items()}, **opt_tensors}
        if agent.ema is not None:
            tensors.update({f"ema.{k}": v for k, v in agent.ema.state_dict().items()})
        if config.save_replay:
            # first: a kill between the two leaves a buffer up to checkpoint_every transitions newer than the
            # checkpoint (harmless: the resumed run samples those too; it is not bit-identical anyway)
            replay.save(replay_path)
        save_tensors(path, tensors, {"config": asdict(config), "course_config": course_config, "optimizer": opt_meta,
                                     "state": state})

    from monoavoid.sim.courses import course_values

    course_config = course_values(config.course)  # what a resume compares (an edited file is refused)
    total_steps = sum(steps for _, steps in stages)

    def beta(env_steps: int) -> float:
        """Importance-sampling exponent, annealed from priority_beta to 1 over the whole schedule."""
        start = config.rainbow.priority_beta
        return min(1.0, start + (1.0 - start) * env_steps / (total_steps if config.beta_over_schedule else 500_000))

    def budget_left() -> bool:
        return config.max_steps is None or state["env_steps"] < config.max_steps

    while state["stage"] < len(stages) and budget_left():
        penalty, stage_length = stages[state["stage"]]
        envs = gym.vector.AsyncVectorEnv([_make_env(penalty, config.depth, config.depth_weights, config.course)
                                          for _ in range(config.envs)],
                                         context="spawn",
                                         autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        obs, _ = envs.reset(seed=[config.seed * 100_000 + state["episodes"] + i for i in range(config.envs)])
        histories = _EnvHistories(config.history, config.envs)
        features = histories.push(source.features(obs))
        # pending (features, action, reward) per env for n-step
        windows: list[deque[tuple[np.ndarray, int, float]]] = [deque() for _ in range(config.envs)]
        episode_return = np.zeros(config.envs)
        start = time.perf_counter()
        try:
            while state["stage_steps"] < stage_length and budget_left():
                actions = agent.act(features, explore=True)
                envs.step_async(actions)
                # The updates of this step run while the workers step (they read the replay as of the last step).
                if len(replay) >= config.learning_starts and (state["env_steps"] + config.envs) % config.train_every \
                        < config.envs:
                    for _ in range(max(1, config.envs // config.train_every)):
                        stats = agent.learn(replay, beta=beta(state["env_steps"]))
                        state["updates"] += 1
                    if state["updates"] % 200 == 0:
                        writer.add_scalar("losses/loss", stats["loss"], state["env_steps"])
                        writer.add_scalar("charts/q_mean", stats["q_mean"], state["env_steps"])
                obs, rewards, terminated, truncated, infos = envs.step_wait()
                done = terminated | truncated
                # a finished episode's last frame, before its worker's history starts the next episode
                finals = {int(d): histories.finish(int(d), source.features(
                    {k: v[None] for k, v in infos["final_obs"][d].items()})[0])
                    for d in (np.flatnonzero(done) if "final_obs" in infos else ())}
                next_features = histories.push(source.features(obs))
                final = next_features.copy()
                for d, frame in finals.items():
                    final[d] = frame
                for i in range(config.envs):
                    windows[i].append((features[i], int(actions[i]), float(rewards[i])))
                    episode_return[i] += rewards[i]
                    if done[i]:
                        # Flush: returns to the episode's end; bootstrap only after a timeout (truncation).
                        pending = list(windows[i])
                        for j, (f0, a0, _) in enumerate(pending):
                            tail = pending[j:]
                            g = sum(gamma**k * r for k, (_, _, r) in enumerate(tail))
                            replay.add(f0, a0, g, 0.0 if terminated[i] else gamma ** len(tail), final[i])
                        windows[i].clear()
                        state["episodes"] += 1
                        returns.append(episode_return[i])
                        completions.append(_outcome(infos, i) == "completed")
                        episode_return[i] = 0.0
                    elif len(windows[i]) == n:
                        f0, a0, _ = windows[i][0]
                        g = sum(gamma**k * r for k, (_, _, r) in enumerate(windows[i]))
                        replay.add(f0, a0, g, gamma**n, next_features[i])
                        windows[i].popleft()
                features = next_features
                state["env_steps"] += config.envs
                state["stage_steps"] += config.envs
                if state["env_steps"] % 1000 < config.envs and returns:
                    writer.add_scalar("charts/episode_return", float(np.mean(returns)), state["env_steps"])
                    writer.add_scalar("charts/completion_rate", float(np.mean(completions)), state["env_steps"])
                if state["env_steps"] % config.eval_every < config.envs:
                    evaluation = greedy_evaluation(agent, config, penalty, config.eval_episodes, EVAL_SEED)
                    evaluation.update(env_steps=state["env_steps"], stage=state["stage"], penalty=penalty)
                    state["evaluations"].append(evaluation)
                    writer.add_scalar("eval/completion_rate", evaluation["completion_rate"], state["env_steps"])
                    if evaluation["completion_rate"] >= 0.8 and state["first_80_steps"] is None:
                        state["first_80_steps"] = state["env_steps"]
                    # Every evaluated network is kept (~0.75 MB each), so a later selection on more validation
                    # courses than the in-training evaluation can afford is possible (e.g. for episode length).
                    save_tensors(out / "snapshots" / f"steps_{state['env_steps']:07d}.safetensors",
                                 agent.online.state_dict(),
                                 {"config": asdict(config), "evaluation": evaluation, "penalty": penalty})
                    if agent.ema is not None:  # the average beside it, for the same later selection
                        save_tensors(out / "snapshots" / f"ema_steps_{state['env_steps']:07d}.safetensors",
                                     agent.ema.state_dict(), {"config": asdict(config), "penalty": penalty,
                                                              "ema_decay": config.rainbow.ema_decay})
                    if selection_score(evaluation) > tuple(state["best_score"]):
                        state["best_score"] = list(selection_score(evaluation))
                        save_tensors(out / f"best_stage{state['stage']}.safetensors", agent.online.state_dict(),
                                     {"config": asdict(config), "evaluation": evaluation, "penalty": penalty})
                    message = (
                        f"{state['env_steps']} steps, stage {state['stage']} (lambda {penalty:g}): greedy completion "
                        f"{evaluation['completion_rate']:.2f}, collision {evaluation['collision_rate']:.2f}, "
                        f"{state['env_steps'] / max(state['wall_s'] + time.perf_counter() - start, 1e-9):.0f} steps/s")
                    log.info(message)
                    if progress:
                        progress(message)
                if state["env_steps"] % config.checkpoint_every < config.envs:
                    state["wall_s"] += time.perf_counter() - start
                    start = time.perf_counter()
                    save(checkpoint)
        finally:
            envs.close()
        state["wall_s"] += time.perf_counter() - start
        if state["stage_steps"] < stage_length:  # stopped by max_steps: resume this stage later
            save(checkpoint)
            break
        best = out / f"best_stage{state['stage']}.safetensors"
        if best.exists():  # the next stage continues from this stage's best greedy policy, not its last
            weights, _ = load_tensors(best, f"monoavoid train-policy --out {out}")
            agent.online.load_state_dict(weights)
            agent.target.load_state_dict(weights)
            agent.reset_ema()
            # Adam's moments describe the last weights, not these (possibly much earlier) ones: start afresh
            if config.fresh_optimizer_per_stage:
                agent.reset_optimizer()
        state["stage"] += 1
        state["stage_steps"] = 0
        state["best_score"] = list(NO_SCORE)  # each stage keeps its own best
        save(checkpoint)
    writer.close()
    summary = {"config": asdict(config),
               **{k: state[k] for k in ("env_steps", "updates", "episodes", "wall_s", "first_80_steps", "stage")},
               "evaluations": state["evaluations"], "git_revision": git_revision()}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    return summary


def _training_record(state: dict) -> dict:
    """What every exported policy's sidecar says of the run it came from: its evaluations (the learning curve),
    steps, wall-clock, machine and revision."""
    import platform

    return {"training_evaluations": state["evaluations"], "training_env_steps_run": state["env_steps"],
            "training_wall_clock_s": state["wall_s"], "first_80_steps": state.get("first_80_steps"),
            "machine": f"{os.cpu_count()} cores {platform.processor() or platform.machine()}, "
                       f"torch {torch.__version__}",
            "git_revision": git_revision()}


def export_policy(run_dir: str | Path, stage: int, dest: str | Path, evaluation: dict | None = None) -> Path:
    """Copy the best greedy policy of curriculum `stage` of a run to `dest` with a sidecar: training config,
    the stage's penalty, the env steps it was selected at, every training evaluation (the learning curve),
    wall-clock, machine and git revision; `evaluation` (an `evaluate` summary) is recorded when given."""
    run_dir = Path(run_dir)
    how = f"monoavoid train-policy --out {run_dir}"
    tensors, best = load_tensors(run_dir / f"best_stage{stage}.safetensors", how)
    _, checkpoint = load_tensors(run_dir / "checkpoint.safetensors", how)
    state = checkpoint["state"]
    config = best["config"]
    sidecar = {
        "config": config, "depth": config["depth"], "penalty": best["penalty"], "stage": stage,
        "selected_at_env_steps": best["evaluation"]["env_steps"],
        "selection": f"greedy evaluation with the highest completion (then the shortest mean completed length) on "
                     f"{config['eval_episodes']} held-out seeds ({EVAL_SEED:,}+) within stage {stage}",
        "selection_evaluation": best["evaluation"], **_training_record(state),
    }
    if evaluation is not None:
        sidecar["evaluation"] = evaluation
    return save_tensors(dest, tensors, sidecar)


def export_snapshot(snapshot: str | Path, dest: str | Path, selection: dict | None = None,
                    evaluation: dict | None = None) -> Path:
    """Copy a kept snapshot (`snapshots/steps_*` or its averaged twin `ema_steps_*`, e.g. the one
    `monoavoid select-policy` chose) to `dest`, with a sidecar like `export_policy`'s plus the selection record."""
    snapshot = Path(snapshot)
    run_dir = snapshot.parent.parent
    how = f"monoavoid train-policy --out {run_dir}"
    tensors, meta = load_tensors(snapshot, how)
    _, checkpoint = load_tensors(run_dir / "checkpoint.safetensors", how)
    state = checkpoint["state"]
    config = meta["config"]
    sidecar = {
        "config": config, "depth": config["depth"], "penalty": meta["penalty"],
        "averaged": snapshot.name.startswith("ema_"), "ema_decay": meta.get("ema_decay"),
        "selected_at_env_steps": int(snapshot.stem.rsplit("_", 1)[1]), "snapshot": str(snapshot),
        "selection": selection, "snapshot_evaluation": meta.get("evaluation"), **_training_record(state),
    }
    if evaluation is not None:
        sidecar["evaluation"] = evaluation
    return save_tensors(dest, tensors, sidecar)
