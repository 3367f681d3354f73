"""`collect-depth --workers W [--backend ray]`: the depth CNN's courses flown on workers (`workers.run_tasks`),
the shards and manifest written by this process exactly as a one-at-a-time collection writes them
(perception/collection.py): the same frames, the same files, for any number of workers and either backend."""

from __future__ import annotations

from typing import Any

import numpy as np

from monoavoid.perception.collection import CollectConfig, collect_depth, fly_course
from monoavoid.sim.env import StreetCourseEnv
from monoavoid.system.workers import run_tasks

COURSES_PER_WORKER = 4
"""Courses each worker flies per batch: enough to keep it busy, few enough that little is flown beyond the target."""


def _build(config: CollectConfig) -> tuple[StreetCourseEnv, CollectConfig]:
    return StreetCourseEnv(course=config.course), config


def _fly(state: tuple[StreetCourseEnv, CollectConfig], course: int) -> dict[str, np.ndarray]:
    env, config = state
    return fly_course(env, config.seed + course, config)


class _OnWorkers:
    def __init__(self, config: CollectConfig, workers: int, backend: str, address: str | None) -> None:
        self.config, self.workers, self.backend, self.address = config, workers, backend, address

    def __call__(self, courses: list[int]) -> dict[int, dict[str, np.ndarray]]:
        flown: dict[int, dict[str, np.ndarray]] = {}
        failed: list[str] = []

        def done(course: int, kept: Any, error: str | None) -> None:
            if kept is None:
                failed.append(f"course {course}: {(error or '').strip().splitlines()[-1:]}")
            else:
                flown[course] = kept

        run_tasks(_build, (self.config,), _fly, courses, self.workers, done, self.backend, self.address)
        if failed:  # nothing of this batch is written: a rerun resumes from the last shard
            raise RuntimeError(f"{len(failed)} course(s) failed twice ({'; '.join(failed)}); rerun the same command "
                               "to resume")
        return flown


def collect_depth_parallel(config: CollectConfig, workers: int, backend: str = "local", address: str | None = None,
                           progress: Any = None) -> dict:
    """`collect_depth` with its courses flown on `workers` workers (one process per worker, or Ray actors)."""
    if workers == 1 and backend == "local":
        return collect_depth(config, progress)
    return collect_depth(config, progress, fly=_OnWorkers(config, workers, backend, address),
                         batch_courses=COURSES_PER_WORKER * workers)
