"""Side by side: tianshou's RainbowDQN and monoavoid's lean Rainbow on the same course, network and settings.

DESIGN.md names tianshou's RainbowDQN as the default unless a lean implementation learns as well and is clearly
faster. This runs both with the paper's network (monoavoid.policy.network.RainbowNet, noisy on while collecting),
C51 on [-25, 35] with 51 atoms, n-step 3, gamma 0.99, Adam 5e-4, batch 64, prioritised replay (alpha 0.5,
beta 0.4), target sync every 2000 updates, one update per 2 env steps, 2 spawned env workers, true depth, lambda 20;
and after every `--eval-every` env steps the same greedy evaluation (noise off, the same held-out course seeds).
Training wall-clock excludes those evaluations.

    make tianshou-comparison         # creates .venv-tianshou (tianshou 2.1.0 beside torch 2.13 CPU) and runs this
    .venv-tianshou/bin/python benchmarks/tianshou_comparison.py --steps 40000 --json out/tianshou_comparison.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

PENALTY = 20.0


class FeatureObservation(gym.ObservationWrapper):
    """The policy's 160-vector from true depth + kinematics, as a Box observation (what tianshou's buffer stores)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = gym.spaces.Box(-5.0, 5.0, (160,), np.float32)

    def observation(self, observation: dict) -> np.ndarray:
        from monoavoid.features import feature_vector

        return feature_vector(observation["depth"], observation["kinematics"])

    # tianshou's buffer pads an info key missing on some steps (the end-of-episode ones) with None, and its NaN
    # guard then refuses the buffer: keep the same keys on every step.
    @staticmethod
    def _info(info: dict) -> dict:
        return {"x_m": info["x_m"], "outcome": info.get("outcome", "flying")}

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated, truncated, self._info(info)

    def reset(self, **kwargs):
        obs, info = super().reset(**kwargs)
        return obs, self._info(info)


def make_env() -> gym.Env:
    import monoavoid  # noqa: F401 - GL backend in the worker
    from monoavoid.sim.env import StreetCourseEnv

    return FeatureObservation(StreetCourseEnv(action_mode="discrete", collision_penalty=PENALTY))


class TianshouModel(torch.nn.Module):
    """tianshou's model protocol, (obs, state, info) -> (atom probabilities [B, A, atoms], state), around the
    paper's network. Fresh acting noise on every call while collecting (tianshou's RainbowDQN resamples only
    its own NoisyLinear class before each update, so the update's noise is resampled here too)."""

    def __init__(self, atoms: int) -> None:
        super().__init__()
        from monoavoid.policy.network import RainbowNet

        self.net = RainbowNet(atoms=atoms)

    def forward(self, obs, state=None, info=None):
        obs = torch.as_tensor(obs, dtype=torch.float32)
        self.net.reset_noise()
        return self.net(obs), state


def greedy(net_state: dict, steps: int, eval_episodes: int, envs: int) -> dict:
    from monoavoid.policy.agent import RainbowAgent
    from monoavoid.policy.training import EVAL_SEED, TrainPolicyConfig, greedy_evaluation

    agent = RainbowAgent()
    agent.online.load_state_dict(net_state)
    evaluation = greedy_evaluation(agent, TrainPolicyConfig(depth="true", envs=envs), PENALTY, eval_episodes, EVAL_SEED)
    return {**evaluation, "env_steps": steps}


