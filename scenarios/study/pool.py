"""The local worker processes of ``eha run --jobs`` and ``eha sweep --workers``.

:func:`run_pool` runs tasks on ``N`` worker processes, each running one task at a time,
and hands each result to a callback *in this process* as it arrives. The workers are
forked from a ``forkserver`` that has imported :data:`PRELOAD` (the master, the plant,
the controllers and the plant's kernel: a worker does none of it again) where the
platform has one, else spawned; either way no worker is forked from a process that holds
FMUs. Every worker first takes this process's environment (the forkserver's is that of
the moment it started; the FMUs read ``EHA_KERNEL`` when they initialise), then runs
``initializer(*initargs)`` once (the sweep loads its FMUs there), then its tasks.

A worker that dies while running a task is replaced. Killed from outside (SIGKILL,
SIGTERM, SIGHUP: not by a crash in an FMU) its task runs again, up to :data:`RETRIES`
times; a crash (SIGSEGV, SIGABRT, ...) or one kill too many hands the task to
``on_died`` instead of a result. A worker that dies before it is ready (its imports or
its initializer failed) raises :class:`WorkerStartError`. Dask stays the cluster engine
(:mod:`scenarios.sweep.execute`); this is the pool of one machine.

A worker imports the user's main script again before it starts (multiprocessing's rule
where workers are not forked from the script's process). When that script starts the pool
itself (no ``if __name__ == "__main__":`` guard), the worker leaves at once with
:data:`UNGUARDED_MAIN`, without a traceback, and the error of the parent says so.
"""
from __future__ import annotations

import os
import signal
import sys
import time as _time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Sequence

__all__ = ["run_pool", "PoolTimes", "WorkerStartError", "RETRIES", "signal_name",
           "start_early", "PRELOAD", "UNGUARDED_MAIN"]

#: times a task whose worker was killed from outside runs again before ``on_died``
RETRIES = 3
#: what the forkserver imports once for every worker (see scenarios/study/preload.py)
PRELOAD = ["scenarios.study.preload"]
#: exit codes of a worker killed from outside (an FMU's crash is SIGSEGV, SIGABRT, ...)
KILLED = frozenset(-int(getattr(signal, n)) for n in ("SIGKILL", "SIGTERM", "SIGHUP")
                   if hasattr(signal, n))
#: exit code of a worker whose re-import of the main script would start the pool again
UNGUARDED_MAIN = 86


class WorkerStartError(RuntimeError):
    """A worker process died before it was ready (its imports or its initializer failed)."""


@dataclass
class PoolTimes:
    """How long the pool took: starting the workers, then running the tasks."""

    workers: int
    startup_s: float = 0.0            # until the first task was handed to a ready worker
    run_s: float = 0.0                # from then to the last result


def signal_name(code: int | None) -> str:
    """``exit code -9, SIGKILL`` for a worker's exit code."""
    if code is not None and code < 0:
        try:
            return f"exit code {code}, {signal.Signals(-code).name}"
        except ValueError:
            pass
    return f"exit code {code}"


def _context():
    import multiprocessing as mp
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        return ctx
    return mp.get_context("spawn")


def _leave_if_bootstrapping() -> None:
    """In a worker that is still importing the main script (multiprocessing's bootstrap),
    where starting processes raises: leave at once with :data:`UNGUARDED_MAIN`, without
    the traceback (the parent explains it, see :func:`_start_error`)."""
    import multiprocessing as mp
    if getattr(mp.current_process(), "_inheriting", False):
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        os._exit(UNGUARDED_MAIN)


def _start_error(code: int | None) -> WorkerStartError:
    """The error for a worker that died before it was ready with exit code ``code``."""
    if code == UNGUARDED_MAIN:
        main = getattr(sys.modules.get("__main__"), "__file__", None) or "of this process"
        return WorkerStartError(
            f"the script {main} is imported again by every worker process, so what runs "
            'the cases must sit under `if __name__ == "__main__":` (Python\'s '
            "multiprocessing rule), or run with jobs=1")
    return WorkerStartError(f"a local worker process failed to start ({signal_name(code)})")


def start_early() -> None:
    """Start the forkserver now, so that it imports :data:`PRELOAD` while this process goes
    on (loads the scenario); :func:`run_pool` then forks its workers from it at once.
    Nothing where workers are spawned."""
    _leave_if_bootstrapping()
    if _context().get_start_method() == "forkserver":
        from multiprocessing import forkserver
        forkserver.ensure_running()


