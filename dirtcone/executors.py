"""Executors for work over many sites, cones or simulation runs.

One code path for every scale: the caller submits plain functions of one entity to a
:class:`concurrent.futures.Executor`.

- ``make_executor()``: serial, in this process (the default; easiest to debug).
- ``make_executor(workers=N)``: a process pool of N workers on this machine.
- ``make_executor(scheduler="tcp://host:8786")``: a Dask distributed cluster
  (``pip install "dirtcone[distributed]"``); ``Client.get_executor()`` is a
  ``concurrent.futures.Executor``, so nothing else changes.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from typing import Any

from dirtcone.errors import ConfigError


class SerialExecutor(Executor):
    """Runs each submitted call at once, in this process, and returns a done future."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # delivered through the future, as a pool would
            if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                raise
            future.set_exception(exc)
        return future


@contextlib.contextmanager
def make_executor(*, workers: int | None = None,
                  scheduler: str | None = None) -> Iterator[Executor]:
    """Yield the executor the options ask for, and shut it down afterwards."""
    if workers is not None and scheduler is not None:
        raise ConfigError("give either --workers or --scheduler, not both")
    if scheduler is not None:
        try:
            from dask.distributed import Client
        except ImportError:  # pragma: no cover - depends on the environment
            raise ConfigError('--scheduler needs Dask: pip install "dirtcone[distributed]"') \
                from None
        client = Client(scheduler)
        try:
            yield client.get_executor()
        finally:
            client.close()
        return
    if workers is None or workers == 1:
        yield SerialExecutor()
        return
    if workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    pool = GuardedProcessPool(max_workers=workers, initializer=_worker_init,
                              initargs=(os.getpid(),))
    try:
        yield pool
    except BaseException:
        stop_workers(pool)       # Ctrl-C, SIGTERM, an error: the workers stop now
        raise
    else:
        pool.shutdown(wait=True)


# ----------------------------------------------------------------------------- workers
#
# A pool worker stops with its run: it ignores Ctrl-C (the terminal sends SIGINT to the
# whole process group; the run stops its workers itself, so no worker prints a traceback),
# and it stops on SIGTERM, and when its parent dies (SIGKILL included): Linux sends it
# SIGTERM then (prctl PR_SET_PDEATHSIG), and a thread polling os.getppid() does the same
# elsewhere. A worker busy in a task unwinds it (atomic writes remove their temporary
# files) and exits; one stuck in native code is ended within PARENT_DEATH_GRACE_S.

#: seconds between two checks of the parent's pid in a worker
PARENT_POLL_S = 0.5
#: seconds a worker whose parent died may take to unwind before it is ended
PARENT_DEATH_GRACE_S = 2.5

_busy = False            # this worker process runs a task (process-local, set by _in_worker)
_stopping = False        # this worker was asked to stop while busy (its exit timer runs)


class _WorkerStop(BaseException):
    """Raised in a busy worker on SIGTERM: unwinds its task (cleanups run), then exits."""


def _on_sigterm(signum, frame) -> None:
    """An idle worker exits at once; a busy one unwinds its task, and whatever stops the
    unwinding (a long native call, an exception handler in a library that swallows the
    stop, a second signal landing in a cleanup) it is ended PARENT_DEATH_GRACE_S later by
    a timer thread, so a worker never outlives a stop request (seen once in about a
    hundred runs: a worker that went back to waiting for work after its SIGTERM)."""
    global _stopping
    if not _busy:
        os._exit(128 + signal.SIGTERM)
    if not _stopping:
        _stopping = True
        _start_quiet_thread(_exit_after, (PARENT_DEATH_GRACE_S,), "dirtcone-stop-timer")
    raise _WorkerStop()


def _exit_after(seconds: float) -> None:
    time.sleep(seconds)
    os._exit(128 + signal.SIGTERM)


def _start_quiet_thread(target, args: tuple, name: str) -> None:
    """Start a daemon thread that never takes SIGTERM or SIGINT: a signal sent to the
    process then reaches the main thread, the only one where Python runs its handler (one
    taken by another thread leaves a main thread blocked in a lock or a pipe waiting)."""
    thread = threading.Thread(target=target, args=args, daemon=True, name=name)
    if hasattr(signal, "pthread_sigmask"):
        saved = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD_SIGNALS)
        try:
            thread.start()                     # the new thread inherits the blocked mask
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, saved)
    else:                                                    # pragma: no cover
        thread.start()


