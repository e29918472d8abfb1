"""`dirtcone sweep` runs on the entity-task runner: a manifest per run, --resume, and a
failure recorded per run."""

from __future__ import annotations

import json

import pytest

import dirtcone.pipeline.simulate_job as job
from dirtcone.cli import main

SWEEP = 'preset = "demo"\n[sweep]\nmu = [0.3, 0.6, 0.9]\n'


@pytest.fixture()
def fake_job(monkeypatch):
    """The simulator stands in: each run writes its three files (and mu 0.6 fails while
    ``broken`` holds it)."""
    calls, broken = [], {0.6}

    def run(cfg, out, *, command=None, max_wall_s=None, **kw):
        mu = cfg.contact.mu
        calls.append(mu)
        if mu in broken:
            raise RuntimeError(f"a bug at mu {mu}")
        out.mkdir(parents=True, exist_ok=True)
        for name in job.SWEEP_RUN_OUTPUTS:
            (out / name).write_text(f"{mu} {command}")
        return {"n_grains": int(mu * 10), "theta0_deg": 30 + mu}

    monkeypatch.setattr(job, "run_simulation_job", run)
    return calls, broken


def _records(out):
    return {r["name"]: r for r in json.loads((out / "sweep.json").read_text())["runs"]}


def test_a_sweep_resumes_and_reruns_only_what_failed(tmp_path, fake_job, capsys):
    calls, broken = fake_job
    p = tmp_path / "sweep.toml"
    p.write_text(SWEEP)
    out = tmp_path / "sw"
    assert main(["sweep", str(p), "--out", str(out)]) == 1        # one run failed
    first = _records(out)
    assert [r["ok"] for r in first.values()] == [True, False, True]
    failed = next(r for r in first.values() if not r["ok"])
    assert failed["error"] == "RuntimeError: a bug at mu 0.6"      # its message, one line
    assert "failed: run_001" in capsys.readouterr().err
    # one manifest per run that succeeded, its files listed
    manifests = sorted((out / ".dirtcone" / "cache").glob("simulate-*.json"))
    assert len(manifests) == 2
    listed = json.loads(manifests[0].read_text())["outputs"]
    assert {p.rsplit("/", 1)[1] for p in listed} == set(job.SWEEP_RUN_OUTPUTS)
    # per-run provenance: the command as parsed
    summary = next(out.glob("run_000_*/summary.json")).read_text()
    assert summary.endswith(f"dirtcone sweep {p} --out {out}")
    assert calls == [0.3, 0.6, 0.9]
    broken.clear()                                                 # the bug is fixed
    assert main(["sweep", str(p), "--out", str(out), "--resume"]) == 0
    assert calls == [0.3, 0.6, 0.9, 0.6]                           # only the failed one
    again = _records(out)
    assert [r["status"] for r in again.values()] == ["cached", "done", "cached"]
    assert all(r["ok"] for r in again.values())
    assert capsys.readouterr().out.startswith("3 of 3 runs succeeded; wrote ")
    assert again[next(iter(again))]["theta0_deg"] == pytest.approx(30.3)
    # without --resume every run runs again, the earlier outputs moved aside first
    assert main(["sweep", str(p), "--out", str(out), "-q"]) == 0
    assert len(calls) == 7 and capsys.readouterr().out == ""
    assert list((out / ".dirtcone" / "stale").rglob("summary.json"))


def test_an_edited_run_is_not_current(tmp_path, fake_job):
    calls, broken = fake_job
    broken.clear()
    p = tmp_path / "sweep.toml"
    p.write_text(SWEEP)
    job.run_sweep(p, tmp_path / "sw", resume=True)
    p.write_text(SWEEP.replace("0.9]", "0.95]"))
    job.run_sweep(p, tmp_path / "sw", resume=True)
    assert calls == [0.3, 0.6, 0.9, 0.95]
