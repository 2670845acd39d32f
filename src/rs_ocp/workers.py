"""Where the tasks of a job execute: in this process, on a pool of local processes or on any executor (a Dask
cluster), with the Results coming back to this process as they end. The engine of rs_ocp.runs (a job's runs,
saved in folders) and of rs_ocp.multistart (the starts of one solve); see rs_ocp.runs' docstring for what
happens on a Ctrl-C, a SIGTERM and a worker that dies.

A task is any picklable object with ``execute() -> Result`` and a ``label`` (str).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Sequence

from .result import Result
from .solvers._continuation import stop_on_sigterm
from .validation import positive_int

MAX_POOL_RESTARTS = 3


class StudyInterrupted(Exception):
    """A Ctrl-C (SIGINT) or a SIGTERM stopped a job (a study, a comparison, a multi-start): the runs in flight
    were saved as stopped (or, on a cluster or after a SIGTERM to a pool, lost) and are solved again when the
    same command runs again; the finished runs are loaded. ``returncode``: the shell's code of the signal (130,
    143)."""

    def __init__(self, message: str, returncode: int = 130):
        super().__init__(message)
        self.returncode = returncode


class _Terminated(KeyboardInterrupt):
    """Raised in the job's main thread by a SIGTERM while a local pool runs (see _terminate_workers_on_sigterm)."""


def as_executor(executor):
    """``executor`` as a concurrent.futures.Executor: a dask.distributed Client's executor, or itself (None:
    None); TypeError for anything else."""
    if executor is None or isinstance(executor, Executor):
        return executor
    if not hasattr(executor, "get_executor"):
        raise TypeError(f"executor must be a concurrent.futures.Executor or a dask.distributed Client, got "
                        f"{type(executor).__name__}")
    return executor.get_executor()


def execute(tasks: Sequence, keep: Callable[[int, Result], None], *, indices: Sequence[int] | None = None,
            workers: int = 1, executor=None, log: Callable[[str], None] = print) -> None:
    """Execute ``tasks[i]`` for each i of ``indices`` (default: all) and call ``keep(i, result)`` in this process
    as each Result comes back; an exception raised by ``keep`` or a task ends the job (the tasks not started
    are cancelled, those in flight on a local pool stop at their iteration's end and are kept) and is raised.
    ``workers``: 1 runs them here, one after another (a SIGTERM then stops the solve like a Ctrl-C), N > 1 on a
    pool of N spawned processes; ``executor``: a concurrent.futures.Executor or a dask.distributed Client.
    ``log``: where a line goes when a pool is restarted after a worker died."""
    workers = positive_int("workers", workers)
    executor = as_executor(executor)
    todo = list(range(len(tasks))) if indices is None else list(indices)
    if executor is not None:
        _run_on(executor, tasks, todo, keep)
    elif workers > 1:
        _run_on_local_pool(workers, tasks, todo, keep, log)
    else:
        with stop_on_sigterm():
            for index in todo:
                keep(index, tasks[index].execute())


def executor_workers(executor: Executor) -> int:
    """The number of workers of an executor, for the time estimate (1 if it does not say)."""
    client = getattr(executor, "_client", None)   # dask.distributed's ClientExecutor
    if client is not None:
        return max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info().get("workers", {}).values()))
    return getattr(executor, "_max_workers", 1)


def _run_on(executor: Executor, tasks, todo, keep, cancel=None) -> None:
    """Submit the tasks of ``todo`` (indices) to ``executor`` and keep each Result as it comes back. On an exception (a
    Ctrl-C, a run's error, an interrupted run) the runs not started are cancelled and, on a pool of our own
    (``cancel``: the Event that tells its workers not to start another run), the runs in flight (which a Ctrl-C
    stops at the end of their iteration) are waited for and kept; then it is raised, a KeyboardInterrupt as
    StudyInterrupted."""
    futures: dict[Future, int] = {executor.submit(_execute, tasks[i]): i for i in todo}
    finished: set[Future] = set()
    try:
        for future in as_completed(futures):
            finished.add(future)
            keep(futures[future], future.result())
    except BrokenProcessPool:   # a worker died: keep what had finished before, the caller starts a new pool
        for future in futures:
            if future not in finished and future.done() and future.exception() is None:
                keep(futures[future], future.result())
        raise
    except BaseException as exc:
        if isinstance(exc, _Terminated):
            # the workers are ended: the pool's manager thread fails the pending futures itself, and cancelling
            # them here races it (Python 3.11's terminate_broken raises InvalidStateError on a cancelled one)
            raise StudyInterrupted("terminated (SIGTERM): the finished runs are saved, the workers ended and their "
                                   "runs in flight lost; run the same command again to resume", 143) from None
        for future in futures:
            future.cancel()
        in_flight = [f for f in futures if f not in finished and not f.cancelled()]
        if cancel is not None and in_flight:
            cancel.set()
            try:
                for future in as_completed(in_flight):
                    if future.exception() is None:
                        try:
                            keep(futures[future], future.result())
                        except StudyInterrupted:
                            pass
            except KeyboardInterrupt:   # a second Ctrl-C: stop waiting
                pass
        if isinstance(exc, KeyboardInterrupt):
            raise StudyInterrupted("interrupted (Ctrl-C): the finished runs are saved, the runs in flight saved as "
                                   "stopped or cancelled; run the same command again to resume") from None
        raise