def _worker_main(conn, environ: dict, run: Callable, initializer: Callable | None,
                 initargs: tuple) -> None:                     # pragma: no cover (subprocess)
    """A worker: the parent's environment, the initializer, then the tasks it receives
    until told to stop (``None``) or the parent is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # the parent stops its workers itself
    if environ != os.environ:
        os.environ.clear()
        os.environ.update(environ)
    if initializer is not None:
        initializer(*initargs)
    try:
        conn.send(("ready", os.getpid()))
        while True:
            task = conn.recv()
            if task is None:
                break
            conn.send(run(task))
    except (EOFError, OSError):                       # the parent is gone
        pass


class _Worker:
    """One worker process, this end of its pipe, and the task it runs."""

    def __init__(self, ctx, number: int, args: tuple):
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_worker_main, args=(child, *args),
                                name=f"eha-worker-{number}", daemon=True)
        self.proc.start()
        child.close()
        self.task: Any = None
        self.ready = self.dead = False

    def stop(self, timeout: float) -> None:
        try:
            if not self.dead:
                self.conn.send(None)
        except (OSError, ValueError):
            pass
        self.proc.join(timeout)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(5.0)
        self.conn.close()


class _Pool:
    """The state of :func:`run_pool`: the workers, the tasks left, the kills per task."""

    def __init__(self, tasks: Sequence, args: tuple, on_result: Callable, on_died: Callable):
        self.ctx, self.args = _context(), args
        self.todo = deque(tasks)
        self.kills: dict[int, int] = {}              # id(task) -> times its worker was killed
        self.on_result, self.on_died = on_result, on_died
        self.workers: list[_Worker] = []
        self.started = 0

    def spawn(self) -> None:
        self.started += 1
        self.workers.append(_Worker(self.ctx, self.started, self.args))

    def waiting(self) -> list[_Worker]:
        """Give every idle worker a task; the workers still to hear from."""
        for w in self.workers:
            if w.ready and w.task is None and self.todo:
                w.task = self.todo.popleft()
                try:
                    w.conn.send(w.task)
                except OSError:
                    pass                              # it died: its sentinel tells
        return [w for w in self.workers if not w.ready or w.task is not None]

    def hear(self, w: _Worker, from_pipe: bool) -> None:
        """``w``'s pipe has a message, or its process exited."""
        if from_pipe:
            try:
                msg = w.conn.recv()
            except (EOFError, OSError):
                return self.died(w)
            if msg == ("ready", w.proc.pid):
                w.ready = True
            else:
                task, w.task = w.task, None
                self.on_result(task, msg)
        elif not w.conn.poll():                       # exited, and nothing left to read
            self.died(w)

    def died(self, w: _Worker) -> None:
        """Its task runs again (killed from outside) or goes to ``on_died``; a new worker
        takes its place while tasks are left."""
        w.dead = True
        w.proc.join(5.0)
        code = w.proc.exitcode
        if not w.ready:
            raise _start_error(code)
        self.workers.remove(w)
        w.conn.close()
        task, w.task = w.task, None
        if task is not None:
            killed = code in KILLED
            self.kills[id(task)] = self.kills.get(id(task), 0) + killed
            if killed and self.kills[id(task)] <= RETRIES:
                self.todo.appendleft(task)
            else:
                self.on_died(task, code, killed)
        if self.todo:
            self.spawn()


def run_pool(tasks: Sequence, run: Callable[[Any], Any], on_result: Callable[[Any, Any], None],
             on_died: Callable[[Any, int | None, bool], None], *, workers: int,
             initializer: Callable | None = None, initargs: tuple = ()) -> PoolTimes:
    """Run ``run(task)`` for every task on ``workers`` local processes (at most one per
    task), in the order given; call ``on_result(task, result)`` here as each finishes.

    A task whose worker died calls ``on_died(task, exit code, killed)`` instead, where
    ``killed`` says it was killed from outside :data:`RETRIES` + 1 times (else it crashed).
    ``run``, ``initializer`` and the tasks travel to the workers by pickle: module-level
    functions and plain data. Raises :class:`WorkerStartError` when a worker dies before
    it is ready; the workers are stopped whatever happens.
    """
    from multiprocessing.connection import wait

    if not tasks:
        return PoolTimes(0)
    _leave_if_bootstrapping()
    pool = _Pool(tasks, (dict(os.environ), run, initializer, initargs), on_result, on_died)
    n = min(workers, len(tasks))
    t0 = _time.perf_counter()
    t1 = None
    try:
        for _ in range(n):
            pool.spawn()
        while waiting := pool.waiting():
            if t1 is None and any(w.task is not None for w in pool.workers):
                t1 = _time.perf_counter()
            handles = {h: w for w in waiting for h in (w.conn, w.proc.sentinel)}
            for h in wait(list(handles)):
                w = handles[h]
                if not w.dead and w in pool.workers:
                    pool.hear(w, h is w.conn)
        t_end = _time.perf_counter()
        return PoolTimes(n, (t1 or t_end) - t0, t_end - (t1 or t_end))
    finally:
        for w in pool.workers:
            w.stop(10.0)
