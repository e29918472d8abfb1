"""Checkpoints and --resume: an interrupted run continues to the uninterrupted run's final
state, bit for bit; SIGTERM writes a checkpoint and exits with 143."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from dirtcone.errors import ConfigError
from dirtcone.model.dem import simulation as sim
from dirtcone.pipeline.sim_checkpoint import CHECKPOINT_NAME, read_checkpoint, write_checkpoint
from dirtcone.pipeline.simulate_job import config_from_table, run_simulation_job

# a 130-grain pile, 13 heat updates of 500 steps (seconds)
SMALL = """
preset = "demo"
[pile]
e_t0_over_r = 8.0
R0_over_r = 16.0
build_side_angle_deg = 25.0
[run]
z_ice_end_m = {z_end}
settle_max_steps = 40000
output_every_updates = 2
[thermal]
update_every_steps = 500
"""

#: the loop's timings (wall and CPU seconds) differ between runs; everything else may not
_TIMING = [sim._LOOP_SCALARS.index(k) for k in ("heat_s", "kernel_s", "setup_wall_s",
                                                 "melt_wall_s", "wall_s")]

pytestmark = pytest.mark.filterwarnings(
    "ignore:the inertial number reached:dirtcone.errors.DirtconeWarning")


def _cfg(z_end: float = 1e-4):
    return config_from_table(tomllib.loads(SMALL.format(z_end=z_end)))


def _same_state(a: dict, b: dict) -> list[str]:
    """Keys whose arrays differ (the loop's timings left out)."""
    differ = []
    for k in sorted(set(a) | set(b)):
        x, y = np.asarray(a.get(k)), np.asarray(b.get(k))
        if k == "loop.scalars":
            keep = np.setdiff1d(np.arange(x.size), _TIMING)
            x, y = x[keep], y[keep]
        if x.shape != y.shape or not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
            differ.append(k)
    return differ


def test_a_run_stopped_and_resumed_ends_in_the_uninterrupted_runs_state_bitwise():
    cfg = _cfg()
    full: list[dict] = []
    ref = sim.run_cone(cfg, checkpoint=full.append, checkpoint_every_s=0.0)
    n_updates = len(full)                 # after the setup, then after every update but the last
    assert n_updates >= 10 and not ref.interrupted
    # stopped at the 4th melt update (should_stop is also asked while settling)
    got: list[dict] = []
    asked_in_melt = []

    def stop():
        if got:                           # the setup's checkpoint is written
            asked_in_melt.append(1)
        return len(asked_in_melt) >= 4

    part = sim.run_cone(cfg, checkpoint=got.append, should_stop=stop)
    assert part.interrupted and len(got) == 2
    assert int(got[-1]["loop.scalars"][sim._LOOP_SCALARS.index("update")]) == 4
    assert _same_state(got[-1], full[4]) == []           # the state at the stop
    # the stop adds no output: the outputs so far are the uninterrupted run's
    assert part.series["z_ice_m"] == ref.series["z_ice_m"][:len(part.series["z_ice_m"])]
    again: list[dict] = []
    res = sim.run_cone(cfg, resume=got[-1], checkpoint=again.append, checkpoint_every_s=0.0)
    assert not res.interrupted
    assert _same_state(again[-1], full[-1]) == []        # every array of the last update
    for k, v in ref.series.items():
        assert np.array_equal(v, res.series[k], equal_nan=True), k
    assert np.array_equal(ref.y_top_m, res.y_top_m) and np.array_equal(ref.y_ice_m,
                                                                        res.y_ice_m)
    assert res.final_com_height_m == ref.final_com_height_m
    assert res.final_kinetic_energy_J == ref.final_kinetic_energy_J
    assert res.n_steps == ref.n_steps and res.kernel_steps == ref.kernel_steps


def test_a_checkpoint_of_another_configuration_is_refused(tmp_path):
    cfg = _cfg()
    path = tmp_path / CHECKPOINT_NAME
    write_checkpoint(path, {"a": np.arange(3.0)}, cfg)
    assert np.array_equal(read_checkpoint(path, cfg)["a"], np.arange(3.0))
    other = config_from_table({**tomllib.loads(SMALL.format(z_end=1e-4)),
                               "contact": {"mu": 0.3}})
    with pytest.raises(ConfigError, match=r"another configuration \(contact.mu"):
        read_checkpoint(path, other)
    path.write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="not a readable simulation checkpoint"):
        read_checkpoint(path, cfg)
    # a checkpoint in DIR and no --resume: refused, not overwritten
    with pytest.raises(ConfigError, match="continue it with --resume"):
        run_simulation_job(cfg, tmp_path, checkpoint_every_s=600.0)
    assert path.read_bytes() == b"not a zip"


