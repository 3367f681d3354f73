"""Kill `evaluate`, `collect-collision` and `collect-depth` at random moments (the parent, or one of its worker
processes, with SIGKILL), resume each time with the same command, and check the result against an uninterrupted
run: no record lost, none duplicated, the data identical.

    python benchmarks/robustness.py --kills 10 --json out/robustness.json

Each target is small (true depth, scripted pilots) so that a kill lands anywhere in its life: start-up, mid-
episode, mid-shard, between writes. The random moments come from `--seed`; the figures it prints are the
catalogue's (docs/reliability.md).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

COMMANDS = {
    "evaluate": ["evaluate", "--system", "expert-only", "--depth", "true", "--episodes", "60", "--seed", "500",
                 "--workers", "2", "--csv", "{out}/rows.csv", "--json", "{out}/summary.json"],
    "collect-collision": ["collect-collision", "--pilot", "straight", "--depth", "true", "--episodes", "80",
                          "--seed", "600", "--workers", "2", "--out", "{out}"],
    "collect-depth": ["collect-depth", "--frames", "1000", "--seed", "700", "--out", "{out}"],
}
HAS_WORKERS = {"evaluate": True, "collect-collision": True, "collect-depth": False}


def _command(target: str, out: Path) -> list[str]:
    return [sys.executable, "-m", "monoavoid.cli", *[a.replace("{out}", str(out)) for a in COMMANDS[target]]]


def _workers_of(pid: int) -> list[int]:
    """Spawned worker processes of `pid` (not multiprocessing's resource tracker)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid and "spawn_main" in cmdline and "resource_tracker" not in cmdline:
            found.append(int(entry.name))
    return found


def _run(target: str, out: Path, kill_after_s: float | None, kill_worker: bool) -> str:
    """Run once; kill at `kill_after_s` (the parent, or one worker). Returns what happened."""
    process = subprocess.Popen(_command(target, out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               start_new_session=True)
    if kill_after_s is None:
        _, err = process.communicate(timeout=900)
        if process.returncode != 0:
            raise RuntimeError(f"{target} failed: {err.decode()[-2000:]}")
        return "completed"
    if kill_worker:
        # Wait for the workers to exist (the parent checks its settings and weights first), then kill one
        # `kill_after_s` later: mid-episode or mid-shard, or between two.
        deadline = time.monotonic() + 60
        while not _workers_of(process.pid) and process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
    try:
        process.wait(timeout=kill_after_s)
        return "finished before the kill"
    except subprocess.TimeoutExpired:
        pass
    if kill_worker:
        workers = _workers_of(process.pid)
        if workers:
            os.kill(workers[0], signal.SIGKILL)
            _, err = process.communicate(timeout=900)  # the parent must recover by itself and finish
            if process.returncode != 0:
                raise RuntimeError(f"{target} did not survive a worker kill: {err.decode()[-2000:]}")
            return "worker killed, run finished"
    os.killpg(process.pid, signal.SIGKILL)  # the parent and everything it started
    process.wait()
    return "parent killed"


def _result(target: str, out: Path) -> dict:
    """What a run made, in comparable form, and its record counts."""
    if target == "evaluate":
        with open(out / "rows.csv", newline="") as handle:
            rows = [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(handle)]
        seeds = [int(r["seed"]) for r in rows]
        return {"records": len(rows), "duplicates": len(seeds) - len(set(seeds)),
                "data": sorted(rows, key=lambda r: int(r["seed"]))}
    if target == "collect-collision":
        from monoavoid.safety.data import load_collision_data

        data = load_collision_data(out)
        episodes = np.unique(data.episode)
        return {"records": data.episodes, "duplicates": int(len(data.outcomes) - len(episodes)),
                "data": (data.features, data.actions, data.episode, data.step, data.track_half_width,
                         sorted(data.outcomes.items()))}
    from monoavoid.perception.collection import load_depth_dataset

    depth = load_depth_dataset(out)
    keys = list(zip(depth.course_seed.tolist(), depth.steps.tolist(), strict=True))
    return {"records": len(depth), "duplicates": len(keys) - len(set(keys)),
            "data": (depth.images, depth.depth, depth.course_seed, depth.steps)}


def _same(a: object, b: object) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.shape == b.shape and bool(np.array_equal(a, b))
    if isinstance(a, (tuple, list)):
        return isinstance(b, (tuple, list)) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def check(target: str, kills: int, rng: np.random.Generator, root: Path) -> dict:
    reference = root / f"{target}_reference"
    start = time.perf_counter()
    _run(target, reference, None, False)
    reference_s = time.perf_counter() - start
    expected = _result(target, reference)
    interrupted = root / f"{target}_interrupted"
    events = []
    for _ in range(kills):
        # Within the first seconds of each run (start-up ~3 s, then work; a worker kill counts from the moment the
        # workers exist), so that most kills land while work is left: the resumed runs grow shorter as data fill up.
        kill_after = float(rng.uniform(1.0, 9.0))
        worker = HAS_WORKERS[target] and bool(rng.random() < 0.5)
        events.append({"after_s": round(kill_after, 2), "aimed_at": "worker" if worker else "parent",
                       "what": _run(target, interrupted, kill_after, worker)})
    _run(target, interrupted, None, False)  # the final resume, to completion
    got = _result(target, interrupted)
    landed = sum(event["what"] != "finished before the kill" for event in events)
    return {"kills": events, "kills_landed": landed, "reference_s": round(reference_s, 1),
            "records_expected": expected["records"],
            "records": got["records"], "lost": max(0, expected["records"] - got["records"]),
            "duplicated": got["duplicates"], "identical": _same(got["data"], expected["data"])}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--kills", type=int, default=10, help="random kills per target")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random kill moments")
    parser.add_argument("--targets", nargs="+", choices=list(COMMANDS), default=list(COMMANDS))
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    results = {}
    with tempfile.TemporaryDirectory(prefix="monoavoid_robustness_") as root:
        for target in args.targets:
            results[target] = check(target, args.kills, rng, Path(root))
            r = results[target]
            print(f"{target}: {r['kills_landed']} of {len(r['kills'])} kills landed, "
                  f"{r['records']}/{r['records_expected']} records, "
                  f"lost {r['lost']}, duplicated {r['duplicated']}, identical {r['identical']}", flush=True)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=2))
    ok = all(r["lost"] == 0 and r["duplicated"] == 0 and r["identical"] for r in results.values())
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
