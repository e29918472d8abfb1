"""The run's task graph, built from the stage declarations of
:mod:`dirtcone.pipeline.stages`, and the loop that runs it.

Each site gives one node per stage that :meth:`~dirtcone.pipeline.stages.Stage.runs_for`
it (one per cone for a per-cone stage); a node depends on the nodes of the stages its
declaration runs after. :func:`run_graph` starts every node whose dependencies have
finished as soon as they have (no barrier per stage: one site's weather runs beside
another's track).
"""

from __future__ import annotations

from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dirtcone.pipeline import stages as _stages
from dirtcone.pipeline.site import SiteFile
from dirtcone.pipeline.stages import Stage
from dirtcone.pipeline.tasks import Task, TaskResult, TaskRunner

#: the [melt] keys of the station's own ablation sensor (the weather stage reads them)
SENSOR_KEYS = ("ablation_column", "ablation_sensor", "reset_threshold_m",
               "max_reset_gap_hours")


def declared_stages() -> tuple[Stage, ...]:
    """The stages of a run (read when the run starts, so that a stage added to
    :data:`dirtcone.pipeline.stages.STAGES` takes part)."""
    return _stages.STAGES


@dataclass
class Node:
    """One task of the run's graph: a stage of a site (or of one of its cones)."""

    site: SiteFile
    stage: Stage
    label: str
    deps: tuple[str, ...]
    cone: str | None = None
    state: str = "pending"      # running, done, cached, failed, skipped

    @property
    def needs(self) -> str:
        return self.stage.needs


def site_nodes(site: SiteFile, stages: tuple[Stage, ...] | None = None) -> list[Node]:
    """The nodes of one site, each after the nodes it depends on (otherwise in the
    declarations' order). A stage that runs after a stage the site does not have (a lab
    site's "cone") depends on nothing for it; ``after`` naming no declared stage, or a
    cycle, is a ValueError (a programming error in the declarations)."""
    stages = declared_stages() if stages is None else stages
    names = [st.name for st in stages]
    if len(set(names)) != len(names):
        raise ValueError(f"stage names must be unique: {names}")
    for st in stages:
        unknown = [a for a in st.after if a != "*" and a not in names]
        if unknown:
            raise ValueError(f"stage {st.name!r} runs after {unknown}, which no stage "
                             f"declares (stages: {', '.join(names)})")
    n = site.name
    made: dict[str, list[Node]] = {}
    for st in stages:
        if not st.runs_for(site):
            continue
        if st.per_cone:
            made[st.name] = [Node(site, st, f"{st.name}[{n}/{c}]", (), cone=c)
                             for c in site.cone_models]
        else:
            made[st.name] = [Node(site, st, f"{st.name}[{n}]", ())]
    for name, group in made.items():
        st = group[0].stage if group else None
        if st is None:
            continue
        after = [a for a in made if a != name] if "*" in st.after else st.after
        deps = tuple(x.label for a in after for x in made.get(a, ()))
        for node in group:
            node.deps = deps
    # dependency order, stable in the declarations' order
    pending = [x for group in made.values() for x in group]
    ordered: list[Node] = []
    placed: set[str] = set()
    while pending:                  # (the declarations' order where it is one already)
        first = next((x for x in pending if all(d in placed for d in x.deps)), None)
        if first is None:
            raise ValueError("the stages' 'after' form a cycle: " + ", ".join(
                f"{x.label} after {', '.join(x.deps)}" for x in pending))
        ordered.append(first)
        placed.add(first.label)
        pending.remove(first)
    return ordered


