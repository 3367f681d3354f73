"""One Rainbow gradient update (`RainbowAgent.learn`), median ms, as shipped against the per-tensor path it replaced
(Adam's for-loop over tensors, a Python loop for the averaged copy, clipping tensor by tensor), interleaved
update by update so that a shared machine's noise falls on both alike. One thread, the course-family network
(162 inputs), a replay of 20k random transitions."""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from monoavoid.features import check_policy_inputs
from monoavoid.policy.agent import RainbowAgent, RainbowConfig
from monoavoid.policy.replay import PrioritizedReplay
from monoavoid.system.benchmark import machine_info


class PerTensorAgent(RainbowAgent):
    """The update as it was until 2026-12-22, for comparison only."""

    def fuse_optimizer(self) -> None:
        for group in self.optimizer.param_groups:
            group["foreach"], group["fused"] = False, None

    @torch.no_grad()
    def update_ema(self) -> None:
        if self.ema is None:
            return
        decay = self.config.ema_decay
        for averaged, online in zip(self.ema.parameters(), self.online.parameters(), strict=True):
            averaged.mul_(decay).add_(online, alpha=1 - decay)


def filled_replay(inputs: int, transitions: int, seed: int) -> PrioritizedReplay:
    rng = np.random.default_rng(seed)
    replay = PrioritizedReplay(200_000, inputs, 0.5, seed=seed)
    for _ in range(transitions):
        replay.add(rng.normal(size=inputs).astype(np.float32), int(rng.integers(4)), float(rng.normal()), 0.97,
                   rng.normal(size=inputs).astype(np.float32))
    return replay


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--updates", type=int, default=500)
    args = parser.parse_args()
    torch.set_num_threads(1)
    inputs = check_policy_inputs("track")
    agents = {"shipped": RainbowAgent(RainbowConfig(v_min=-25.0), inputs),
              "per_tensor": PerTensorAgent(RainbowConfig(v_min=-25.0), inputs)}
    replays = {name: filled_replay(inputs, 20_000, seed=0) for name in agents}
    times: dict[str, list[float]] = {name: [] for name in agents}
    for i in range(args.updates + 20):
        for name, agent in agents.items():
            start = time.perf_counter()
            agent.learn(replays[name], beta=0.5)
            if i >= 20:  # warm-up
                times[name].append(time.perf_counter() - start)
    medians = {name: statistics.median(t) * 1e3 for name, t in times.items()}
    print(json.dumps({"machine": machine_info(False), "updates": args.updates,
                      "update_ms_median": medians, "ratio_per_tensor_to_shipped":
                      medians["per_tensor"] / medians["shipped"]}, indent=2))