# the CLI in a subprocess that sends itself SIGTERM after the 3rd heat update (unless
# resuming), so that the real signal path is taken at a known step
_CLI = """
import os, signal, sys
from dirtcone.model.dem import simulation as sim
step = sim.MeltLoop.step
def killing_step(self, **kw):
    step(self, **kw)
    if self.update == 3 and "--resume" not in sys.argv:
        os.kill(os.getpid(), signal.SIGTERM)
sim.MeltLoop.step = killing_step
from dirtcone.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    return subprocess.run([sys.executable, "-c", _CLI, *args, "--quiet"], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_sigterm_writes_a_checkpoint_exits_143_and_resume_gives_the_same_sim_nc(tmp_path):
    """(slow: three runs of the small pile, two of them in fresh interpreters)"""
    cfg_path = tmp_path / "small.toml"
    cfg_path.write_text(SMALL.format(z_end=1e-4))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_simulation_job(_cfg(), tmp_path / "ref")
    out = tmp_path / "cut"
    first = _cli("simulate", str(cfg_path), "--out", str(out), cwd=tmp_path)
    assert first.returncode == 143, first.stderr
    assert "rerun with --resume" in first.stderr
    assert (out / CHECKPOINT_NAME).is_file() and not (out / "sim.nc").exists()
    second = _cli("simulate", str(cfg_path), "--out", str(out), "--resume", cwd=tmp_path)
    assert second.returncode == 0, second.stderr
    assert not (out / CHECKPOINT_NAME).exists()          # the run reached its end
    with xr.open_dataset(tmp_path / "ref" / "sim.nc") as a, xr.open_dataset(
            out / "sim.nc") as b:
        assert set(a.data_vars) == set(b.data_vars)
        for k in a.data_vars:
            assert np.array_equal(a[k].values, b[k].values, equal_nan=True), k
        assert np.array_equal(a["time"].values, b["time"].values)
    # a finished run resumed: nothing to do, the same summary
    third = _cli("simulate", str(cfg_path), "--out", str(out), "--resume", cwd=tmp_path)
    assert third.returncode == 0, third.stderr


def test_a_run_stopped_by_max_wall_s_keeps_its_checkpoint_and_resumes_to_the_end(tmp_path):
    cfg = _cfg()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = sim.run_cone(cfg)
        out = tmp_path / "run"
        first = run_simulation_job(cfg, out, max_wall_s=0.0, checkpoint_every_s=600.0)
        assert first["completed_fraction"] < 1 and (out / CHECKPOINT_NAME).is_file()
        done = run_simulation_job(cfg, out, resume=True)
    assert done["completed_fraction"] >= 1 and not (out / CHECKPOINT_NAME).exists()
    assert done["com_height_m"] == ref.final_com_height_m
    assert done["kinetic_energy_J"] == ref.final_kinetic_energy_J
    assert done["n_steps"] == ref.n_steps
    # resumed when finished: nothing is run, the summary is the finished run's
    assert run_simulation_job(cfg, out, resume=True)["wall_s"] == done["wall_s"]


def test_a_settled_pile_carried_to_another_heat_mesh_is_that_meshs_own_setup():
    """The pile's building and settling do not use the heat mesh: a pile settled under one
    mesh, measured again on another (sim.reseat_settled), is that mesh's own setup, bit
    for bit; a configuration that differs in what the settling uses is refused."""
    import dataclasses

    fine = _cfg()
    coarse = dataclasses.replace(fine, thermal=dataclasses.replace(
        fine.thermal, column_spacing_over_r=2.0, n_layers=4))
    loop_fine, _ = sim._setup(fine, None, None, None)
    loop_coarse, _ = sim._setup(coarse, None, None, None)
    moved = sim.reseat_settled(loop_fine.state(), fine, coarse)
    assert _same_state(moved.state(), loop_coarse.state()) == []
    assert loop_fine.state()["loop.x_m"].size != moved.state()["loop.x_m"].size
    other = dataclasses.replace(fine, contact=dataclasses.replace(fine.contact, mu=0.3))
    with pytest.raises(sim.ModelDomainError, match=r"contact\.mu"):
        sim.reseat_settled(loop_fine.state(), fine, other)