def run_tianshou(steps: int, eval_every: int, eval_episodes: int, envs: int, seed: int) -> dict:
    from tianshou.algorithm import RainbowDQN
    from tianshou.algorithm.modelfree.c51 import C51Policy
    from tianshou.algorithm.optim import AdamOptimizerFactory
    from tianshou.data import Collector, CollectStats, PrioritizedVectorReplayBuffer
    from tianshou.env import SubprocVectorEnv
    from tianshou.trainer import OffPolicyTrainerParams

    from monoavoid.policy.agent import RainbowConfig

    cfg = RainbowConfig()
    torch.manual_seed(seed)
    np.random.seed(seed)
    train_envs = SubprocVectorEnv([make_env for _ in range(envs)], context="spawn")
    train_envs.seed([seed * 100_000 + i for i in range(envs)])
    model = TianshouModel(cfg.atoms)
    probe = gym.spaces.Discrete(4)
    policy = C51Policy(model=model, action_space=probe, num_atoms=cfg.atoms, v_min=cfg.v_min, v_max=cfg.v_max)
    algorithm = RainbowDQN(policy=policy, optim=AdamOptimizerFactory(lr=cfg.learning_rate, eps=1.5e-4), gamma=cfg.gamma,
                           n_step_return_horizon=cfg.n_step, target_update_freq=cfg.target_update_steps)
    buffer = PrioritizedVectorReplayBuffer(200_000, buffer_num=envs, alpha=cfg.priority_alpha, beta=cfg.priority_beta)
    collector = Collector[CollectStats](algorithm, train_envs, buffer, exploration_noise=True)
    collector.reset()
    start = time.perf_counter()
    collector.collect(n_step=2000)  # learning_starts, as in monoavoid's trainer
    evaluations, eval_seconds = [], 0.0
    next_eval = eval_every

    def training_fn(epoch: int, env_step: int) -> None:
        nonlocal next_eval, eval_seconds
        buffer.set_beta(min(1.0, cfg.priority_beta + 0.6 * env_step / 500_000))
        if env_step + 2000 >= next_eval:
            t0 = time.perf_counter()
            evaluations.append(greedy(model.net.state_dict(), env_step + 2000, eval_episodes, envs))
            print("tianshou", evaluations[-1], flush=True)
            eval_seconds += time.perf_counter() - t0
            next_eval += eval_every

    algorithm.run_training(OffPolicyTrainerParams(
        training_collector=collector, max_epochs=1, epoch_num_steps=steps - 2000, collection_step_num_env_steps=envs,
        update_step_num_gradient_steps_per_sample=0.5, batch_size=cfg.batch_size, training_fn=training_fn,
        test_collector=None, show_progress=False, verbose=False))
    wall = time.perf_counter() - start - eval_seconds
    if not evaluations or evaluations[-1]["env_steps"] < steps:
        evaluations.append(greedy(model.net.state_dict(), steps, eval_episodes, envs))
    train_envs.close()
    return {"implementation": "tianshou 2.1.0 RainbowDQN", "env_steps": steps, "train_wall_s": wall,
            "env_steps_per_s": steps / wall, "evaluations": evaluations}


def run_monoavoid(steps: int, eval_every: int, eval_episodes: int, envs: int, seed: int, out: Path) -> dict:
    from monoavoid.policy.training import TrainPolicyConfig, train_policy

    config = TrainPolicyConfig(depth="true", penalty_schedule=f"{PENALTY:g}:{steps}", out_dir=str(out), envs=envs,
                               seed=seed, eval_every=eval_every, eval_episodes=eval_episodes, save_replay=False,
                               checkpoint_every=10 ** 9)
    start = time.perf_counter()
    summary = train_policy(config)
    # train_policy's wall_s includes its greedy evaluations (tianshou's figure leaves them out), so this
    # rate understates ours.
    return {"implementation": "monoavoid lean Rainbow", "env_steps": summary["env_steps"],
            "train_wall_s": summary["wall_s"], "total_wall_s": time.perf_counter() - start,
            "env_steps_per_s": summary["env_steps"] / summary["wall_s"],
            "evaluations": summary["evaluations"]}


if __name__ == "__main__":  # spawned env workers re-import this module
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=40_000)
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--envs", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", choices=["tianshou", "monoavoid"])
    parser.add_argument("--json", default="out/tianshou_comparison.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    os.environ.setdefault("MUJOCO_GL", "egl")
    results = {}
    if args.only != "monoavoid":
        results["tianshou"] = run_tianshou(args.steps, args.eval_every, args.eval_episodes, args.envs, args.seed)
    if args.only != "tianshou":
        results["monoavoid"] = run_monoavoid(args.steps, args.eval_every, args.eval_episodes, args.envs, args.seed,
                                             Path("runs/tianshou_comparison_monoavoid"))
    from monoavoid.system.benchmark import machine_info

    results["machine"] = machine_info(False)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(results, indent=2))
    print(json.dumps({k: {kk: vv for kk, vv in v.items() if kk != "evaluations"} if isinstance(v, dict) else v
                      for k, v in results.items()}, indent=2))
