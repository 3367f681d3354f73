"""Rainbow training throughput (env steps/s including gradient updates), median of repeated runs."""

from __future__ import annotations

import argparse
import json
import statistics

from monoavoid.system.benchmark import machine_info, run_training_benchmark

if __name__ == "__main__":  # spawned env workers re-import this module
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--depth", choices=["true", "estimated"], default="estimated")
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    runs = [run_training_benchmark(args.depth, args.steps) for _ in range(args.repeats)]
    key = f"train_{args.depth}_env_steps_per_s"
    print(json.dumps({"machine": machine_info(False), "runs": [r[key] for r in runs],
                      "median_env_steps_per_s": statistics.median(r[key] for r in runs)}, indent=2))