def stage_config(site: SiteFile, stage: Stage, cone: str | None = None) -> dict:
    """The site-file tables a stage depends on (its cache key), so that editing one table
    reruns only the stages that read it."""
    data = site.data
    if "*" in stage.tables:
        return dict(data)
    out: dict[str, Any] = {}
    for name in stage.tables:
        if name == "cones":
            out["cones"] = data.get("cones", [])
        elif name == "cones:tracked":
            out["cones"] = site.timelapse_tables()["cones"]
        elif name == "melt:sensor":       # the station's ablation sensor, read into aws.nc
            melt = data.get("melt", {})
            sensor = {k: melt[k] for k in SENSOR_KEYS if k in melt}
            if sensor:
                out["melt"] = sensor
        elif name == "cones:this":
            out["cones"] = [c for c in data.get("cones", []) if c.get("name") == cone]
        elif name in data:
            out[name] = data[name]
    return out


def make_task(node: Node, out: Path, *, works: dict[str, str] | None = None,
              errors: dict[str, str] | None = None, run_info: dict | None = None,
              options: dict[str, Any] | None = None) -> Task:
    """The task of one node, from its stage's declaration; ``options``: the run's options
    (``progress``, ``command``), of which the stage gets those it declares (they are not
    in its cache key)."""
    st, site = node.stage, node.site
    kwargs: dict[str, Any] = {"site_path": str(site.path), "out": str(out),
                              "config": stage_config(site, st, node.cone)}
    if st.arguments is not None:
        kwargs.update(st.arguments(site, out, node.cone))
    inputs = [o.at(out, node.cone) for o in st.reads if not o.is_pattern]
    if st.site_inputs is not None:
        inputs += st.site_inputs(site)
    if st.gathers is not None:
        kwargs["works"] = dict(works or {})
        kwargs["errors"] = dict(errors or {})
        inputs += list(kwargs["works"].values())
    if st.run_record:
        kwargs["run_info"] = dict(run_info or {})
    written = []
    for o in st.writes:
        written += o.existing(out) if o.is_pattern else [o.at(out, node.cone)]
    entity = site.name if node.cone is None else f"{site.name}/{node.cone}"
    given = options or {}
    return Task(st.name, entity, st.func, kwargs, inputs=inputs, outputs=written,
                options={k: given[k] for k in st.options if k in given})


def run_graph(nodes: list[Node], by_label: dict[str, Node], runner: TaskRunner,
              running: dict, make_task, record, retire_skipped, bar) -> None:
    """Start every task whose dependencies have finished, wait for one to complete, repeat
    (no barrier per stage: one site's weather runs beside another's track)."""
    while True:
        started = True
        while started:
            started = False
            for node in nodes:
                if node.state != "pending" or any(
                        by_label[d].state in ("pending", "running") for d in node.deps):
                    continue
                ok = [by_label[d].state in ("done", "cached") for d in node.deps]
                started = True
                if (node.needs == "all" and not all(ok)) or (
                        node.needs == "any" and not any(ok)):
                    node.state = "skipped"      # an earlier stage failed: its old outputs go
                    retire_skipped(node)
                    if bar is not None:
                        bar.update(1)
                    continue
                out = runner.start(make_task(node))
                if isinstance(out, TaskResult):
                    record(node, out)
                    if bar is not None:
                        bar.update(1)
                else:
                    node.state = "running"
                    running[out] = node
        if not running:
            return
        finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
        for fut in finished:
            record(running.pop(fut), runner.finish(fut))
            if bar is not None:
                bar.update(1)


def retire_downstream(nodes: list[Node], retire_node, on_error) -> None:
    """After an interruption: the earlier outputs of every stage that did not run but reads
    (directly or not) a stage that ran or was running are moved aside, so that no result
    of the old inputs sits beside the new ones as if current (review 6, s1).
    ``on_error(node, exc)`` is told of a node whose outputs could not be moved."""
    from dirtcone.errors import DirtconeError

    touched = {n.label for n in nodes if n.state in ("running", "done")}
    for node in nodes:                      # (in dependency order)
        if node.state == "pending" and any(d in touched for d in node.deps):
            touched.add(node.label)
            try:
                retire_node(node)
            except (OSError, DirtconeError) as exc:   # never hide the interruption
                on_error(node, exc)

