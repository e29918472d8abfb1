"""``dirtcone run``: one command from a site folder to a field report.

Tasks (:mod:`dirtcone.pipeline.tasks`), each a stage of one site or one cone, run through a
``concurrent.futures.Executor`` (serial, ``--workers N`` processes, or ``--scheduler``
Dask), each submitted as soon as the tasks it needs have finished, cached by a hash of
their inputs and options so that ``--resume`` skips what is current:

field site: ``weather`` (station log -> aws.nc; first, as it takes seconds: a station log
that cannot be used fails the site before hours of tracking) -> ``track`` (frames ->
stabilisation.csv, tracks.csv, qa/) -> ``melt`` (melt model fitted to the tracked z_ice, or to a stake
series -> melt_fit.json) -> ``cone`` for each cone (its solar cone model with delta and
<Phi~> from the melt fit, f fitted to its tracked H(z_ice), the uncertainty band) ->
``cones`` (cones.csv, cones_summary.json) -> ``report`` (report.html).

lab site: ``lab`` (theta, or the site's ``[model] fit``, fitted to measured H, e_t, z_ice)
-> ``report``.

Either kind, when the site file has ``[simulation]``: ``simulate`` (the 2D DEM-thermal
simulator -> simulation/sim.nc, summary.json, profiles.png), independent of the site's
data, so it runs (and may fail) on its own; the report shows it.

A failing stage of one site is reported (in the log, the report and the return value)
and the other sites go on; the later stages of that site are skipped and their earlier
outputs moved aside (DIR/.dirtcone/stale/), so that the report shows nothing stale. A
failing cone is reported as ``cones[SITE/CONE]`` and the site's other cones go on.

The stages are declared in :mod:`dirtcone.pipeline.stages`, the files they write in
:mod:`dirtcone.pipeline.outputs`, the graph built from them in
:mod:`dirtcone.pipeline.graph`, and every check made before anything is written in
:mod:`dirtcone.pipeline.preflight`; this module holds the run: the lock, the log, the
scheduling of the graph's tasks and the run's provenance record.
"""

from __future__ import annotations

import datetime as _dt
import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dirtcone import __version__
from dirtcone.errors import ConfigError, DirtconeError, Terminated
from dirtcone.executors import make_executor
from dirtcone.io import (
    check_inside,
    out_lock,
    remove_temp_files,
    sha256_file,
    unique_file_names,
    write_json,
)
from dirtcone.pipeline import outputs as registry
from dirtcone.pipeline.graph import Node, retire_downstream, run_graph, site_nodes
from dirtcone.pipeline.graph import make_task as _make_task
from dirtcone.pipeline.preflight import (
    check_out_dir,
    check_own_folders,
    check_run_options,
    load_sites,
    refuse_other_sites,
    refuse_overwriting_inputs,
)
from dirtcone.pipeline.site import SiteFile, resolved_config
from dirtcone.pipeline.tasks import TaskResult, TaskRunner, manifest_path, retire

log = logging.getLogger(__name__)

@dataclass
class RunResult:
    out_dir: Path
    sites: dict[str, Path]                 #: site name -> its output folder
    results: list[TaskResult] = field(default_factory=list)
    #: "stage[site]" (or "cones[site/cone]" for one cone) -> error
    failed: dict[str, str] = field(default_factory=dict)
    interrupted: bool = False

    @property
    def ok(self) -> bool:
        return not self.failed and not self.interrupted



