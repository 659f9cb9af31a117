"""Where independent tasks run: in this process, in local worker processes, or on Dask.

One protocol, :class:`Executor`: ``run(fn, tasks, done)`` calls ``fn(task)`` for every task
of a (possibly endless, lazily generated) iterable and hands each result to
``done(task, result)`` in this process as it arrives. Tasks are pulled only as workers free up
(a few per worker in flight), so the number of tasks costs no memory up front.

:class:`ProcessExecutor` spawns its workers with one BLAS thread each; the workers ignore
Ctrl-C (the parent cancels the queued tasks and re-raises), stop by themselves when the parent
dies (they watch ``getppid``), write nothing on stdout and print each distinct warning as one
line on stderr. ``fn`` and the tasks must be picklable for the process and Dask executors.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import re
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Protocol

from .errors import DDPPError, InvalidParameterError

__all__ = ["DaskExecutor", "Executor", "ProcessExecutor", "SerialExecutor", "check_scheduler",
           "make_executor"]

Fn = Callable[[Any], Any]
Done = Callable[[Any, Any], None]


class Executor(Protocol):
    """Runs ``fn`` over tasks; see the module docstring."""

    local: bool
    """True when the tasks run in this process (grouping them saves nothing)."""

    def run(self, fn: Fn, tasks: Iterable[Any], done: Done) -> None:
        """Call ``done(task, fn(task))`` for every task, in completion order.

        Raises
        ------
        BaseException
            The first exception of a task (or a Ctrl-C); queued tasks are dropped.
        """
        ...  # pragma: no cover - protocol


class SerialExecutor:
    """Every task in this process, in order."""

    local = True

    def run(self, fn: Fn, tasks: Iterable[Any], done: Done) -> None:
        """See :meth:`Executor.run`."""
        for task in tasks:
            done(task, fn(task))


class ProcessExecutor:
    """Local spawned worker processes, at most two tasks per worker in flight.

    Parameters
    ----------
    workers : int
        Number of worker processes.
    """

    local = False

    def __init__(self, workers: int) -> None:
        self.workers = workers

    def run(self, fn: Fn, tasks: Iterable[Any], done: Done) -> None:
        """See :meth:`Executor.run`."""
        with _single_threaded_blas():  # workers are spawned at the first submits
            pool = ProcessPoolExecutor(max_workers=self.workers,
                                       mp_context=multiprocessing.get_context("spawn"),
                                       initializer=_watch_parent, initargs=(os.getpid(),))
            try:
                pending: dict[Any, Any] = {}
                for k, task in enumerate(tasks):
                    with _sigint_ignored(k < self.workers):  # the first submits spawn workers
                        pending[pool.submit(fn, task)] = task
                    while len(pending) >= 2 * self.workers:
                        ready, _ = wait(pending, return_when=FIRST_COMPLETED)
                        for fut in ready:
                            done(pending.pop(fut), fut.result())
                for fut in list(pending):
                    done(pending.pop(fut), fut.result())
            except BaseException:  # Ctrl-C or a failed task: drop the queued work, do not wait
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown()


class DaskExecutor:
    """A Dask cluster (needs ``dask[distributed]``).

    Parameters
    ----------
    scheduler : str or distributed.Client
        A scheduler address (see :func:`check_scheduler`) or a client (left open).
    workers : int
        Local workers asked for: sets the tasks in flight with the cluster's threads.

    Raises
    ------
    InvalidParameterError
        ``scheduler`` is neither an address nor a client.
    """

    local = False

    def __init__(self, scheduler: str | Any, workers: int = 1) -> None:
        check_scheduler(scheduler)
        self.scheduler = scheduler
        self.workers = workers

    def _client(self) -> Any:
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise DDPPError("scheduler: Dask is not installed (pip install "
                            "'dask[distributed]')") from exc
        if isinstance(self.scheduler, Client):
            return self.scheduler
        try:
            return Client(self.scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise DDPPError(f"scheduler: cannot connect to {self.scheduler}: "
                            f"{exc or type(exc).__name__}") from exc

    def run(self, fn: Fn, tasks: Iterable[Any], done: Done) -> None:
        """See :meth:`Executor.run`."""
        from distributed import as_completed

        client = self._client()
        try:
            in_flight = max(4, 2 * sum(client.nthreads().values()), 2 * self.workers)
            index: dict[Any, Any] = {}
            queue = as_completed()
            for task in tasks:
                fut = client.submit(fn, task, pure=False)
                index[fut.key] = task
                queue.add(fut)
                while queue.count() >= in_flight:
                    fut = next(queue)
                    done(index.pop(fut.key), fut.result())
            for fut in queue:
                done(index.pop(fut.key), fut.result())
        finally:
            if client is not self.scheduler:
                client.close()


def make_executor(workers: int = 1, scheduler: str | Any | None = None, *,
                  parallel: bool = True) -> Executor:
    """The executor for ``workers`` local processes or a Dask ``scheduler``.

    ``parallel=False`` (e.g. a single task: not worth a process pool) gives the serial one
    unless a scheduler is given.
    """
    if scheduler is not None:
        return DaskExecutor(scheduler, workers)
    if workers > 1 and parallel:
        return ProcessExecutor(workers)
    return SerialExecutor()


_SCHEMES = ("tcp", "tls", "ucx", "ws", "wss", "inproc")


def check_scheduler(scheduler: Any) -> None:
    """A scheduler is a Dask Client or an address ``scheme://host[:port]`` or ``host:port``.

    Raises
    ------
    InvalidParameterError
        Anything else (the message names ``scheduler`` and the schemes).
    """
    if isinstance(scheduler, str):
        if re.fullmatch(rf"({'|'.join(_SCHEMES)})://[^\s/]+/?|[^\s/:]+:\d+", scheduler):
            return  # scheme://host[:port], or host:port (Dask's default scheme tcp)
        raise InvalidParameterError(
            f"scheduler: expected a Dask scheduler address like tcp://host:8786 (schemes "
            f"{', '.join(_SCHEMES)}), got {scheduler!r}")
    if type(scheduler).__name__ != "Client":
        raise InvalidParameterError(
            f"scheduler: expected an address or a distributed.Client, got "
            f"{type(scheduler).__name__}")


# ------------------------------------------------------------------------- worker processes

_PARENT_POLL_S = 0.5


@contextlib.contextmanager
def _sigint_ignored(active: bool) -> Iterator[None]:
    """Ignore SIGINT while worker processes are spawned: they inherit the ignored signal from
    their first instruction on, so a Ctrl-C during their start-up cannot interrupt them (the
    parent handles it). Only the main thread can change signal handlers."""
    import signal
    import threading

    if not active or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _watch_parent(parent: int) -> None:
    """Worker initializer: a daemon thread ends this worker as soon as its parent is gone
    (SIGKILL of the study leaves no orphan: the worker is re-parented and sees a new
    ``getppid``). Ctrl-C is left to the parent, which cancels the queued tasks; a worker
    finishes the task it is running."""
    import signal
    import threading
    import warnings

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # stdout belongs to the parent (``--json`` prints one object there): workers write none
    with contextlib.suppress(OSError, ValueError):
        os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
    sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - lives as long as the worker
    seen: set[str] = set()

    def show(message: Any, category: Any, *args: Any, **kwargs: Any) -> None:
        text = f"ddpp: warning: {category.__name__}: {' '.join(str(message).split())}"
        if text not in seen:  # one line per distinct warning, as the CLI prints them
            seen.add(text)
            with contextlib.suppress(OSError):  # one write: lines of workers never interleave
                os.write(2, (text[:4000] + "\n").encode(errors="replace"))

    warnings.showwarning = show

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(_PARENT_POLL_S)

    threading.Thread(target=watch, name="ddpp-watch-parent", daemon=True).start()


@contextlib.contextmanager
def _single_threaded_blas() -> Iterator[None]:
    """Worker processes get one BLAS/OpenMP thread each: with K workers on K cores, threaded
    BLAS on these small problems only contends (measured: 2 workers were 2x slower than one
    process with the default threads). Spawned workers read the variables at start-up."""
    keys = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
    saved = {k: os.environ.get(k) for k in keys}
    os.environ.update({k: "1" for k in keys})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
