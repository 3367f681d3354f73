"""`monoavoid evaluate-suite`: fly one system on every course of the distribution-shift suite, on the same course
seeds (paired), through `evaluate` (so each course is resumable and writes the evaluation contract's JSON), then a
Markdown table and a plot of completion, collision and out of bounds per course, with each course's change
against the paper's course on the same seeds.

The suite's seeds (SUITE_SEED + i) are used by no training run and by no other table.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from monoavoid.sim.courses import SUITE, course_path, load_course
from monoavoid.system.evaluation import EvaluateConfig, evaluate, json_text, read_rows, settings_mismatch
from monoavoid.system.systems import SYSTEMS, SystemConfig
from monoavoid.system.workers import check_backend
from monoavoid.weights_io import atomic_write_text, git_revision

log = logging.getLogger(__name__)
SUITE_SEED = 30_000_000
"""First course seed of the suite, met by no other range: the policy trains on seed * 100,000 + episode (sweep
seeds 0-2) and evaluates on 5,000,000+, select-policy 5,500,000+, the collision data 0-7,999, Table 6 10,000+,
the depth tests 1,000,000+, the collision tests 3,000,000+, hybrid validation 7,000,000+, train-safety
20,000,000+, the family depth data 40,000,000+."""


@dataclass(frozen=True)
class SuiteConfig:
    system: SystemConfig
    episodes: int = 200
    seed: int = SUITE_SEED
    workers: int = 2
    out_dir: str = "out/suite"
    courses: tuple[str, ...] = SUITE
    """Course names or .toml files; the first is the reference the others are compared with (the paper's)."""
    backend: str = "local"
    address: str | None = None
    """Where the workers run (EvaluateConfig's backend and address)."""
    reuse: tuple[str, ...] = ()
    """[DIR:]SYSTEM: other systems' suite outputs (DIR defaults to `out_dir`) whose episodes with no hand-over are
    taken on each course they flew (`EvaluateConfig.reuse`)."""

    def __post_init__(self) -> None:
        check_backend(self.backend, self.address)
        if not self.courses:
            raise ValueError("courses must name at least one course")
        for course in self.courses:
            course_path(course)  # a missing course is refused before anything flies
        for item in self.reuse:
            if item.rpartition(":")[2] not in SYSTEMS:
                raise ValueError(f"--reuse {item}: name a system's suite output as [DIR:]SYSTEM, SYSTEM one of "
                                 f"{', '.join(SYSTEMS)}")


def _stem(course: str) -> str:
    return Path(course).stem


def _reuse_paths(config: SuiteConfig, course_name: str) -> list[Path]:
    """The CSVs `config.reuse` names for one course ([DIR:]SYSTEM -> DIR/SYSTEM_COURSE.csv)."""
    paths = []
    for item in config.reuse:
        folder, _, system = item.rpartition(":")
        paths.append(Path(folder or config.out_dir) / f"{system}_{course_name}.csv")
    return paths


def _outcomes(csv_path: Path, seeds: set[int] | None = None) -> dict[int, str]:
    """Seed -> outcome of the whole rows of an evaluation CSV (a half-written line from a live or killed run is
    left out), of `seeds` only when given."""
    return {seed: row["outcome"] for seed, row in read_rows(csv_path, seeds).items()}


def paired_change(reference: dict[int, str], shifted: dict[int, str],
                  outcome: str = "completed") -> tuple[float, float]:
    """Change of the `outcome` rate from the reference course to a shifted one over the seeds both flew, and its
    standard error from the paired per-seed differences."""
    seeds = sorted(reference.keys() & shifted.keys())
    diff = np.array([(shifted[s] == outcome) - (reference[s] == outcome) for s in seeds], float)
    se = float(diff.std(ddof=1) / math.sqrt(len(diff))) if len(diff) > 1 else float("nan")
    return float(diff.mean()), se


def suite_table(system: str, summaries: dict[str, dict], changes: dict[str, tuple[float, float]]) -> str:
    def pct(value: float | None) -> str:
        return "-" if value is None else f"{100 * value:.1f} %"

    reference = next(iter(summaries))
    lines = [f"| course ({system}) | episodes | completion | change vs {reference} | collision | out of bounds | "
             "timeout | completed length | depth CNN error (m) |", "|---|---|---|---|---|---|---|---|---|"]
    for name, s in summaries.items():
        change, se = changes.get(name, (0.0, 0.0))
        length = s["episode_length_mean"]
        lines.append(f"| {name} | {s['episodes']} | {pct(s['completion_rate'])} | "
                     f"{'reference' if name == next(iter(summaries)) else f'{100 * change:+.1f} +- {100 * se:.1f}'} | "
                     f"{pct(s['collision_rate'])} | {pct(s['out_of_bounds_rate'])} | {pct(s['timeout_rate'])} | "
                     f"{'-' if length is None else f'{length:.1f}'} | {_metres(s.get('depth_mae_m'))} |")
    return "\n".join(lines)


def _metres(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def plot_suite(system: str, summaries: dict[str, dict], path: Path) -> Path:
    from monoavoid.figures import pyplot, save_figure

    plt = pyplot()
    names = list(summaries)
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(names)), 3.6))
    for k, (key, label, colour) in enumerate((("completion_rate", "completion", "tab:green"),
                                              ("collision_rate", "collision", "tab:red"),
                                              ("out_of_bounds_rate", "out of bounds", "tab:orange"))):
        ax.bar(x + (k - 1) * 0.27, [100 * summaries[n][key] for n in names], 0.27, label=label, color=colour)
    ax.set_xticks(x, names, rotation=20)
    ax.set_ylabel("% of courses")
    ax.set_ylim(0, 100)
    ax.set_title(f"{system}: the distribution-shift suite ({summaries[names[0]]['episodes']} courses each)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))  # beside the axes: bars reach 100 %
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def evaluate_suite(config: SuiteConfig, progress: Callable[[str], None] | None = None) -> dict:
    """Evaluate every course (resuming each from its CSV); write NAME_suite.{md,png,json}; return the summary."""
    out = Path(config.out_dir)
    system = config.system.system
    summaries: dict[str, dict] = {}
    outcomes: dict[str, dict[int, str]] = {}
    for course in config.courses:
        name = _stem(course)
        if progress:
            progress(f"{system} on {name}: {config.episodes} courses from seed {config.seed}")
        stem = out / f"{system}_{name}"
        sources = _reuse_paths(config, name)
        for missing in (p for p in sources if not p.exists()):
            log.warning("--reuse: no %s; the episodes it would give on %s are flown", missing, name)
        reuse = tuple(str(p) for p in sources if p.exists())
        summaries[name] = evaluate(EvaluateConfig(system=replace(config.system, course=course),
                                                  episodes=config.episodes, seed=config.seed, workers=config.workers,
                                                  csv_path=str(stem.with_suffix(".csv")), backend=config.backend,
                                                  address=config.address, reuse=reuse), stem.with_suffix(".json"))
        outcomes[name] = _outcomes(stem.with_suffix(".csv"), {config.seed + i for i in range(config.episodes)})
    for name, summary in _earlier_courses(config, set(summaries)).items():
        if progress:
            progress(f"{system} on {name}: kept from an earlier evaluate-suite into {out}")
        summaries[name] = summary
        outcomes[name] = _outcomes(out / f"{system}_{name}.csv", {config.seed + i for i in range(config.episodes)})
    reference = _stem(config.courses[0])
    # the reference first, then the suite's courses in table order (kept or flown), then other course files
    order = [reference] + [c for c in SUITE if c in summaries and c != reference] + \
        [c for c in summaries if c not in SUITE and c != reference]
    summaries = {name: summaries[name] for name in order}
    changes = {name: paired_change(outcomes[reference], outcomes[name]) for name in summaries}
    table = suite_table(system, summaries, changes)
    atomic_write_text(out / f"{system}_suite.md", table + "\n")
    plot = plot_suite(system, summaries, out / f"{system}_suite.png")
    result = {"system": system, "system_config": asdict(config.system), "episodes": config.episodes,
              "seed": config.seed, "courses": list(summaries), "git_revision": git_revision(),
              "table": table, "plot": str(plot),
              "per_course": {name: _course_figures(summaries[name], changes[name]) for name in summaries}}
    atomic_write_text(out / f"{system}_suite.json", json_text(result))
    return result


def _earlier_courses(config: SuiteConfig, flown: set[str]) -> dict[str, dict]:
    """Suite courses this invocation did not fly whose rows an earlier invocation left in the same folder, flown
    with what this one flies (the same resolved settings and weights files, course and first seed, as a resume
    checks them) and as many courses a course: the table and plot keep them (before, an invocation for a few
    courses rewrote them with those courses only)."""
    out, system = Path(config.out_dir), config.system.system
    kept = {}
    for name in SUITE:
        summary_path, csv_path = out / f"{system}_{name}.json", out / f"{system}_{name}.csv"
        settings_path = csv_path.with_name(csv_path.name + ".settings.json")
        if name in flown or not all(p.exists() for p in (summary_path, csv_path, settings_path)):
            continue
        try:
            summary, saved = json.loads(summary_path.read_text()), json.loads(settings_path.read_text())
            problem = settings_mismatch(csv_path, saved, EvaluateConfig(
                system=replace(config.system, course=name), episodes=config.episodes, seed=config.seed))
        except (json.JSONDecodeError, KeyError) as error:
            problem = f"{summary_path} or {settings_path} is unreadable ({error})"
        if problem is None and summary.get("episodes") != config.episodes:
            problem = f"{summary_path} holds {summary.get('episodes')} courses, not {config.episodes}"
        if problem is None:
            kept[name] = summary
        else:
            log.warning("left out of the suite table: %s", problem)
    return kept


def _course_figures(summary: dict, change: tuple[float, float]) -> dict:
    """One course's line of the suite JSON: the contract's rates, and the paired change against the reference."""
    keys = ("completion_rate", "collision_rate", "out_of_bounds_rate", "timeout_rate", "episode_length_mean",
            "contingency_activation_rate", "wall_clock_s")
    return ({k: summary[k] for k in keys} | {"depth_mae_m": summary.get("depth_mae_m"),
                                             "reused_episodes": summary.get("reused_episodes", 0),
                                             "completion_change_vs_reference": change[0],
                                             "completion_change_se": change[1]})


@dataclass(frozen=True)
class SuiteRun:
    """One system's finished (or partial) `evaluate-suite` output: `label` in the table, `out_dir` and `system`
    name its files (OUT/SYSTEM_COURSE.csv)."""

    label: str
    out_dir: str
    system: str

    @classmethod
    def parse(cls, text: str) -> SuiteRun:
        """"LABEL=DIR:SYSTEM" or "DIR:SYSTEM" (label: the system)."""
        label, _, rest = text.rpartition("=")
        folder, sep, system = rest.rpartition(":")
        if not sep or not folder or not system:
            raise ValueError(f"suite run {text!r}: expected [LABEL=]DIR:SYSTEM, e.g. out/suite:hybrid-expert")
        return cls(label or system, folder, system)

    def outcomes(self, course: str) -> dict[int, str] | None:
        path = Path(self.out_dir) / f"{self.system}_{_stem(course)}.csv"
        return _outcomes(path) if path.exists() else None


def compare_suites(runs: list[SuiteRun], courses: tuple[str, ...] = SUITE,
                   versus: tuple[str, str] | None = None) -> str:
    """A Markdown table, a row per course and a column per run (completion / collision / out of bounds, and over
    how many courses), every column of a row over the same seeds: those every run that flew the course flew (so a
    partial run does not compare its easy first courses with another's whole set); with `versus` = (A, B) the
    paired change A - B of the completion rate over those seeds, with its standard error. Courses a run has not
    flown show "-"."""
    labels = [run.label for run in runs]
    repeated = sorted({label for label in labels if labels.count(label) > 1})
    if repeated:  # one label, two columns: the table is keyed by label and would show one run twice
        raise ValueError(f"two runs are labelled {repeated[0]!r}: name them, e.g. A={runs[0].out_dir}:"
                         f"{runs[0].system} B=OTHER_DIR:{runs[0].system}")
    for course in courses:
        load_course(course)  # a typo is an error naming the shipped courses, not a row of "-"
    by_label = {run.label: run for run in runs}
    if versus is not None and not set(versus) <= set(by_label):
        raise ValueError(f"--versus {versus[0]} {versus[1]}: both must be labels of the runs ({sorted(by_label)})")
    head = "| course | " + " | ".join(f"{run.label}: completion / collision / OOB (n)" for run in runs)
    head += f" | {versus[0]} - {versus[1]}, completion (paired) |" if versus else " |"
    lines = [head, "|---|" + "---|" * (len(runs) + (1 if versus else 0))]
    for course in courses:
        cells = []
        table = {run.label: o for run in runs if (o := run.outcomes(course))}
        shared = set.intersection(*(set(o) for o in table.values())) if table else set()
        for run in runs:
            if run.label not in table or not shared:
                cells.append("-")
                continue
            values = [table[run.label][s] for s in shared]
            n = len(values)
            cells.append(f"{100 * values.count('completed') / n:.1f} / {100 * values.count('collision') / n:.1f} / "
                         f"{100 * values.count('out_of_bounds') / n:.1f} % ({n})")
        if versus:
            if versus[0] in table and versus[1] in table and shared:
                change, se = paired_change({s: table[versus[1]][s] for s in shared},
                                           {s: table[versus[0]][s] for s in shared})
                cells.append(f"{100 * change:+.1f} +- {100 * se:.1f}")
            else:
                cells.append("-")
        lines.append(f"| {_stem(course)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