def run_sites(site_paths: Sequence[str | os.PathLike], out_dir: str | os.PathLike, *,
              workers: int | None = None, scheduler: str | None = None, resume: bool = False,
              quiet: bool = False, force: bool = False,
              command: str | None = None) -> RunResult:
    """Run every stage for every site; see the module docstring.

    ``command``: the command line the outputs' provenance records (the CLI's parsed
    arguments; default ``dirtcone run SITE``); not part of any stage's cache key.

    Before anything is written: the options are checked (``workers`` >= 1, the scheduler
    answers), every site file and the files it names are checked, no input may be an
    output, and a DIR that holds another set of sites is refused unless ``force``. Before
    a stage runs again, the outputs of its previous run are moved to DIR/.dirtcone/stale/;
    so are those of stages that do not run this time (an earlier stage of the site failed):
    whatever sits in DIR after the run is current.
    """
    t_start = time.perf_counter()
    check_run_options(workers, scheduler)
    out_dir = Path(out_dir)
    check_out_dir(out_dir)
    sites = load_sites(site_paths)
    multi = len(sites) > 1
    folders = unique_file_names({s.name: f"{s.path} [site] name" for s in sites},
                                what="site")
    out_of = {s.name: (out_dir / folders[s.name] if multi else out_dir) for s in sites}
    for s in sites:
        check_inside(out_of[s.name], out_dir, what=f"the output folder of site {s.name!r}")
        for cone in s.cone_models:
            check_inside(registry.CONE_WORK.at(out_of[s.name], cone), out_dir,
                         what=f"the work file of cone {cone!r}")
    refuse_overwriting_inputs(sites, out_of, out_dir)
    check_own_folders(out_of, out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out_dir}: cannot create it ({exc.strerror}): give "
                          f"another folder") from None
    lock = out_lock(out_dir)
    lock.acquire()           # one run per DIR: a second one is refused at once
    try:
        return _run_locked(sites, out_dir, out_of, workers=workers, scheduler=scheduler,
                           command=command,
                           resume=resume, quiet=quiet, force=force, t_start=t_start)
    finally:
        lock.release()


def _remove_unfinished(out_dir: Path, out_of: dict[str, Path]) -> list[Path]:
    """Remove the temporary files of unfinished writes in DIR (the lock is held)."""
    removed = remove_temp_files([*out_of.values(), *(o / d for o in out_of.values()
                                                     for d in ("qa", "simulation"))])
    removed += remove_temp_files([out_dir / ".dirtcone", out_dir / "logs"], recursive=True)
    removed += remove_temp_files([out_dir])
    return removed


