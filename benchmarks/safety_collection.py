"""Issue 19's collection figure: one round of `collect-collision --system S --counterfactual` (the hybrid flown
with its predictor, the censored steps labelled by counterfactual flights), timed on N episodes and projected to
1000; the share of env steps the counterfactuals cost. Both cores (2 workers).

    python benchmarks/safety_collection.py --system hybrid-expert --episodes 20 --course mix [--label-every 3]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from monoavoid.system.benchmark import machine_info
from monoavoid.system.collect_collision import CollectCollisionConfig, collect_collision

if __name__ == "__main__":  # spawned workers re-import this module
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--system", default="hybrid-expert", choices=["hybrid-expert", "hybrid-astar", "expert-only"])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=20_900_000, help="course seeds no other figure uses")
    parser.add_argument("--course", default="mix")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--label-every", type=int, default=1, help="counterfactuals on every k-th censored step")
    parser.add_argument("--json", help="write the figures here too")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        summary = collect_collision(CollectCollisionConfig(
            hybrid=args.system, counterfactual=True, label_every=args.label_every, episodes=args.episodes,
            seed=args.seed, out_dir=tmp, course=args.course, workers=args.workers,
            episodes_per_shard=max(1, args.episodes // 4)))
        wall = time.perf_counter() - start
        shards = sorted(Path(tmp).glob("*.npz"))
        cf_steps = sum(int(np.load(s)["cf_env_steps"].sum()) for s in shards)
    frames = summary["frames"]
    result = {"machine": machine_info(False), "system": args.system, "course": args.course,
              "episodes": args.episodes, "workers": args.workers, "label_every": args.label_every,
              "wall_s": wall, "frames": frames,
              "counterfactual_env_steps": cf_steps, "counterfactual_share": cf_steps / max(frames, 1),
              "projected_min_per_1000_episodes": wall * 1000 / args.episodes / 60}
    print(json.dumps(result, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
