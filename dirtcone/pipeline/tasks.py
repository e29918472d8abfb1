"""Tasks over many entities (sites, cones, simulation runs), OGGM-style.

A task is a plain, picklable, top-level function of one entity that writes its outputs
(atomically) and returns a small JSON-ready value. :func:`run_tasks` submits them to any
``concurrent.futures.Executor`` (see :mod:`dirtcone.executors`) and, for each one:

- computes a **key**: a hash of the task's name, entity, keyword arguments, the contents of
  its input files and dirtcone's version;
- **skips** it when ``resume`` is on and a manifest with the same key says its outputs were
  written (and they are still there, unchanged);
- records a **failure per entity** instead of stopping the batch (unless
  ``stop_on_error``), with the error message;
- writes the manifest only after the task succeeded, so an interrupted run loses nothing
  already written and redoes only what was not finished.
"""

from __future__ import annotations

import logging
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dirtcone import __version__
from dirtcone.errors import DirtconeError
from dirtcone.io import sha256_file, sha256_json, write_json

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Task:
    """One unit of work: ``func(**kwargs)`` for one entity."""

    stage: str
    entity: str
    func: Callable[..., Any]
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    inputs: Sequence[str | os.PathLike] = ()     #: files whose contents enter the key
    outputs: Sequence[str | os.PathLike] = ()    #: files the task writes
    #: keyword arguments that do not change the result (progress display): not in the key
    options: Mapping[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return f"{self.stage}[{self.entity}]"

    def key(self) -> str:
        return sha256_json({
            "stage": self.stage, "entity": self.entity, "version": __version__,
            "func": f"{self.func.__module__}.{self.func.__qualname__}",
            "kwargs": _plain(self.kwargs),
            "inputs": {str(p): sha256_file(p) for p in self.inputs if Path(p).is_file()},
        })


@dataclass
class TaskResult:
    stage: str
    entity: str
    status: str              #: "done", "cached" or "failed"
    seconds: float
    value: Any = None
    error: str | None = None


def _plain(obj: Any) -> Any:
    from dirtcone.config import to_mapping

    obj = to_mapping(obj)
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, os.PathLike):
        return str(obj)
    return obj


def _manifest_path(cache_dir: Path, task: Task) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in task.entity)
    return cache_dir / f"{task.stage}-{safe}.json"


def _is_current(task: Task, key: str, cache_dir: Path) -> tuple[bool, Any]:
    import json

    path = _manifest_path(cache_dir, task)
    if not path.is_file():
        return False, None
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError):
        return False, None
    if manifest.get("key") != key:
        return False, None
    for out, digest in manifest.get("outputs", {}).items():
        if not Path(out).is_file() or sha256_file(out) != digest:
            return False, None
    return True, manifest.get("value")


def _call(func, kwargs):
    """Run in the worker: time it, and turn an exception into a message (picklable)."""
    t0 = time.perf_counter()
    try:
        value = func(**kwargs)
        return "done", value, None, time.perf_counter() - t0
    except DirtconeError as exc:             # a user-facing problem: its message suffices
        return "failed", None, f"{type(exc).__name__}: {exc}", time.perf_counter() - t0
    except Exception as exc:                 # a bug: keep the traceback for the log
        return ("failed", None, f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}",
                time.perf_counter() - t0)


def run_tasks(tasks: Iterable[Task], executor: Executor, *, cache_dir: str | os.PathLike,
              resume: bool = True, stop_on_error: bool = False, progress: bool | None = None,
              description: str = "tasks") -> list[TaskResult]:
    """Run tasks through ``executor``; see the module docstring. Results keep task order."""
    tasks = list(tasks)
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    results: list[TaskResult | None] = [None] * len(tasks)
    keys = {}
    futures = {}
    for i, task in enumerate(tasks):
        key = task.key()
        keys[i] = key
        if resume:
            current, value = _is_current(task, key, cache_dir)
            if current:
                log.info("%s is current: skipped", task.label)
                results[i] = TaskResult(task.stage, task.entity, "cached", 0.0, value)
                continue
        futures[executor.submit(_call, task.func, {**task.kwargs, **task.options})] = i
    show = (sys.stderr.isatty() if progress is None else progress) and bool(futures)
    bar = None
    if show:
        from tqdm import tqdm
        bar = tqdm(total=len(futures), desc=description, unit="task", leave=False)
    try:
        for fut in as_completed(futures):
            i = futures[fut]
            task = tasks[i]
            status, value, error, seconds = fut.result()
            results[i] = TaskResult(task.stage, task.entity, status, seconds, value, error)
            if status == "done":
                write_json(_manifest_path(cache_dir, task), {
                    "key": keys[i], "stage": task.stage, "entity": task.entity,
                    "seconds": seconds, "value": value,
                    "outputs": {str(p): sha256_file(p) for p in task.outputs
                                if Path(p).is_file()}})
                log.info("%s done in %.2f s", task.label, seconds)
            else:
                log.error("%s failed: %s", task.label, error)
                if stop_on_error:
                    raise DirtconeTaskError(f"{task.label} failed: {error.splitlines()[0]}")
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return [r for r in results if r is not None]


class DirtconeTaskError(DirtconeError, RuntimeError):
    """A task failed and the run was asked to stop on the first error."""
