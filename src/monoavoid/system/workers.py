"""Spawned worker processes that each build their state once (an env and a pilot) and serve many tasks
(course seeds, shards): the one scheduler `evaluate` and `collect-collision` share.

What it guarantees, since a user must never wait forever nor lose a task:
- a worker that fails or dies *before serving anything* (bad weights, bad settings) is a fatal error, raised in
  the parent with the worker's message: restarting it would fail the same way, forever;
- a task whose worker raised, or died mid-task (killed, out of memory), is run once more on a fresh worker, and
  then reported as failed (`on_result(task, None, error)`), never dropped;
- a worker whose parent has died stops before its next task (no orphans flying the rest of the queue).
Workers are spawned, never forked: a GL context does not survive fork().
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import pickle
import queue
import traceback
from collections import deque
from collections.abc import Callable, Hashable, Sequence
from multiprocessing.connection import wait
from typing import Any

log = logging.getLogger(__name__)
POLL_S = 2.0


class WorkerStartupError(RuntimeError):
    """A worker could not build its state (or died before it had): every worker would."""


def _serve(slot: int, build: Callable[..., Any], build_args: tuple, work: Callable[[Any, Any], Any],
           tasks: Any, results: Any) -> None:
    import torch

    # One thread per worker: W workers with torch's default of one thread per core oversubscribe the cores
    # (measured: true-depth rl episodes ran 8x slower with 2 workers).
    torch.set_num_threads(1)
    try:
        state = build(*build_args)
    except BaseException as error:  # whatever stops the start-up is reported; this worker then ends
        results.send(("fatal", slot, None, f"{type(error).__name__}: {error}\n{traceback.format_exc(limit=4)}"))
        return
    results.send(("ready", slot, None, None))
    parent = mp.parent_process()
    while True:
        # A worker whose parent was killed stops instead of serving on as an orphan.
        if parent is not None and not parent.is_alive():
            break
        try:
            task = tasks.get(timeout=POLL_S)
        except queue.Empty:
            continue
        if task is None:
            break
        try:
            results.send(("done", slot, task, work(state, task)))
        except Exception:  # any failure of a task is reported with it; the parent reruns it once
            results.send(("error", slot, task, traceback.format_exc(limit=3)))
            try:
                state = build(*build_args)  # a fresh state: the failed one may be half-way through an episode
            except BaseException as error:  # as at start-up
                results.send(("fatal", slot, None, f"{type(error).__name__}: {error}"))
                return
    close = getattr(state[0] if isinstance(state, tuple) else state, "close", None)
    if close is not None:
        close()


MAX_STARTUP_DEATHS = 3
"""Workers that die before saying they are ready, in a row, before the run is given up: a hard crash while
building (a segfault, an out-of-memory kill) would repeat on every restart."""


BACKENDS = ("local", "ray")


def run_tasks(build: Callable[..., Any], build_args: tuple, work: Callable[[Any, Any], Any], tasks: Sequence[Hashable],
              workers: int, on_result: Callable[[Any, Any, str | None], None], backend: str = "local",
              address: str | None = None) -> None:
    """Serve `tasks` on up to `workers` workers: spawned processes here (backend "local"), or Ray actors
    (backend "ray", on the cluster at `address`, default a local Ray; `ray_workers.run_tasks_ray`)."""
    check_backend(backend, address)
    if backend == "ray":
        from monoavoid.system.ray_workers import run_tasks_ray

        run_tasks_ray(build, build_args, work, tasks, workers, on_result, address)
        return
    _run_local(build, build_args, work, tasks, workers, on_result)


def check_backend(backend: str, address: str | None) -> None:
    """A known backend, an address only for Ray, and Ray installed when it is asked for (before any work)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if address is not None and backend != "ray":
        raise ValueError("--address names a Ray cluster: use it with --backend ray")
    if backend == "ray":
        from monoavoid.system.ray_workers import import_ray

        import_ray()