def signal_main_thread(signum: int) -> None:
    """Send ``signum`` to this process's main thread (where its Python handler runs)."""
    if hasattr(signal, "pthread_kill"):
        signal.pthread_kill(threading.main_thread().ident, signum)
    else:                                                    # pragma: no cover
        os.kill(os.getpid(), signum)


def _stop_again(hook):
    """A worker's ``unraisablehook``: a SIGTERM that lands while Python runs a weakref
    callback, a finaliser or an at-fork hook raises :class:`_WorkerStop` where Python can
    only print it ("Exception ignored in ...", a traceback) and go on. It is not printed;
    the signal is sent again 10 ms later, so that it stops the task at a normal point (as
    the CLI does for the run itself). Anything else goes to ``hook``."""
    def unraisable(info) -> None:
        if isinstance(info.exc_value, _WorkerStop):
            _start_quiet_thread(_resend_after, (0.01, signal.SIGTERM), "dirtcone-resend")
            return
        hook(info)
    return unraisable


def _resend_after(seconds: float, signum: int) -> None:
    time.sleep(seconds)
    signal_main_thread(signum)


def _set_parent_death_signal() -> None:
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):      # no prctl: the polling thread remains
        pass


def _watch_parent(parent_pid: int) -> None:
    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent_pid:
            break
    if not _stopping:                      # (not when PR_SET_PDEATHSIG's SIGTERM came first)
        signal_main_thread(signal.SIGTERM)
    time.sleep(PARENT_DEATH_GRACE_S)
    os._exit(128 + signal.SIGTERM)


def _worker_init(parent_pid: int) -> None:
    """Run in each pool worker when it starts; see the comment above."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)
    sys.unraisablehook = _stop_again(sys.unraisablehook)
    _set_parent_death_signal()
    _start_quiet_thread(_watch_parent, (parent_pid,), "dirtcone-parent-watch")
    # forked while the parent held SIGTERM/SIGINT (_signals_held): unblocked only now, so
    # that a pending one meets the worker's handlers, not the parent's
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _HELD_SIGNALS)
    if os.getppid() != parent_pid:         # the parent died before prctl took effect
        os._exit(128 + signal.SIGTERM)


def _in_worker(fn: Callable[..., Any], args: tuple, kwargs: dict) -> Any:
    global _busy
    try:
        _busy = True
        try:
            return fn(*args, **kwargs)
        finally:
            _busy = False
    except _WorkerStop:        # (also one raised in the finally above, before _busy is reset)
        os._exit(128 + signal.SIGTERM)


class GuardedProcessPool(ProcessPoolExecutor):
    """A process pool whose workers stop with the run (see :func:`stop_workers`)."""

    def submit(self, fn, /, *args, **kwargs):
        with _signals_held():
            return super().submit(_in_worker, fn, args, kwargs)


_HELD_SIGNALS = (signal.SIGTERM, signal.SIGINT)


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGTERM and SIGINT in the main thread while the pool forks a worker.

    ``submit`` forks the workers, and Python runs logging's at-fork hooks around
    ``os.fork``. The run turns SIGTERM into an exception; raised inside one of those
    hooks, Python can only print it ("Exception ignored in _releaseLock", a traceback on
    a killed run) and logging's lock stays held. Held here, the signal is delivered as
    this block ends, in plain code, and stops the run as usual. The workers unblock
    both signals when they start (:func:`_worker_init`)."""
    if (threading.current_thread() is not threading.main_thread()
            or not hasattr(signal, "pthread_sigmask")):
        yield
        return
    saved = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, saved)


def stop_workers(pool: ProcessPoolExecutor, timeout_s: float = PARENT_DEATH_GRACE_S + 1.0
                 ) -> None:
    """Cancel what has not started and stop the workers: SIGTERM (a busy worker unwinds
    its task, removing its temporary files, and ends itself within PARENT_DEATH_GRACE_S),
    then SIGKILL after ``timeout_s``. A worker ended before its unwinding finished can
    leave temporary files: the caller removes them (the run does, and the next run would)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            p.terminate()
    deadline = time.monotonic() + timeout_s
    for p in procs:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            p.join(max(0.0, deadline - time.monotonic()))
            if not has_exited(p):
                p.kill()
                p.join(1.0)


def has_exited(process) -> bool:
    """Whether a pool worker has exited, told by its sentinel (a pipe its exit closes).

    Not ``Process.is_alive()``: the pool's own manager thread also reaps its workers
    (``waitpid``), and a ``join``/``is_alive`` in another thread that loses that race gets
    ECHILD and reads a dead worker as alive until the manager stores its exit code."""
    from multiprocessing.connection import wait

    return process.exitcode is not None or bool(wait([process.sentinel], 0))
