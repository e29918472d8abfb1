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
    with ProcessPoolExecutor(max_workers=workers) as pool:
        yield pool
