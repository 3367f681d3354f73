"""`--backend ray`: the `workers.run_tasks` contract served by Ray actors, on this machine or on a cluster.

One actor per worker builds its state once (an env and a pilot) and serves many tasks; the driver (this process)
hands each actor one task at a time and calls `on_result` in completion order, so the callers (`evaluate`,
`collect-collision`, ...) write their CSV rows and shards exactly as with the local backend. The guarantees are
the local backend's (docs/ray.md):
- an actor whose `build` raises is a fatal WorkerStartupError with its message (every actor would fail so);
- a task whose actor raised, or died mid-task (its worker process killed, its node lost), runs once more on a
  fresh actor and is then reported as failed (`on_result(task, None, error)`), never dropped, never duplicated;
- actors that die before they are ready, MAX_STARTUP_DEATHS times in a row, end the run.

Ray is an optional extra (`pip install 'monoavoid[ray]'`); without it `--backend ray` says so and stops.
"""

from __future__ import annotations

import contextlib
import logging
import os
import traceback
from collections.abc import Callable, Hashable, Sequence
from typing import Any

from monoavoid.system.workers import POLL_S, TaskLedger, WorkerStartupError

log = logging.getLogger(__name__)
RAY_VERSION = "2.61.0"
"""The Ray release this backend is tested with (the `ray` extra pins it)."""


class RayMissingError(RuntimeError):
    """`--backend ray` without Ray installed."""


def import_ray() -> Any:
    """The `ray` module, or RayMissingError naming the extra that installs it."""
    try:
        import ray
    except ImportError:
        raise RayMissingError(f"--backend ray needs Ray: pip install 'monoavoid[ray]' (Ray {RAY_VERSION}); "
                              "or use --backend local") from None
    return ray


class _Worker:
    """A Ray actor's body: `build(*build_args)` once, then `serve(task)` many times. Failures come back as
    values (the driver tells a worker that cannot build from one that died by the message kind)."""

    def __init__(self, build: Callable[..., Any], build_args: tuple, work: Callable[[Any, Any], Any],
                 niceness: int = 0) -> None:
        import torch

        torch.set_num_threads(1)  # as the local workers: W single-threaded actors share the cores
        # Ray starts its workers at niceness 15: beside any other job on the machine they starve (measured here:
        # episodes 17x slower than the local backend's next to a training run). Take the driver's niceness where
        # the system allows it (as local workers inherit it); elsewhere Ray's stays.
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, niceness)
        self.build, self.build_args, self.work = build, build_args, work
        self.state: Any = None
        self.fatal: str | None = None
        try:
            self.state = build(*build_args)
        except BaseException as error:  # reported by ready(); this actor then serves nothing
            self.fatal = f"{type(error).__name__}: {error}\n{traceback.format_exc(limit=4)}"

    def ready(self) -> tuple[str, Any]:
        return ("fatal", self.fatal) if self.fatal is not None else ("ready", os.getpid())

    def serve(self, task: Any) -> tuple[str, Any]:
        if self.fatal is not None:  # its state could not be rebuilt after a failed task
            return ("fatal", self.fatal)
        try:
            return ("done", self.work(self.state, task))
        except Exception:  # the driver reruns the task once; this actor starts afresh for the next one
            error = traceback.format_exc(limit=3)
            try:
                self.state = self.build(*self.build_args)
            except BaseException as rebuild_error:
                self.fatal = f"{type(rebuild_error).__name__}: {rebuild_error}"
            return ("error", error)


def connect(address: str | None, workers: int) -> bool:
    """Join the Ray cluster at `address`, or start a local one with `workers` CPUs; True if started here."""
    ray = import_ray()
    if ray.is_initialized():
        return False
    if address is None:
        # Workers at this process's niceness rather than Ray's 15 (see _Worker): read by the raylet at start.
        os.environ.setdefault("RAY_worker_niceness", str(os.getpriority(os.PRIO_PROCESS, 0)))
        ray.init(num_cpus=workers, include_dashboard=False, configure_logging=False, log_to_driver=True)
    else:
        ray.init(address=address, configure_logging=False, log_to_driver=True)
    return True


def run_tasks_ray(build: Callable[..., Any], build_args: tuple, work: Callable[[Any, Any], Any],
                  tasks: Sequence[Hashable], workers: int, on_result: Callable[[Any, Any, str | None], None],
                  address: str | None = None) -> None:
    """`workers.run_tasks` on Ray: `workers` actors (one CPU each) on the cluster at `address` (None: a local
    Ray started for this call and shut down after it)."""
    if not tasks:
        return
    ray = import_ray()
    started_here = connect(address, workers)
    actor_class = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(_Worker)
    ledger = TaskLedger(tasks, on_result)
    slots = min(workers, len(tasks))
    actors: list[Any] = [None] * slots
    calls: dict[Any, tuple[int, str, Any]] = {}  # object ref -> (slot, "ready" | "serve", task)

    def start(slot: int) -> None:
        actors[slot] = actor_class.remote(build, build_args, work, os.getpriority(os.PRIO_PROCESS, 0))
        calls[actors[slot].ready.remote()] = (slot, "ready", None)

    def died(slot: int, error: BaseException) -> None:
        ledger.worker_died(slot, f"{type(error).__name__}: {error}", "Ray actor")
        ray.kill(actors[slot], no_restart=True)
        start(slot)

    try:
        for slot in range(slots):
            start(slot)
        while ledger.pending:
            done, _ = ray.wait(list(calls), num_returns=1, timeout=POLL_S)
            for ref in done:
                slot, call, task = calls.pop(ref)
                try:
                    kind, payload = ray.get(ref)
                except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError,
                        ray.exceptions.ObjectLostError) as error:
                    died(slot, error)
                    continue
                except ray.exceptions.RayTaskError as error:  # e.g. a result Ray could not serialise
                    kind, payload = "error", str(error)
                if kind == "fatal" and call == "serve":
                    raise WorkerStartupError(f"a worker could not rebuild its env and pilot after a failed task: "
                                             f"{payload}")
                ledger.message(slot, kind, task, payload)
            for slot in range(slots):
                task = ledger.next_task(slot)
                if task is not None:
                    calls[actors[slot].serve.remote(task)] = (slot, "serve", task)
    finally:
        for actor in actors:
            if actor is not None:
                ray.kill(actor, no_restart=True)
        if started_here:
            ray.shutdown()
