"""The command line's contract: provenance from the parsed arguments, one line saying what
was written (silenced by --quiet), and --help without the heavy imports."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from dirtcone.cli import COMMAND_MODULES, main

REPO = Path(__file__).resolve().parents[1]
CONE = ["cone", "--geometry", "2d", "--R0", "0.055", "--e0", "0.01", "--theta0", "36",
        "--theta", "23.5", "--A", "0.6", "--delta", "0.0108"]


def test_provenance_records_the_arguments_main_parsed_not_the_process_argv(
        tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["notebook-kernel", "unrelated", "args"])
    out, summary = tmp_path / "c d.csv", tmp_path / "c.json"
    assert main([*CONE, "--out", str(out), "--summary", str(summary)]) == 0
    command = json.loads(summary.read_text())["provenance"]["command"]
    assert command.startswith("dirtcone cone --geometry 2d --R0 0.055")
    assert "unrelated" not in command and "notebook-kernel" not in command
    assert f"'{out}'" in command                  # quoted as a shell would need it
    said = capsys.readouterr().out.strip().splitlines()
    assert said[-1].startswith(f"wrote {out}")


def test_quiet_silences_the_summary_line(tmp_path, capsys):
    assert main([*CONE, "--out", str(tmp_path / "c.csv"), "--quiet"]) == 0
    assert capsys.readouterr().out == ""
    assert (tmp_path / "c.csv").is_file()


def test_every_command_takes_quiet_and_answers_help(capsys):
    from dirtcone.cli import build_parser

    parser = build_parser()
    subs = next(a for a in parser._actions if a.dest == "command").choices
    assert len(subs) == len(COMMAND_MODULES)
    for name, sub in subs.items():
        assert any("--quiet" in a.option_strings for a in sub._actions), name


def test_help_imports_neither_opencv_nor_pandas_nor_the_tracker():
    """`dirtcone --help` and every `COMMAND --help` answer without the heavy libraries
    (their import took 3 s of the 3.4 s `--help` took: review 4.7)."""
    code = ("import sys\nfrom dirtcone.cli import main\n"
            "for argv in [['--help'], *[[c, '--help'] for c in sys.argv[1:]]]:\n"
            "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
            "heavy = [m for m in ('cv2', 'pandas', 'scipy', 'xarray', 'numba', 'matplotlib',"
            " 'dirtcone.timelapse.process') if m in sys.modules]\n"
            "print('HEAVY', ','.join(heavy))\n")
    from dirtcone.cli import build_parser

    parser = build_parser()
    names = list(next(a for a in parser._actions if a.dest == "command").choices)
    done = subprocess.run([sys.executable, "-c", code, *names], capture_output=True,
                          text=True, env={"PYTHONPATH": str(REPO), "PATH": ""}, timeout=120)
    assert done.returncode == 0, done.stderr
    heavy = done.stdout.strip().splitlines()[-1].removeprefix("HEAVY").strip()
    assert heavy == "", f"--help imported {heavy}"


@pytest.mark.parametrize("argv", [["weather", "--help"], ["run", "--help"]])
def test_a_commands_help_exits_cleanly(argv, capsys):
    assert main(argv) == 0
    assert "usage: dirtcone" in capsys.readouterr().out