def _run_on_local_pool(workers: int, tasks, todo, keep, log) -> None:
    """_run_on a fresh pool of ``workers`` processes; when a worker dies, the finished tasks are kept and a new
    pool re-runs the others, at most MAX_POOL_RESTARTS times."""
    context = multiprocessing.get_context("spawn")
    finished: set[int] = set()

    def kept(index, result):
        finished.add(index)
        keep(index, result)

    for attempt in range(MAX_POOL_RESTARTS + 1):
        cancel = context.Event()
        pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker,
                                   initargs=(_sigint_ignored(), cancel, os.getpid()))
        terminated = False
        try:
            _spawn_workers(pool, workers)
            with _terminate_workers_on_sigterm(pool, cancel):
                _run_on(pool, tasks, todo, kept, cancel)
            return
        except StudyInterrupted as exc:
            terminated = exc.returncode == 143
            raise
        except BrokenProcessPool as exc:
            todo = [i for i in todo if i not in finished]
            if attempt == MAX_POOL_RESTARTS:
                raise RuntimeError(f"the process pool broke {attempt + 1} times (a worker died: {exc}); "
                                   f"{len(todo)} runs unfinished, first {tasks[todo[0]].label}; the finished "
                                   f"runs are saved. If no run ever finished, the workers may have failed to "
                                   f"start: they are spawned and import the main module, so a script that starts "
                                   f"a job needs `if __name__ == \"__main__\":` (and cannot be read from stdin)"
                                   ) from None
            log(f"a worker process died ({exc}); re-running the {len(todo)} unfinished runs on a fresh pool")
        finally:
            # wait=True: with wait=False the pool's manager thread can still be closing its wake-up pipe when the
            # interpreter exits, and concurrent.futures' exit hook then writes to it (an EBADF traceback). After a
            # SIGTERM the workers are gone and that thread fails the pending futures itself: cancelling them too
            # races it (Python 3.11's terminate_broken raises InvalidStateError on a cancelled one)
            pool.shutdown(wait=True, cancel_futures=not terminated)


def _spawn_workers(pool: ProcessPoolExecutor, workers: int) -> None:
    """Start the pool's ``workers`` processes now (a no-op task each: a spawn pool starts one per submit while
    none is idle), with SIGINT ignored for the moment they are started: they inherit that across exec, so a
    Ctrl-C while they still import their modules (seconds) does not print a KeyboardInterrupt traceback from
    each; their initializer keeps SIGINT ignored between runs and each run takes it up (_execute)."""
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if in_main_thread else None
    try:
        started = [pool.submit(int) for _ in range(workers)]
    finally:
        if in_main_thread:
            signal.signal(signal.SIGINT, previous)
    del started   # their results do not matter; the runs queue behind them


@contextlib.contextmanager
def _terminate_workers_on_sigterm(pool: ProcessPoolExecutor, cancel):
    """While the pool runs, a SIGTERM to this process (which its workers do not get, unlike a terminal's Ctrl-C)
    ends the workers and raises _Terminated here, so that no worker is left running its run to the end."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        cancel.set()
        for process in list((getattr(pool, "_processes", None) or {}).values()):   # a private attribute
            process.terminate()
        raise _Terminated

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _sigint_ignored() -> bool:
    return threading.current_thread() is threading.main_thread() and \
        signal.getsignal(signal.SIGINT) is signal.SIG_IGN


_WORKER: dict = {"sigint": False, "cancel": None}   # in a pool worker: see _init_worker
_IN_TASK = threading.local()   # .active while a thread executes a task of a job (_execute)


def machine_cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def default_threads() -> int:
    """The threads of one solve's sample loop when the solve does not say: the cores this process may run on,
    but 1 within a task of a job (a pool or Dask worker: the job already runs a solve per core)."""
    return 1 if getattr(_IN_TASK, "active", False) else machine_cores()


def worker_cancel_event():
    """In a local pool's worker, the Event its job sets when it ends early (else None): a run may poll it to
    stop before its end."""
    return _WORKER["cancel"]


class RunCancelled(Exception):
    """A run that a pool worker did not start because the job was ending (a Ctrl-C, another run's error)."""


def _init_worker(sigint_ignored: bool, cancel, parent: int) -> None:
    """A pool worker ignores SIGINT between runs (so that a Ctrl-C does not kill it while idle), lets its solves
    stop on it at the end of their iteration unless the job itself ignores it, starts no run once the job
    sets ``cancel`` (a multiprocessing Event), and ends within a second of its job's process ``parent``
    (killed with SIGKILL, it cannot end its workers itself)."""
    _WORKER.update(sigint=not sigint_ignored, cancel=cancel)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_end_with, args=(parent,), daemon=True, name="rs_ocp-end-with-job").start()


def _end_with(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)


def _execute(run) -> Result:
    """run.execute() in a worker (a pool process, a Dask worker)."""
    if _WORKER["cancel"] is not None and _WORKER["cancel"].is_set():
        raise RunCancelled(run.label)
    in_main_thread = threading.current_thread() is threading.main_thread()
    _IN_TASK.active = True
    try:
        if not (_WORKER["sigint"] and in_main_thread):
            return run.execute()
        signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            return run.execute()
        finally:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
    finally:
        _IN_TASK.active = False
