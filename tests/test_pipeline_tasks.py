"""The task runner: caching by key, resume, errors per entity, any executor."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dirtcone.errors import ModelDomainError
from dirtcone.executors import make_executor
from dirtcone.pipeline.tasks import DirtconeTaskError, Task, run_tasks


def write_square(out, x, counter=None):
    if x < 0:
        raise ModelDomainError(f"negative input {x}")
    if counter is not None:
        with open(counter, "a") as fh:
            fh.write("x")
    Path(out).write_text(str(x * x))
    return {"square": x * x}


def _tasks(tmp_path, values, counter):
    return [Task("square", f"e{v}", write_square,
                 {"out": str(tmp_path / f"e{v}.txt"), "x": v, "counter": str(counter)},
                 outputs=[tmp_path / f"e{v}.txt"]) for v in values]


@pytest.mark.parametrize("workers", [None, 2])
def test_failure_is_per_entity_and_resume_skips_current_work(tmp_path, workers):
    counter = tmp_path / "count"
    with make_executor(workers=workers) as ex:
        res = run_tasks(_tasks(tmp_path, [1, -2, 3], counter), ex, cache_dir=tmp_path / "c")
    assert [r.status for r in res] == ["done", "failed", "done"]
    assert "negative input -2" in res[1].error
    assert res[0].value == {"square": 1} and counter.read_text() == "xx"
    with make_executor(workers=workers) as ex:
        res = run_tasks(_tasks(tmp_path, [1, -2, 3], counter), ex, cache_dir=tmp_path / "c")
    assert [r.status for r in res] == ["cached", "failed", "cached"]
    assert res[2].value == {"square": 9} and counter.read_text() == "xx"


def test_changed_input_or_lost_output_reruns(tmp_path):
    counter = tmp_path / "count"
    with make_executor() as ex:
        run_tasks(_tasks(tmp_path, [1, 3], counter), ex, cache_dir=tmp_path / "c")
        (tmp_path / "e3.txt").unlink()                       # an output went missing
        res = run_tasks(_tasks(tmp_path, [1, 3], counter), ex, cache_dir=tmp_path / "c")
        assert [r.status for r in res] == ["cached", "done"]
        changed = _tasks(tmp_path, [1], counter)
        changed = [Task(t.stage, t.entity, t.func, {**t.kwargs, "x": 5}, outputs=t.outputs)
                   for t in changed]
        assert run_tasks(changed, ex, cache_dir=tmp_path / "c")[0].status == "done"
        res = run_tasks(_tasks(tmp_path, [1], counter), ex, cache_dir=tmp_path / "c",
                        resume=False)
        assert res[0].status == "done"
    manifest = json.loads((tmp_path / "c" / "square-e1.json").read_text())
    assert manifest["value"] == {"square": 1}


def test_stop_on_error(tmp_path):
    with make_executor() as ex, pytest.raises(DirtconeTaskError, match=r"square\[e-1\]"):
        run_tasks(_tasks(tmp_path, [-1], tmp_path / "n"), ex, cache_dir=tmp_path / "c",
                  stop_on_error=True)


@pytest.mark.slow
def test_dask_local_cluster_gives_the_serial_results(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    counter = tmp_path / "count"
    with make_executor() as ex:
        (tmp_path / "s").mkdir()
        serial = run_tasks(_tasks(tmp_path / "s", [1, 2, 3], counter), ex,
                           cache_dir=tmp_path / "cs")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster, \
            make_executor(scheduler=cluster.scheduler_address) as ex:
        dask = run_tasks(_tasks(tmp_path, [1, 2, 3], counter), ex, cache_dir=tmp_path / "cd")
    assert [r.value for r in dask] == [r.value for r in serial]
    assert [r.status for r in dask] == ["done"] * 3
