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


@pytest.mark.parametrize("where", ["before", "after"])
def test_quiet_and_verbose_go_before_or_after_the_command(tmp_path, capsys, where):
    from dirtcone.cli import build_parser

    args = [*CONE, "--out", str(tmp_path / "c.csv")]
    argv = ["-q", *args] if where == "before" else [*args, "-q"]
    assert main(argv) == 0
    assert capsys.readouterr().out == ""
    parser = build_parser()
    for argv in (["-v", "-q", *args], [*args, "-v", "-q"], ["-v", *args, "-q"]):
        parsed = parser.parse_args(argv)
        assert parsed.verbose is True and parsed.quiet is True, argv
    parsed = parser.parse_args(args)
    assert parsed.verbose is False and parsed.quiet is False


def test_help_names_units_and_defaults(capsys):
    assert main(["fit-cone", "--help"]) == 0
    text = capsys.readouterr().out
    assert "--R0 M " in text and "--e0 M " in text and "--theta DEG" in text
    assert "R0 R0" not in text and "E0" not in text
    assert main(["run", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "(default dirtcone-out)" in text and "SITE.toml site file(s)" in text
    for command in ("stabilize", "track"):
        assert main([command, "--help"]) == 0
        assert f"usage: dirtcone {command} [-h] --out DIR" in " ".join(
            capsys.readouterr().out.split())


@pytest.mark.parametrize("argv", [["weather", "--help"], ["run", "--help"]])
def test_a_commands_help_exits_cleanly(argv, capsys):
    assert main(argv) == 0
    assert "usage: dirtcone" in capsys.readouterr().out


def test_run_weather_and_fit_melt_record_the_parsed_arguments(tmp_path, repo_dir,
                                                              monkeypatch, capsys):
    """The library no longer builds "dirtcone run SITE" strings when it is told the
    command line: each output records what ``main`` parsed."""
    import shutil

    import xarray as xr
    from test_pipeline_stages import make_lab_site

    monkeypatch.setattr(sys, "argv", ["python", "-c", "unrelated"])
    site = make_lab_site(tmp_path / "lab")
    out = tmp_path / "out"
    assert main(["run", str(site), "--out", str(out), "-q"]) == 0
    rec = json.loads((out / "cones_summary.json").read_text())["provenance"]
    assert rec["command"] == f"dirtcone run {site} --out {out} -q"
    demo = tmp_path / "aws_demo"
    shutil.copytree(repo_dir / "sample_data" / "aws_demo", demo)
    nc = tmp_path / "aws.nc"
    assert main(["weather", str(demo / "site.toml"), "--out", str(nc), "-q"]) == 0
    with xr.open_dataset(nc) as ds:
        rec = json.loads(ds.attrs["provenance"])
    assert rec["command"] == f"dirtcone weather {demo / 'site.toml'} --out {nc} -q"
    fit = tmp_path / "fit.json"
    argv = ["fit-melt", str(demo / "site.toml"), "--ablation", str(demo / "ablation.csv"),
            "--out", str(fit), "--bootstrap", "0", "--model", "constant-T", "-q"]
    assert main(argv) == 0
    assert json.loads(fit.read_text())["provenance"]["command"] == "dirtcone " + " ".join(argv)
    assert capsys.readouterr().out == ""


def test_ctrl_c_suggests_resume_only_to_a_command_that_has_it(tmp_path, monkeypatch, capsys):
    import dirtcone.commands.cone as cone_cmd
    import dirtcone.commands.sweep as sweep_cmd

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cone_cmd, "run", interrupted)
    monkeypatch.setattr(sweep_cmd, "run", interrupted)
    assert main([*CONE, "--out", str(tmp_path / "c.csv")]) == 130
    err = capsys.readouterr().err
    assert "interrupted; what was written is kept" in err and "--resume" not in err
    assert main(["sweep", str(tmp_path / "s.toml"), "--out", str(tmp_path / "s")]) == 130
    assert "interrupted; rerun with --resume" in capsys.readouterr().err


def test_verbose_is_dirtcones_debug_output_not_the_libraries(tmp_path):
    """`-v` opens dirtcone's DEBUG lines, not numba's compiler log (tens of MB of
    `numba.core.ssa` lines on a first compile, seen in a paper-scale run's log) nor
    other libraries'; a later call without `-v` is quiet again."""
    import logging

    missing = str(tmp_path / "missing.toml")
    assert main(["-v", "simulate", missing, "--out", str(tmp_path / "o")]) == 2
    assert logging.getLogger("dirtcone.model.dem").isEnabledFor(logging.DEBUG)
    for library in ("numba.core.ssa", "numba", "matplotlib", "PIL"):
        assert not logging.getLogger(library).isEnabledFor(logging.INFO), library
    assert main(["simulate", missing, "--out", str(tmp_path / "o")]) == 2
    assert not logging.getLogger("dirtcone.model.dem").isEnabledFor(logging.DEBUG)
