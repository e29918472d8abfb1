"""One lock for every command that writes an output: run, simulate, sweep, track, weather,
fit-melt; the holder record is written whole or not at all (reliability review 2,
findings 3 and 9)."""

from __future__ import annotations

import errno
import json
from pathlib import Path

import pytest

from dirtcone.cli import main
from dirtcone.errors import FolderInUseError, OutputWriteError
from dirtcone.io import FolderLock, atomic_write, locked_output, out_lock

REPO = Path(__file__).resolve().parents[1]
AWS = REPO / "sample_data" / "aws_demo"
TL = REPO / "sample_data" / "timelapse_demo"


def _refused(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "is in use by another dirtcone run" in err, err
    return err


@pytest.mark.parametrize("command", ["simulate", "sweep", "track"])
def test_a_folder_command_is_refused_while_another_holds_its_folder(tmp_path, capsys,
                                                                    command):
    out = tmp_path / "out"
    if command == "simulate":
        argv = ["simulate", "--preset", "demo", "--out", str(out)]
    elif command == "sweep":
        sweep = tmp_path / "sweep.toml"
        sweep.write_text('preset = "demo"\n[sweep]\nmu = [0.3, 0.6]\n')
        argv = ["sweep", str(sweep), "--out", str(out)]
    else:
        argv = ["track", str(TL / "site.toml"), "--out", str(out)]
    with locked_output(out):
        err = _refused(capsys, argv)
    assert "pid " in err and str(out) in err
    assert not (out / "sim.nc").exists() and not (out / "sweep.json").exists()
    assert not (out / "tracks.csv").exists()


@pytest.mark.parametrize("command", ["weather", "fit-melt"])
def test_a_file_command_is_refused_while_another_writes_that_file(tmp_path, capsys,
                                                                  command):
    out = tmp_path / ("w.nc" if command == "weather" else "fit.json")
    argv = ["weather", str(AWS / "site.toml"), "--out", str(out)]
    if command == "fit-melt":
        argv = ["fit-melt", str(AWS / "site.toml"), "--ablation", str(AWS / "ablation.csv"),
                "--out", str(out)]
    with locked_output(out, folder=False):
        _refused(capsys, argv)
    assert not out.exists()


def test_run_and_simulate_share_the_lock_of_a_folder(tmp_path):
    out = tmp_path / "out"
    with locked_output(out):
        with pytest.raises(FolderInUseError, match=r"--out .*in use"):
            out_lock(out).acquire()


def test_a_full_disk_leaves_no_empty_lock_and_names_the_file(tmp_path, monkeypatch):
    lock_path = tmp_path / ".dirtcone" / "lock"
    real_write = json.dump

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(json, "dump", full)
    with pytest.raises(OutputWriteError, match=rf"{lock_path}: no space left"):
        FolderLock(lock_path, what="--out X").acquire()
    monkeypatch.setattr(json, "dump", real_write)
    assert not lock_path.exists()                    # not there, rather than empty
    assert not [p for p in lock_path.parent.iterdir() if p.name.endswith(".tmp")]
    lock = FolderLock(lock_path, what="--out X").acquire()    # and the lock is free
    assert json.loads(lock_path.read_text())["pid"]
    lock.release()
    assert not lock_path.exists()


def test_a_full_disk_in_any_output_is_a_clear_error_naming_it(tmp_path):
    target = tmp_path / "tracks.csv"
    with pytest.raises(OutputWriteError, match=r"tracks.csv: no space left .*--resume"):
        with atomic_write(target) as fh:
            fh.write("x")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert list(tmp_path.iterdir()) == []


def test_a_new_folder_holding_only_the_lock_is_removed_again(tmp_path):
    out = tmp_path / "new"
    with locked_output(out):
        assert (out / ".dirtcone" / "lock").is_file()
    assert not out.exists()