class TaskLedger:
    """The bookkeeping both backends share (local processes, Ray actors): the tasks still to hand out, which task
    each worker slot holds, which workers are ready, the one rerun a failed task gets, and start-up deaths in a
    row. The backends only start workers, hand tasks over and read results; every rule lives here."""

    def __init__(self, tasks: Sequence[Hashable], on_result: Callable[[Any, Any, str | None], None]) -> None:
        self.todo: deque[Any] = deque(tasks)
        self.held: dict[int, Any] = {}  # slot -> the task its worker holds
        self.ready: set[int] = set()
        self.retried: set[Any] = set()
        self.pending = len(tasks)
        self.startup_deaths = 0
        self.on_result = on_result

    def next_task(self, slot: int) -> Any | None:
        """The task to hand to `slot`'s worker now, if it is ready and idle and any is left (marked as held)."""
        if self.todo and slot in self.ready and slot not in self.held:
            self.held[slot] = self.todo.popleft()
            return self.held[slot]
        return None

    def failed(self, task: Any, error: str) -> None:
        """A task failed: once more at the back of the queue, or, failed twice, reported with its error."""
        if task not in self.retried:
            log.warning("task %r failed, running it once more:\n%s", task, error)
            self.retried.add(task)
            self.todo.append(task)
            return
        self.pending -= 1
        self.on_result(task, None, error)

    def worker_died(self, slot: int, error: str, what: str) -> None:
        """`slot`'s worker is gone (the caller starts another): its task, if any, fails; too many deaths in a row
        before any worker was ready is fatal (a crash while building repeats on every restart)."""
        if slot not in self.ready:
            self.startup_deaths += 1
            if self.startup_deaths >= MAX_STARTUP_DEATHS:
                raise WorkerStartupError(f"{what} died while starting ({self.startup_deaths} in a row): {error}")
        log.warning("%s of slot %d died (%s); starting another", what, slot, error)
        self.ready.discard(slot)
        lost = self.held.pop(slot, None)
        if lost is not None:
            self.failed(lost, f"{what} died: {error}")

    def message(self, slot: int, kind: str, task: Any, payload: Any) -> None:
        """A worker's message: "fatal" (it cannot build its state), "ready", "done" or "error" for its task."""
        if kind == "fatal":
            raise WorkerStartupError(f"a worker could not start: {payload}")
        if kind == "ready":
            self.ready.add(slot)
            self.startup_deaths = 0
        elif self.held.get(slot) == task:
            del self.held[slot]
            if kind == "error":
                self.failed(task, payload)
            else:
                self.pending -= 1
                self.on_result(task, payload, None)


def _run_local(build: Callable[..., Any], build_args: tuple, work: Callable[[Any, Any], Any], tasks: Sequence[Hashable],
               workers: int, on_result: Callable[[Any, Any, str | None], None]) -> None:
    """Serve `tasks` on up to `workers` spawned processes; `build(*build_args)` makes each worker's state once,
    `work(state, task)` serves one task there. `on_result(task, result, None)` on success, or
    `on_result(task, None, error_text)` after the rerun failed too; called in this process, in completion order.
    Raises WorkerStartupError if workers cannot start. All functions must be importable (module level).

    The parent hands each worker one task at a time on the worker's own queue, so it always knows which task a
    dead worker held (a message a dying process had queued may never arrive)."""
    if not tasks:
        return
    context = mp.get_context("spawn")
    ledger = TaskLedger(tasks, on_result)
    slots = min(workers, len(tasks))
    # Each worker has its own task queue and its own result pipe: a worker killed while writing can leave only
    # its own pipe unusable (a shared queue's lock, held by a dead writer, would block every other worker).
    queues: list[Any] = [None] * slots
    pipes: list[Any] = [None] * slots
    processes: list[Any] = [None] * slots

    def start(slot: int) -> None:
        queues[slot] = context.Queue()
        reader, writer = context.Pipe(duplex=False)
        processes[slot] = context.Process(target=_serve, args=(slot, build, build_args, work, queues[slot], writer),
                                          daemon=True)
        processes[slot].start()
        writer.close()  # the worker holds the only writing end: its death closes the pipe (EOF here)
        pipes[slot] = reader

    def died(slot: int) -> None:
        process = processes[slot]
        process.join(timeout=5)
        ledger.worker_died(slot, f"exit code {process.exitcode}", f"worker process {process.pid}")
        start(slot)

    for slot in range(slots):
        start(slot)
    try:
        while ledger.pending:
            readable = set(wait(pipes, timeout=POLL_S))
            for slot in range(slots):
                if pipes[slot] in readable:
                    try:
                        kind, _, task, payload = pipes[slot].recv()
                    except (EOFError, OSError, pickle.UnpicklingError):  # the worker is gone (maybe mid-message)
                        died(slot)
                        continue
                    ledger.message(slot, kind, task, payload)
                elif not processes[slot].is_alive():
                    died(slot)
            for slot in range(slots):
                task = ledger.next_task(slot)
                if task is not None:
                    queues[slot].put(task)
    finally:
        for slot in range(slots):
            if processes[slot].is_alive():
                queues[slot].put(None)
        for process in processes:
            process.join(timeout=10)
            if process.is_alive():
                process.terminate()
