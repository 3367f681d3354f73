"""`evaluate --backend ray` against `--backend local` on this machine: episodes per second, whole command.

    python benchmarks/ray_throughput.py --system rl --episodes 40 --repeats 3 --json out/ray_throughput.json

Runs alternate (local, ray, local, ray, ...) on the same course seeds so that a busy machine slows both alike;
each run is the whole `monoavoid evaluate` command in a fresh process (Ray's start-up, a local Ray for every run,
included). Prints the median episodes/s of each backend and their ratio, and checks that both wrote the same
per-episode rows. Needs the extra: pip install 'monoavoid[ray]'.
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

COLUMNS = ("seed", "outcome", "steps", "nominal_steps", "final_x_m", "collision_with")


def _run(backend: str, args: argparse.Namespace, folder: Path, repeat: int) -> tuple[float, list[tuple]]:
    csv_path = folder / f"{backend}_{repeat}.csv"
    command = [sys.executable, "-m", "monoavoid.cli", "evaluate", "--system", args.system, "--episodes",
               str(args.episodes), "--seed", str(args.seed), "--workers", str(args.workers), "--backend", backend,
               "--csv", str(csv_path), "--json", str(csv_path.with_suffix(".json"))]
    start = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    with open(csv_path) as handle:
        rows = sorted(tuple(r[k] for k in COLUMNS) for r in csv.DictReader(handle))
    return wall, rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--system", default="rl")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--seed", type=int, default=8_000_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", help="write the figures here")
    args = parser.parse_args()
    walls: dict[str, list[float]] = {"local": [], "ray": []}
    rows: dict[str, list] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            for backend in ("local", "ray"):
                wall, rows[backend] = _run(backend, args, Path(tmp), repeat)
                walls[backend].append(wall)
                print(f"{backend:5s} run {repeat}: {wall:6.1f} s ({args.episodes / wall:.3f} episodes/s)")
    rate = {b: args.episodes / statistics.median(w) for b, w in walls.items()}
    result = {
        "system": args.system, "episodes": args.episodes, "workers": args.workers, "repeats": args.repeats,
        "wall_s": walls, "median_episodes_per_s": rate, "ray_over_local": rate["ray"] / rate["local"],
        "identical_rows": rows["local"] == rows["ray"],
        "machine": {"cpu": platform.processor() or platform.machine(), "python": platform.python_version()},
        "command": " ".join(sys.argv),
    }
    print(json.dumps({k: result[k] for k in ("median_episodes_per_s", "ray_over_local", "identical_rows")}, indent=2))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