def _run_locked(sites: list[SiteFile], out_dir: Path, out_of: dict[str, Path], *,
                workers: int | None, scheduler: str | None, resume: bool, quiet: bool,
                force: bool, t_start: float, command: str | None = None) -> RunResult:
    """The run proper, while this process holds DIR's lock."""
    # what a killed run was writing (nobody else writes here while the lock is held)
    removed = _remove_unfinished(out_dir, out_of)
    previous = refuse_other_sites(out_dir, sites, force)
    for o in out_of.values():
        try:
            o.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"--out {out_dir}: cannot create {o} ({exc.strerror}): give "
                              f"another folder") from None
    handler, log_path, saved_level = _start_log(out_dir)
    cache_dir, stale_dir = out_dir / ".dirtcone" / "cache", out_dir / ".dirtcone" / "stale"
    result = RunResult(out_dir, out_of)
    timings: dict[str, dict[str, float]] = {s.name: {} for s in sites}
    cached: dict[str, list[str]] = {s.name: [] for s in sites}
    warned: dict[str, list[str]] = {s.name: [] for s in sites}    # the stages' warnings
    import sys

    on_terminal = not quiet and sys.stderr.isatty()
    # per-frame bars only where they can be read: a terminal, one site at a time
    show_progress = on_terminal and workers in (None, 1) and scheduler is None
    nodes = [n for s in sites for n in site_nodes(s)]
    by_label = {n.label: n for n in nodes}
    error = None
    log.info("dirtcone %s run of %s into %s (workers=%s, scheduler=%s, resume=%s)",
             __version__, ", ".join(str(s.path) for s in sites), out_dir, workers, scheduler,
             resume)
    if removed:
        log.warning("removed %d unfinished file(s) of an interrupted run: %s", len(removed),
                    ", ".join(str(p.relative_to(out_dir)) for p in removed))

    def make_task(node: Node):
        s = node.site
        works = errors = run_info = None
        if node.stage.gathers is not None:      # the per-cone results it gathers
            deps = [by_label[d] for d in node.deps if by_label[d].stage.name
                    == node.stage.gathers]
            works = {d.cone: str(registry.CONE_WORK.at(out_of[s.name], d.cone)) for d in deps
                     if d.state in ("done", "cached")}
            errors = {d.cone: result.failed.get(f"cones[{s.name}/{d.cone}]", "not run")
                      for d in deps if d.state not in ("done", "cached")}
        if node.stage.run_record:
            run_info = {"timings_s": timings[s.name], "cached": cached[s.name],
                        # (a failed cone is in cones_summary.json, which the report reads)
                        "failed": {k: v for k, v in result.failed.items()
                                   if k.endswith(f"[{s.name}]")},
                        "log": str(log_path), "version": __version__,
                        "warnings": list(dict.fromkeys(warned[s.name]))}
        return _make_task(node, out_of[s.name], works=works, errors=errors,
                          run_info=run_info,
                          options={"progress": show_progress, "command": command})

    def record(node: Node, r: TaskResult) -> None:
        node.state = r.status
        result.results.append(r)
        name = node.stage.name if node.cone is None else f"{node.stage.name} {node.cone}"
        timings[node.site.name][name] = r.seconds
        if r.status == "cached":
            cached[node.site.name].append(name)
        if r.status == "failed":
            first = r.error.splitlines()[0]
            key = (f"cones[{node.site.name}/{node.cone}]" if node.cone is not None
                   else node.label)
            result.failed[key] = first
        elif isinstance(r.value, dict):
            # stages run in workers: their warnings reach this log through the result
            # (a cached stage's too, so a resumed run says it again)
            for w in r.value.get("warnings", []):
                log.warning("site %s, stage %s: %s", node.site.name, node.stage.name, w)
                warned[node.site.name].append(str(w))

    def retire_interrupted(node: Node) -> None:
        retire(make_task(node), cache_dir, stale_dir, out_dir)
        log.info("%s not run (interrupted) after a stage it reads ran: its earlier outputs "
                 "moved aside", node.label)

    def retire_skipped(node: Node) -> None:
        retire(make_task(node), cache_dir, stale_dir, out_dir)
        log.info("%s skipped: an earlier stage failed", node.label)

    bar = None
    try:
        with make_executor(workers=workers, scheduler=scheduler) as ex:
            runner = TaskRunner(ex, cache_dir=cache_dir, resume=resume, stale_dir=stale_dir,
                                root=out_dir)
            if on_terminal and not show_progress and len(nodes) >= 2:
                from tqdm import tqdm

                bar = tqdm(total=len(nodes), desc="tasks", unit="task", leave=False)
            running: dict = {}
            try:
                run_graph(nodes, by_label, runner, running, make_task, record,
                           retire_skipped, bar)
            except BaseException:
                runner.cancel()             # what has not started is not started
                raise
    except KeyboardInterrupt as exc:
        result.interrupted = True
        how = "SIGTERM" if isinstance(exc, Terminated) else "Ctrl-C"
        error = f"interrupted ({how})"
        log.error("interrupted (%s) after %d task(s); the stages finished are kept: "
                  "rerun with --resume", how, len(result.results))
        retire_downstream(nodes, retire_interrupted, lambda node, exc: log.warning(
            "%s: earlier outputs not moved aside: %s", node.label, exc))
        # a worker ended before its task had unwound can leave a temporary file behind
        # (the workers have stopped: the executor is closed)
        left = _remove_unfinished(out_dir, out_of)
        if left:
            log.info("removed %d unfinished file(s) of the stopped tasks: %s", len(left),
                     ", ".join(str(p.relative_to(out_dir)) for p in left))
        raise
    except BaseException as exc:
        error = f"{type(exc).__name__}: {exc}"
        log.error("the run stopped: %s", error)
        raise
    finally:
        if bar is not None:
            bar.close()
        try:
            _write_provenance(out_dir, sites, result, timings, cached,
                              time.perf_counter() - t_start, previous, error)
        finally:
            _stop_log(handler, saved_level)
    return result


