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
    todo: deque[Any] = deque(tasks)
    slots = min(workers, len(tasks))
    # Each worker has its own task queue and its own result pipe: a worker killed while writing can leave only
    # its own pipe unusable (a shared queue's lock, held by a dead writer, would block every other worker).
    queues: list[Any] = [None] * slots
    pipes: list[Any] = [None] * slots
    processes: list[Any] = [None] * slots
    held: dict[int, Any] = {}  # slot -> the task its worker holds
    ready: set[int] = set()
    retried: set[Any] = set()
    pending = len(tasks)
    startup_deaths = 0

    def start(slot: int) -> None:
        queues[slot] = context.Queue()
        reader, writer = context.Pipe(duplex=False)
        processes[slot] = context.Process(target=_serve, args=(slot, build, build_args, work, queues[slot], writer),
                                          daemon=True)
        processes[slot].start()
        writer.close()  # the worker holds the only writing end: its death closes the pipe (EOF here)
        pipes[slot] = reader
        ready.discard(slot)

    def hand_out(slot: int) -> None:
        if todo and slot in ready and slot not in held:
            held[slot] = todo.popleft()
            queues[slot].put(held[slot])

    def failed(task: Any, error: str) -> None:
        nonlocal pending
        if task not in retried:
            log.warning("task %r failed, running it once more:\n%s", task, error)
            retried.add(task)
            todo.append(task)
            return
        pending -= 1
        on_result(task, None, error)

    def died(slot: int) -> None:
        nonlocal startup_deaths
        process = processes[slot]
        process.join(timeout=5)
        if slot not in ready:
            startup_deaths += 1
            if startup_deaths >= MAX_STARTUP_DEATHS:
                raise WorkerStartupError(f"worker processes died while starting ({startup_deaths} in a row; "
                                         f"last exit code {process.exitcode})")
        log.warning("worker %d died (exit code %s); starting another", process.pid, process.exitcode)
        lost = held.pop(slot, None)
        start(slot)
        if lost is not None:
            failed(lost, f"worker process died with exit code {process.exitcode}")

    def handle(slot: int, message: tuple) -> None:
        nonlocal pending, startup_deaths
        kind, _, task, payload = message
        if kind == "fatal":
            raise WorkerStartupError(f"a worker could not start: {payload}")
        if kind == "ready":
            ready.add(slot)
            startup_deaths = 0
        elif held.get(slot) == task:
            del held[slot]
            if kind == "error":
                failed(task, payload)
            else:
                pending -= 1
                on_result(task, payload, None)

    for slot in range(slots):
        start(slot)
    try:
        while pending:
            readable = set(wait(pipes, timeout=POLL_S))
            for slot in range(slots):
                if pipes[slot] in readable:
                    try:
                        message = pipes[slot].recv()
                    except (EOFError, OSError, pickle.UnpicklingError):  # the worker is gone (maybe mid-message)
                        died(slot)
                        continue
                    handle(slot, message)
                elif not processes[slot].is_alive():
                    died(slot)
            for slot in range(slots):
                hand_out(slot)
    finally:
        for slot in range(slots):
            if processes[slot].is_alive():
                queues[slot].put(None)
        for process in processes:
            process.join(timeout=10)
            if process.is_alive():
                process.terminate()
