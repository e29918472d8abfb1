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
  already written and redoes only what was not finished;
- before a task runs again, moves the outputs of its previous run aside (to
  ``stale_dir``), so that no file of an earlier run sits beside the new ones as if it were
  current when the task fails or is interrupted (:func:`retire`).

A task's value may list, under ``"outputs"``, files it wrote beyond the declared
``outputs`` (a tracker's QA figures): they enter the manifest too. Log records that a task
emits in another process (a process pool, a Dask worker) come back with its result and are
logged again here, so that the run's log file has them.

When the runner is used: for every batch over entities that write files of their own
(``dirtcone run``'s stages of each site and cone, ``dirtcone sweep``'s runs), so that each
gets a key, a manifest, ``--resume`` and a failure of its own. Work split inside one task
(``timelapse.process.run_stabilize``'s batches of frames) stays plain futures on the same
executor: a frame has no outputs of its own to cache.
"""

from __future__ import annotations

import logging
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dirtcone import __version__
from dirtcone.errors import DirtconeError
from dirtcone.io import name_chars, read_json_if_present, sha256_file, sha256_json, write_json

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

    def input_digests(self) -> dict[str, str]:
        """SHA-256 of each input file that exists."""
        return {str(p): sha256_file(p) for p in self.inputs if Path(p).is_file()}

    def key(self, digests: Mapping[str, str] | None = None,
            root: str | os.PathLike | None = None) -> str:
        """The hash of what decides the task's result. With ``root`` (the run's --out),
        every path inside it enters as ``<out>/REL``: a copied or moved output folder has
        the same keys, so ``--resume`` there finds its tasks current."""
        digests = self.input_digests() if digests is None else digests
        kwargs = dict(self.kwargs)
        if root is not None and isinstance(kwargs.get("site_path"), (str, os.PathLike)):
            # (however the site file was spelt on the command line)
            kwargs["site_path"] = os.path.abspath(kwargs["site_path"])
        return sha256_json({
            "stage": self.stage, "entity": self.entity, "version": __version__,
            "func": f"{self.func.__module__}.{self.func.__qualname__}",
            "kwargs": _plain(kwargs, root),
            "inputs": {_input_name(k, root): v for k, v in digests.items()},
        })


@dataclass
class TaskResult:
    stage: str
    entity: str
    status: str              #: "done", "cached" or "failed"
    seconds: float           #: a cached task's: the seconds of the run that made it
    value: Any = None
    error: str | None = None
    inputs_sha256: dict[str, str] = field(default_factory=dict)
    key: str | None = None


def _plain(obj: Any, root: str | os.PathLike | None = None) -> Any:
    from dirtcone.config import to_mapping

    obj = to_mapping(obj)
    if isinstance(obj, Mapping):
        return {str(k): _plain(v, root) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v, root) for v in obj]
    if isinstance(obj, os.PathLike):
        obj = str(obj)
    if isinstance(obj, str) and root is not None:
        return _in_root(obj, root)
    return obj


def _in_root(text: str, root: str | os.PathLike | None) -> str:
    """``text`` with a leading ``root`` (as given, or absolute) replaced by ``<out>``."""
    if root is None:
        return str(text)
    text = str(text)
    for prefix in dict.fromkeys([str(Path(root)), os.path.abspath(root)]):
        if text == prefix:
            return "<out>"
        if text.startswith(prefix + os.sep):
            return "<out>/" + Path(text[len(prefix) + 1:]).as_posix()
    return text


def _input_name(path: str, root: str | os.PathLike | None) -> str:
    """An input's name in a key: ``<out>/REL`` inside ``root``, else its absolute path."""
    if root is None:
        return str(path)
    named = _in_root(path, root)
    return named if named.startswith("<out>") else _in_root(os.path.abspath(path), root)


#: the manifests' format: output paths relative to the folder they lie in (--out). A
#: manifest without it (paths relative to the working directory of the run that wrote it)
#: is never current and its outputs are never moved: they may be anyone's files.
MANIFEST_PATHS = "relative to --out"


def relative_to_root(path: str | os.PathLike, root: str | os.PathLike) -> str | None:
    """``path`` relative to ``root`` (POSIX form) when it lies inside it, links of its
    folders followed (the file itself may be a link: it is the link that is ours); None
    when it does not."""
    real_root = os.path.realpath(root)
    path = Path(path)
    parent = os.path.realpath(path.parent if str(path.parent) else ".")
    real = os.path.join(parent, path.name)
    if real == real_root or not real.startswith(real_root.rstrip(os.sep) + os.sep):
        return None
    return Path(os.path.relpath(real, real_root)).as_posix()


def _manifest_outputs(manifest: Mapping, root: str | os.PathLike | None) -> dict | None:
    """The manifest's outputs as {path: digest}, or None when one of them is not a file of
    ``root`` (an absolute path, ``..``, a link out of it) or the manifest is of the old
    format: such a manifest is not trusted."""
    outputs = manifest.get("outputs", {})
    if root is None:
        return {Path(k): v for k, v in outputs.items()}
    if manifest.get("paths") != MANIFEST_PATHS:
        return None
    out = {}
    for rel, digest in outputs.items():
        parts = Path(rel).parts
        if Path(rel).is_absolute() or ".." in parts or not parts:
            return None
        path = Path(root) / rel
        if relative_to_root(path, root) is None:
            return None
        out[path] = digest
    return out


def manifest_path(cache_dir: Path, stage: str, entity: str) -> Path:
    """The manifest of one stage of one entity. An entity ``SITE/CONE`` is named by its
    parts' file names joined by ``~`` (which no file name holds), so that no two entities
    share a manifest (``a/b_c`` and ``a_b/c`` do not)."""
    safe = "~".join(name_chars(part) for part in entity.split("/"))
    return Path(cache_dir) / f"{stage}-{safe}.json"


def _manifest_path(cache_dir: Path, task: Task) -> Path:
    return manifest_path(cache_dir, task.stage, task.entity)


def _read_manifest(cache_dir: Path, task: Task) -> dict | None:
    manifest = read_json_if_present(_manifest_path(cache_dir, task))
    return manifest if isinstance(manifest, dict) else None


def _is_current(task: Task, key: str, cache_dir: Path,
                root: str | os.PathLike | None = None) -> tuple[bool, dict | None]:
    manifest = _read_manifest(cache_dir, task)
    if manifest is None or manifest.get("key") != key:
        return False, None
    outputs = _manifest_outputs(manifest, root)
    if outputs is None:
        return False, None
    for out, digest in outputs.items():
        if not out.is_file() or sha256_file(out) != digest:
            return False, None
    return True, manifest


def retire(task: Task, cache_dir: str | os.PathLike,
           stale_dir: str | os.PathLike | None = None,
           root: str | os.PathLike | None = None) -> list[Path]:
    """Move the outputs of the task's previous run (its declared outputs and those its
    manifest lists) to ``stale_dir``/STAGE-ENTITY/ (or delete them when ``stale_dir`` is
    None) and remove its manifest: nothing of an earlier run is left to look current.
    Returns the files moved.

    With ``root`` (the run's --out) only files inside it are touched (a path that leaves
    it, through ``..``, an absolute path or a linked folder, is left alone, and a
    manifest of the old format lists nothing), and ``stale_dir`` must resolve inside it."""
    from dirtcone.io import check_inside

    cache_dir = Path(cache_dir)
    manifest = _read_manifest(cache_dir, task) or {}
    listed = _manifest_outputs(manifest, root) or {}
    paths = {Path(p) for p in task.outputs} | set(listed)
    moved = []
    target = None
    if stale_dir is not None:
        target = Path(stale_dir) / _manifest_path(Path(), task).stem
        if root is not None:
            check_inside(stale_dir, root, what="the folder of earlier outputs")
    for p in sorted(paths):
        rel = None if root is None else relative_to_root(p, root)
        if root is not None and rel is None:
            log.warning("%s: %s lies outside --out %s: left alone", task.label, p, root)
            continue
        if not p.is_file():
            continue
        if target is None:
            p.unlink()
        else:
            dest = target / (rel if rel is not None else Path(p.parent.name) / p.name)
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(p, dest)
        moved.append(p)
    _manifest_path(cache_dir, task).unlink(missing_ok=True)
    if moved:
        log.info("%s: %d earlier output(s) moved aside to %s", task.label, len(moved),
                 target or "(deleted)")
    return moved


class _Capture(logging.Handler):
    def __init__(self):
        super().__init__(logging.INFO)
        self.records: list[tuple[str, int, str]] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append((record.name, record.levelno, record.getMessage()))


def _call(func, kwargs, parent_pid: int | None = None):
    """Run in the worker: time it, and turn an exception into a message (picklable).

    In another process than ``parent_pid``, the "dirtcone" loggers' records are captured
    (and not written by handlers the worker may have inherited) and returned."""
    t0 = time.perf_counter()
    capture = None
    root = logging.getLogger("dirtcone")
    saved = (list(root.handlers), root.level, root.propagate)
    if parent_pid is not None and os.getpid() != parent_pid:
        capture = _Capture()
        root.handlers = [capture]
        root.propagate = False
        if root.level == logging.NOTSET or root.level > logging.INFO:
            root.setLevel(logging.INFO)
    try:
        value = func(**kwargs)
        out = "done", value, None
    except DirtconeError as exc:             # a user-facing problem: its message suffices
        out = "failed", None, f"{type(exc).__name__}: {exc}"
    except Exception as exc:                 # a bug: keep the traceback for the log
        out = ("failed", None, f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}")
    finally:
        if capture is not None:
            root.handlers, _, root.propagate = saved
            root.setLevel(saved[1])
    return (*out, time.perf_counter() - t0, capture.records if capture else [])


def _outputs_of(task: Task, value: Any) -> list[Path]:
    paths = [Path(p) for p in task.outputs]
    if isinstance(value, Mapping):
        paths += [Path(p) for p in value.get("outputs", [])]
    return sorted({p for p in paths if p.is_file()})


class TaskRunner:
    """Start tasks on an executor one by one, as their inputs become ready (a pipeline's
    chain), and finish them as they complete; :func:`run_tasks` runs a batch with it.

    :meth:`start` returns a :class:`TaskResult` for a task that is current (``resume``) or
    the future of its run; :meth:`finish` turns a completed future into its TaskResult
    (the manifest written, the worker's log records logged here)."""

    def __init__(self, executor: Executor, *, cache_dir: str | os.PathLike,
                 resume: bool = True, stale_dir: str | os.PathLike | None = None,
                 root: str | os.PathLike | None = None):
        self.executor = executor
        self.cache_dir = Path(cache_dir)
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        self.resume = resume
        self.stale_dir = stale_dir
        #: the output folder the tasks write in (--out): the manifests' paths are relative
        #: to it, and nothing outside it is moved
        self.root = root
        self._started: dict[Any, tuple[Task, dict[str, str], str]] = {}

    def start(self, task: Task):
        digests = task.input_digests()
        key = task.key(digests, self.root)
        if self.resume:
            current, manifest = _is_current(task, key, self.cache_dir, self.root)
            if current:
                log.info("%s is current: skipped", task.label)
                return TaskResult(task.stage, task.entity, "cached",
                                  float(manifest.get("seconds", 0.0)), manifest.get("value"),
                                  None, manifest.get("inputs_sha256", digests), key)
        retire(task, self.cache_dir, self.stale_dir, self.root)
        fut = self.executor.submit(_call, task.func, {**task.kwargs, **task.options},
                                   os.getpid())
        self._started[fut] = (task, digests, key)
        return fut

    def finish(self, fut) -> TaskResult:
        task, digests, key = self._started.pop(fut)
        status, value, error, seconds, records = fut.result()
        for name, level, message in records:
            logging.getLogger(name).log(level, "[worker] %s", message)
        result = TaskResult(task.stage, task.entity, status, seconds, value, error, digests,
                            key)
        if status == "done":
            write_json(_manifest_path(self.cache_dir, task), {
                "key": key, "stage": task.stage, "entity": task.entity,
                "seconds": seconds, "value": value, "inputs_sha256": digests,
                **self._manifest_outputs(task, value)})
            log.info("%s done in %.2f s", task.label, seconds)
        else:
            log.error("%s failed: %s", task.label, error)
        return result

    def _manifest_outputs(self, task: Task, value: Any) -> dict:
        paths = _outputs_of(task, value)
        if self.root is None:
            return {"outputs": {str(p): sha256_file(p) for p in paths}}
        outputs = {}
        for p in paths:
            rel = relative_to_root(p, self.root)
            if rel is None:
                log.warning("%s: output %s lies outside --out %s: not recorded", task.label,
                            p, self.root)
                continue
            outputs[rel] = sha256_file(p)
        return {"paths": MANIFEST_PATHS, "outputs": outputs}

    def cancel(self) -> None:
        for fut in list(self._started):
            fut.cancel()


def run_tasks(tasks: Iterable[Task], executor: Executor, *, cache_dir: str | os.PathLike,
              resume: bool = True, stop_on_error: bool = False, progress: bool | None = None,
              description: str = "tasks", stale_dir: str | os.PathLike | None = None,
              window: int | None = None,
              root: str | os.PathLike | None = None) -> list[TaskResult]:
    """Run tasks through ``executor``; see the module docstring. Results keep task order.

    ``progress``: a bar on stderr (None: when stderr is a terminal; never for fewer than two
    tasks). ``stale_dir``: where the outputs of a task's previous run go before it runs
    again (None: they are deleted). ``window``: at most this many tasks submitted and not
    yet finished (None: all at once); with ``stop_on_error`` the tasks after a failure that
    the window kept back are never started. On a stop, the :class:`DirtconeTaskError`
    carries ``results`` (one per task, None for a task not finished) and ``unfinished``
    (the indices of tasks started but not collected)."""
    tasks = list(tasks)
    if window is not None and window < 1:
        raise ValueError(f"window must be at least 1, got {window}")
    runner = TaskRunner(executor, cache_dir=cache_dir, resume=resume, stale_dir=stale_dir,
                        root=root)
    results: list[TaskResult | None] = [None] * len(tasks)
    futures: dict[Any, int] = {}
    show = (sys.stderr.isatty() if progress is None else progress) and len(tasks) >= 2
    bar = None
    if show:
        from tqdm import tqdm
        bar = tqdm(total=len(tasks), desc=description, unit="task", leave=False)
    todo = iter(range(len(tasks)))
    exhausted = False

    def fill() -> None:
        nonlocal exhausted
        while not exhausted and (window is None or len(futures) < window):
            i = next(todo, None)
            if i is None:
                exhausted = True
                return
            started = runner.start(tasks[i])
            if isinstance(started, TaskResult):
                results[i] = started
                if bar is not None:
                    bar.update(1)
            else:
                futures[started] = i

    try:
        fill()
        while futures:
            finished, _ = wait(list(futures), return_when=FIRST_COMPLETED)
            for fut in finished:
                i = futures.pop(fut)
                results[i] = runner.finish(fut)
                if bar is not None:
                    bar.update(1)
                if results[i].status == "failed" and stop_on_error:
                    error = DirtconeTaskError(f"{tasks[i].label} failed: "
                                              f"{results[i].error.splitlines()[0]}")
                    error.results = list(results)
                    error.unfinished = sorted(futures.values())
                    raise error
            fill()
    except BaseException:
        runner.cancel()
        raise
    finally:
        if bar is not None:
            bar.close()
    return [r for r in results if r is not None]


class DirtconeTaskError(DirtconeError, RuntimeError):
    """A task failed and the run was asked to stop on the first error (``results``: one
    per task, None where it did not finish; ``unfinished``: started, not collected)."""

    results: list[TaskResult | None]
    unfinished: list[int]

    def __init__(self, *args):
        super().__init__(*args)
        self.results = []
        self.unfinished = []