def _write_provenance(out_dir, sites, result, timings, cached, wall_s, previous,
                      error) -> None:
    """DIR/provenance.json: written when a task ran (merged with the previous record of the
    same sites for the stages not run again); otherwise only the previous record's
    ``last_run`` says what happened."""
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    last_run = {"created_utc": now, "interrupted": result.interrupted, "error": error,
                "n_tasks": len(result.results)}
    if not result.results and previous is not None:
        write_json(out_dir / "provenance.json", {**previous, "last_run": last_run})
        return
    # (no task finished and no earlier record: a record of this run all the same, so that
    # an interrupted run is never silent)
    # the previous record's entries for stages still current (their record is there)
    stages = {}
    for name, entry in (previous or {}).get("stages", {}).items():
        stage, _, entity = name.partition("[")
        if entry.get("status") != "failed" and _manifest_exists(out_dir, stage,
                                                                 entity.rstrip("]")):
            stages[name] = entry
    for r in result.results:
        stages[f"{r.stage}[{r.entity}]"] = {
            "status": r.status, "seconds": r.seconds, "key": r.key,
            "inputs_sha256": r.inputs_sha256,
            "error": r.error.splitlines()[0] if r.error else None}
    inputs = {}
    for s in sites:
        inputs[str(s.path)] = sha256_file(s.path)
    for entry in stages.values():
        inputs.update(entry.get("inputs_sha256") or {})
    resolved = {}
    for s in sites:
        try:
            resolved[s.name] = resolved_config(s)
        except DirtconeError as exc:        # a file vanished since the start
            resolved[s.name] = {"error": str(exc)}
    write_json(out_dir / "provenance.json", {
        "software": "dirtcone", "version": __version__, "created_utc": now,
        # (paths relative to DIR: a copied or moved DIR still names the same files)
        "paths": "relative to --out",
        "sites": {s.name: {"site_file": _from_out(s.path, out_dir),
                           "site_file_absolute": str(s.path.resolve()), "kind": s.kind,
                           "config": _plain_config(s.data),
                           "resolved_config": resolved[s.name],
                           "output": _from_out(result.sites[s.name], out_dir)}
                  for s in sites},
        "inputs_sha256": inputs,
        "stages": stages,
        "seeds": {s.name: {"melt_bootstrap": s.melt.seed, "band": 0} for s in sites},
        "timings_s": timings, "cached": cached, "wall_s": wall_s,
        "tasks": [{"stage": r.stage, "site": r.entity, "status": r.status,
                   "seconds": r.seconds} for r in result.results],
        "failed": result.failed, "interrupted": result.interrupted, "error": error,
        "last_run": last_run,
    })


def _from_out(path: Path, out_dir: Path) -> str:
    """``path`` relative to DIR (POSIX form), as the provenance records it."""
    return Path(os.path.relpath(os.path.abspath(path), os.path.abspath(out_dir))).as_posix()


def _manifest_exists(out_dir: Path, stage: str, entity: str) -> bool:
    return manifest_path(out_dir / ".dirtcone" / "cache", stage, entity).is_file()


def _plain_config(data) -> dict:
    from dirtcone.config import to_mapping

    return to_mapping(dict(data))


def _start_log(out_dir: Path) -> tuple[logging.Handler, Path, int]:
    """A log file for this run (its own name: time to the microsecond and the pid) on the
    "dirtcone" logger at INFO; returns the handler, the path and the logger's old level."""
    logs = out_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S.%f")
    path = logs / f"run-{stamp}-{os.getpid()}.log"
    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setLevel(logging.INFO)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger("dirtcone")
    saved = root.level
    root.addHandler(handler)
    if root.level == logging.NOTSET or root.level > logging.INFO:
        root.setLevel(logging.INFO)
    return handler, path, saved


def _stop_log(handler: logging.Handler, saved_level: int) -> None:
    root = logging.getLogger("dirtcone")
    root.removeHandler(handler)
    handler.close()
    root.setLevel(saved_level)
