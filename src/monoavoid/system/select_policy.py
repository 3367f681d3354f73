"""`monoavoid select-policy`: choose a Rainbow policy among training runs' snapshots by greedy flights on
validation courses, not by the 20-course evaluations inside training. The rule is `SELECTION_RULE`; each
evaluation is an `evaluate` CSV under `out_dir` (resumable); `selection.json` and `selection.md` hold the table
of every candidate and the choice.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

from monoavoid.policy.training import selection_score
from monoavoid.system.evaluation import EvaluateConfig, evaluate
from monoavoid.system.systems import SystemConfig
from monoavoid.system.workers import check_backend
from monoavoid.weights_io import atomic_write_text, git_revision, load_tensors

SELECTION_SEED = 5_500_000
SELECTION_RULE = """Written before any test course is flown (docs/policy.md, "Selection"):
1. Candidates: per run, the `top` snapshots of highest in-training greedy completion (then shortest completed
   length), each with its averaged (EMA) twin where the run kept one.
2. Every candidate flies the same `episodes` validation courses of each course in `courses` (by default 50 of
   the paper's course and 50 of `mix`: 100 courses; course seeds 5,500,000+, used for nothing else: training
   evaluates on 5,000,000+, Table 3 tests on 10,000+).
3. The chosen one has the highest mean completion over those courses; ties go to the lower mean collision
   rate, then the shorter mean completed length."""


# The default policy on the 1000 Table 3 test courses: `policy_mix` since 2026-12-18 (README, Table 6's `rl`
# column; before, the paper-course `policy`: 84.6 % / 13.4 %, the bar policy_mix passed).
SHIPPED_TEST_COMPLETION = 0.989
SHIPPED_TEST_COLLISION = 0.011
SHIP_RULE = f"""Written before the test courses are flown (docs/policy.md, "Selection"): the chosen policy replaces
the default one (`registry.DEFAULT_POLICY`, `policy_mix`) only if, on the 1000 Table 3 test courses (course
seeds 10000+, estimated depth), its completion rate is above the default's {SHIPPED_TEST_COMPLETION:.1%} and its
collision rate is at most {SHIPPED_TEST_COLLISION:.1%}, each flown on the depth CNN it was trained on (the
default's: `depth_mix`), which ships with it (`system.systems.depth_weights_for`)."""


def ship_verdict(test_summary: dict) -> tuple[bool, str]:
    """Apply SHIP_RULE to an `evaluate` summary JSON of the chosen policy on the test courses."""
    protocol = (test_summary.get("system"), test_summary.get("course"), test_summary.get("episodes"),
                test_summary.get("seed"), test_summary.get("system_config", {}).get("depth"))
    if protocol != ("rl", "paper", 1000, 10000, "estimated"):
        return False, ("not the test protocol: system, course, episodes, first seed, depth = "
                       f"{protocol}, needs ('rl', 'paper', 1000, 10000, 'estimated')")
    completion, collision = test_summary["completion_rate"], test_summary["collision_rate"]
    ships = completion > SHIPPED_TEST_COMPLETION and collision <= SHIPPED_TEST_COLLISION
    # The system tested is the policy with the depth CNN it flew on (the shipped figures: on `depth`).
    depth = test_summary.get("system_config", {}).get("depth_weights") or "its training CNN"
    return ships, (f"completion {completion:.1%} (shipped {SHIPPED_TEST_COMPLETION:.1%}), collision {collision:.1%} "
                   f"(at most {SHIPPED_TEST_COLLISION:.1%}), flown on depth CNN {depth}: "
                   f"{'ships' if ships else 'does not ship'}")


@dataclass(frozen=True)
class SelectPolicyConfig:
    runs: tuple[str, ...]
    """train-policy output folders (each with snapshots/)."""
    courses: tuple[str, ...] = ("paper", "mix")
    episodes: int = 50
    """Per course: with the two default courses, 100 validation courses per candidate."""
    seed: int = SELECTION_SEED
    top: int = 2
    depth_weights: str | None = None
    """Depth CNN the candidates fly on (default: the one their training config names)."""
    out_dir: str = "out/select_policy"
    workers: int = 2
    backend: str = "local"
    address: str | None = None
    extra: tuple[str, ...] = field(default=())
    """More candidate weights files, flown beside the runs' (e.g. the shipped policy, for reference)."""

    def __post_init__(self) -> None:
        check_backend(self.backend, self.address)
        if not self.runs and not self.extra:
            raise ValueError("select-policy needs at least one --runs folder (a train-policy --out)")
        if self.episodes < 1 or self.top < 1:
            raise ValueError(f"--episodes and --top must be >= 1, got {self.episodes} and {self.top}")


def candidates(run_dir: str | Path, top: int) -> list[Path]:
    """The `top` raw snapshots of a run by in-training evaluation, each followed by its EMA twin if kept."""
    snapshots = Path(run_dir) / "snapshots"
    raw = sorted(snapshots.glob("steps_*.safetensors"))
    if not raw:
        raise FileNotFoundError(f"no snapshots in {snapshots}: is {run_dir} a train-policy --out folder?")
    scored = sorted(raw, key=lambda p: (selection_score(load_tensors(p, "train-policy")[1]["evaluation"]), p.name),
                    reverse=True)
    chosen: list[Path] = []
    for path in scored[:top]:
        chosen.append(path)
        twin = path.with_name("ema_" + path.name)
        if twin.exists():
            chosen.append(twin)
    return chosen


def rank_key(row: dict) -> tuple[float, float, float]:
    """Higher is better: mean completion, then lower mean collision, then shorter mean completed length."""
    length = row["length_mean"]
    return row["completion_mean"], -row["collision_mean"], -length if length is not None else -math.inf


def _label(path: Path) -> str:
    return f"{path.parent.parent.name}/{path.stem}" if path.parent.name == "snapshots" else path.stem


def select_policy(config: SelectPolicyConfig, progress=print) -> dict:
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [p for run in config.runs for p in candidates(run, config.top)] + [Path(p) for p in config.extra]
    rows = []
    for path in paths:
        sidecar = load_tensors(path, "a policy .safetensors")[1]
        depth_weights = config.depth_weights or sidecar.get("config", {}).get("depth_weights")
        per_course = {}
        for course in config.courses:
            # the depth it was trained on (candidates of a --depth true run fly on true depth)
            system = SystemConfig(system="rl", depth=sidecar.get("config", {}).get("depth", "estimated"),
                                  policy_weights=str(path),
                                  depth_weights=depth_weights, course=course)
            name = _label(path).replace("/", "_")
            summary = evaluate(EvaluateConfig(system=system, episodes=config.episodes, seed=config.seed,
                                              workers=config.workers, backend=config.backend,
                                              address=config.address),
                               json_path=out / f"{name}_{course}.json")
            per_course[course] = {k: summary[k] for k in ("completion_rate", "collision_rate", "out_of_bounds_rate",
                                                          "episode_length_mean")}
            progress(f"{_label(path)} on {course}: completion {summary['completion_rate']:.2f}, "
                     f"collision {summary['collision_rate']:.2f}")
        lengths = [c["episode_length_mean"] for c in per_course.values() if c["episode_length_mean"] is not None]
        rows.append({"weights": str(path), "label": _label(path), "depth_weights": depth_weights,
                     "courses": per_course,
                     "completion_mean": sum(c["completion_rate"] for c in per_course.values()) / len(per_course),
                     "collision_mean": sum(c["collision_rate"] for c in per_course.values()) / len(per_course),
                     # None unless every course has completions: short easy flights alone must not look short
                     "length_mean": sum(lengths) / len(lengths) if len(lengths) == len(per_course) else None})
    rows.sort(key=rank_key, reverse=True)
    result = {"config": asdict(config), "rule": SELECTION_RULE, "flown": flown(config),
              "chosen": rows[0]["weights"], "candidates": rows, "git_revision": git_revision()}
    atomic_write_text(out / "selection.json", json.dumps(result, indent=2))
    atomic_write_text(out / "selection.md", markdown_table(rows, config.courses))
    return result


def flown(config: SelectPolicyConfig) -> str:
    """The validation courses as flown: the rule's step 2 names its defaults, a run may choose others."""
    return (f"{config.episodes} validation courses of each of {', '.join(config.courses)} "
            f"(course seeds {config.seed:,}+), {len(config.courses) * config.episodes} a candidate")


def markdown_table(rows: list[dict], courses: tuple[str, ...]) -> str:
    columns = " | ".join(f"{c} completion / collision" for c in courses)
    head = f"| candidate | {columns} | mean completion | length |"
    lines = [head, "|" + "---|" * (len(courses) + 3)]
    for row in rows:
        cells = [f"{row['courses'][c]['completion_rate']:.0%} / {row['courses'][c]['collision_rate']:.0%}"
                 for c in courses]
        length = f"{row['length_mean']:.1f}" if row["length_mean"] is not None else "-"
        lines.append(f"| {row['label']} | " + " | ".join(cells) + f" | {row['completion_mean']:.1%} | {length} |")
    return "\n".join(lines) + "\n"
