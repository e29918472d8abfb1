"""One run per output folder, workers that die with the run, SIGTERM handled as Ctrl-C,
no temporary file left for good, and a run killed anywhere resumes to the same outputs
(issue 16 items 2 and 3)."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_pipeline_run import make_field_site

from dirtcone.errors import DirtconeWarning, FolderInUseError
from dirtcone.io import FolderLock, is_temp_file
from dirtcone.pipeline.run import run_sites

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_a_second_holder_of_the_lock_is_refused_at_once_naming_the_first(tmp_path):
    lock = tmp_path / ".dirtcone" / "lock"
    with FolderLock(lock, what="--out X"):
        holder = json.loads(lock.read_text())
        assert holder["pid"] == os.getpid() and holder["host"]
        with pytest.raises(FolderInUseError, match=rf"--out X is in use by another dirtcone "
                                                   rf"run \(pid {os.getpid()} on "):
            FolderLock(lock, what="--out X").acquire()
        # and from another process
        code = ("import sys; from dirtcone.io import FolderLock\n"
                "try:\n    FolderLock(sys.argv[1], what='--out X').acquire()\n"
                "except Exception as e:\n    print(type(e).__name__, e); sys.exit(3)\n")
        other = subprocess.run([sys.executable, "-c", code, str(lock)], env=ENV,
                               capture_output=True, text=True, timeout=60)
        # "at once": refused, not waited on (a wait would outlast the run's 60 s guard;
        # no wall-clock bound, which a loaded machine can break)
        assert other.returncode == 3 and "FolderInUseError" in other.stdout
    FolderLock(lock, what="--out X").acquire().release()      # free again


def test_a_stale_lock_of_a_dead_run_is_taken_over_with_a_warning(tmp_path):
    import socket

    lock = tmp_path / "lock"
    pid = _dead_pid()
    lock.write_text(json.dumps({"pid": pid, "host": socket.gethostname(),
                                "started_utc": "2019-06-07T00:00:00+00:00"}))
    with pytest.warns(DirtconeWarning, match=rf"left by pid {pid} .*no longer running: "
                                             rf"that run was killed; taking the lock over"):
        held = FolderLock(lock, what="--out X").acquire()
    assert json.loads(lock.read_text())["pid"] == os.getpid()
    held.release()


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    root = tmp_path_factory.mktemp("interrupt")
    site = make_field_site(root / "site", n_frames=6)
    out = root / "out"
    assert run_sites([site], out, quiet=True).ok
    return site, out


def test_a_run_into_a_locked_dir_is_refused_and_changes_nothing(done):
    site, out = done
    # (files only: the holder's record, written whole and removed, changes .dirtcone/)
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*")
              if p.name != "lock" and p.is_file()}
    with FolderLock(out / ".dirtcone" / "lock", what="first run"):
        with pytest.raises(FolderInUseError, match=r"is in use by another dirtcone run"):
            run_sites([site], out, quiet=True, resume=True)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*")
            if p.name != "lock" and p.is_file()} == before


def test_the_temporary_files_of_a_killed_run_are_removed_by_the_next(done, tmp_path):
    site, out = done
    names = [".tracks.csv.ab12_xyz.tmp", "qa/.contact_sheet.k9q2mmzz.tmp.png",
             ".dirtcone/cones/.cone-1.a1b2c3d4.tmp.json", ".aws.zzzzzzzz.tmp.nc"]
    for n in names:
        assert is_temp_file(n), n
        (out / n).write_bytes(b"partial")
    keep = [out / ".my_notes.txt", out / "qa" / ".x.tmp"]         # not named like ours
    for p in keep:
        p.write_text("mine")
    result = run_sites([site], out, quiet=True, resume=True)
    assert result.ok
    assert not [n for n in names if (out / n).exists()]
    assert all(p.read_text() == "mine" for p in keep)
    log = sorted((out / "logs").glob("run-*.log"))[-1].read_text()
    assert "removed 4 unfinished file(s) of an interrupted run" in log
    for p in keep:
        p.unlink()


# ----------------------------------------------------------------------------- processes

def _children(pid: int) -> set[int]:
    kids = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.add(int(stat.parent.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _start(site: Path, out: Path, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "dirtcone.cli", "run", str(site), "--out", str(out),
           "--quiet", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=ENV, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _wait_for_workers(proc: subprocess.Popen, n: int = 2, timeout_s: float = 120) -> set:
    deadline = time.time() + timeout_s
    while time.time() < deadline and proc.poll() is None:
        kids = {k for k in _children(proc.pid) if _alive(k)}
        if len(kids) >= n:
            return kids
        time.sleep(0.05)
    pytest.fail("the run's workers did not start")


def _gone_within(pids: set[int], seconds: float) -> set[int]:
    deadline = time.time() + seconds
    while time.time() < deadline:
        left = {p for p in pids if _alive(p)}
        if not left:
            return set()
        time.sleep(0.05)
    left = {p for p in pids if _alive(p)}
    for p in left:                       # do not leave them behind for the next test
        os.kill(p, signal.SIGKILL)
    return left


@pytest.fixture(scope="module")
def small_site(tmp_path_factory):
    return make_field_site(tmp_path_factory.mktemp("procs") / "site", n_frames=6)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_the_workers_stop_within_5_s_when_the_run_is_killed(small_site, tmp_path, sig):
    out = tmp_path / "out"
    proc = _start(small_site, out, "--workers", "2")
    kids = _wait_for_workers(proc)
    time.sleep(1.0)                       # the tracker at work
    os.kill(proc.pid, sig)
    assert not _gone_within(kids, 5.0), "workers outlived the run by 5 s"
    _, err = proc.communicate(timeout=60)
    if sig == signal.SIGTERM:
        assert proc.returncode == 143, err
        assert "interrupted (SIGTERM); rerun with --resume" in err and "Traceback" not in err
        prov = json.loads((out / "provenance.json").read_text())
        assert prov["interrupted"] is True and prov["error"] == "interrupted (SIGTERM)"
        left = [p for p in out.rglob("*") if is_temp_file(p)]
        assert not left, (left, err)
    else:
        assert proc.returncode == -signal.SIGKILL


def test_ctrl_c_with_workers_prints_no_traceback_and_stops_them(small_site, tmp_path):
    out = tmp_path / "out"
    proc = _start(small_site, out, "--workers", "2")
    kids = _wait_for_workers(proc)
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGINT)    # what a terminal does: the whole group
    assert not _gone_within(kids, 5.0)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted; rerun with --resume" in err
    assert not [p for p in out.rglob("*") if is_temp_file(p)]


# ----------------------------------------------------------------------------- kill + resume

_VOLATILE = ("provenance", "seconds", "timings_s", "wall_s", "created_utc", "cached",
             "last_run", "log", "tasks")


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in _VOLATILE}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    if isinstance(obj, str):
        return obj.replace("\\", "/")
    return obj


def _content(out: Path) -> dict[str, object]:
    """Every output of DIR with timing and provenance fields removed (paths relative)."""
    import xarray as xr

    from dirtcone.io import NETCDF_LOCK

    got = {}
    for p in sorted(out.rglob("*")):
        rel = p.relative_to(out).as_posix()
        if not p.is_file() or rel.startswith(("logs/", ".dirtcone/")) or rel in (
                "provenance.json", "report.html"):
            continue
        if p.suffix == ".csv":
            got[rel] = [line for line in p.read_text().splitlines() if not line.startswith("#")]
        elif p.suffix == ".json":
            got[rel] = _strip(json.loads(p.read_text().replace(str(out), "DIR")))
        elif p.suffix == ".nc":
            with NETCDF_LOCK, xr.open_dataset(p) as ds:
                got[rel] = {k: repr(ds[k].values.tolist()) for k in ds.variables}  # (nan)
        else:
            got[rel] = "present"          # figures: their pixels hold no run-time data
    for p in sorted((out / ".dirtcone" / "cones").glob("*.json")):
        got[f"work/{p.name}"] = _strip(json.loads(p.read_text()))
    return got


#: The stages of the 6-frame site, in a run's order.
_ORDER = ("weather[demo]", "track[demo]", "melt[demo]", "cone[demo/cone-1]",
          "cone[demo/cone-2]", "cones[demo]", "report[demo]")
_CONES = ("cone-1", "cone-2")
#: Where a run is killed: (phase, what must be reached first, the stage whose reference
#: duration bounds the random delay after that, the fraction of it, and a cap [s]: the
#: machine's load changes a stage's time between the reference run and the killed one).
#: "tracking": the weather stage finished (the tracker runs next; with workers its own
#: log lines stay in the workers); "melt fit": weather and tracking finished;
#: "between cones": one cone's work file written in this run (or current) and another
#: cone not (the cone stages' log lines come only when the cone group ends, so the log
#: cannot show it); "report": the cones' summary finished.
_PHASES = (("tracking", ("weather[demo]",), "track", 0.3, 2.0),
           ("melt fit", ("weather[demo]", "track[demo]"), "melt", 0.9, 1.0),
           ("between cones", "one cone", None, 0.0, 0.0),
           ("report", ("cones[demo]",), "report", 0.5, 3.0))
#: One chain's kills, by phase: ten, each a new run (a phase killed twice is restarted)
_CHAIN = (0, 0, 0, 1, 1, 2, 2, 3, 3, 3)

#: A process that imports what a run imports once, then forks each run (the CLI's own
#: main, in a new session, stderr to a file): a run then costs its work, not the ~5 s of
#: CPU of a fresh Python importing the stack. It reads one JSON job a line: {"preload":
#: file of module names} or {"argv": [...], "stderr": path, "modules": path or null};
#: for a run it answers {"pid": N}, then {"code": exit code (-N: killed by signal N)}.
_ZYGOTE = r"""
import json, os, signal, sys, traceback
import dirtcone.cli
print(json.dumps({"ready": True}), flush=True)
for line in sys.stdin:
    job = json.loads(line)
    if "preload" in job:
        for name in json.loads(open(job["preload"]).read()):
            try:
                __import__(name)
            except Exception:
                pass
        print(json.dumps({"ready": True}), flush=True)
        continue
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            os.setsid()
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            err = os.open(job["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(err, 2)
            os.dup2(os.open(os.devnull, os.O_RDWR), 1)
            os.dup2(os.open(os.devnull, os.O_RDONLY), 0)
            code = dirtcone.cli.main(job["argv"])
            if job.get("modules"):
                with open(job["modules"], "w") as fh:
                    json.dump(sorted(m for m in sys.modules if not m.startswith("__")), fh)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        except BaseException:
            traceback.print_exc()
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    print(json.dumps({"pid": pid}), flush=True)
    _, status = os.waitpid(pid, 0)
    print(json.dumps({"code": os.waitstatus_to_exitcode(status)}), flush=True)
"""


class _Zygote:
    """The test's side of :data:`_ZYGOTE`."""

    def __init__(self):
        self.proc = subprocess.Popen([sys.executable, "-c", _ZYGOTE], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, env=ENV)
        self._buf = b""
        self._answer(120)

    def _read(self, timeout_s: float) -> bool:
        import select

        if not select.select([self.proc.stdout], [], [], timeout_s)[0]:
            return False
        chunk = os.read(self.proc.stdout.fileno(), 65536)
        assert chunk, "the run process ended"
        self._buf += chunk
        return True

    def has_answer(self) -> bool:
        return b"\n" in self._buf or (self._read(0) and b"\n" in self._buf)

    def _answer(self, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self._buf:
            assert self._read(max(0.0, deadline - time.monotonic())), \
                "the run process did not answer"
        line, self._buf = self._buf.split(b"\n", 1)
        return json.loads(line)

    def _send(self, job: dict) -> None:
        self.proc.stdin.write((json.dumps(job) + "\n").encode())
        self.proc.stdin.flush()

    def preload(self, modules: Path) -> None:
        self._send({"preload": str(modules)})
        self._answer(120)

    def start(self, site: Path, out: Path, *extra: str, modules: Path | None = None):
        err = out.parent / f"{out.name}.stderr.{time.monotonic_ns()}"
        argv = ["run", str(site), "--out", str(out), "--quiet", *extra]
        self._send({"argv": argv, "stderr": str(err), "modules": modules and str(modules)})
        return _ForkedRun(self, self._answer(60)["pid"], err)

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(30)


class _ForkedRun:
    """One run forked by the zygote: ``pid``, ``poll()`` and ``communicate()`` as a Popen."""

    def __init__(self, zygote: _Zygote, pid: int, err: Path):
        self.zygote, self.pid, self.err, self.returncode = zygote, pid, err, None

    def poll(self) -> int | None:
        if self.returncode is None and self.zygote.has_answer():
            self.returncode = self.zygote._answer(1)["code"]
        return self.returncode

    def communicate(self, timeout: float) -> tuple[str, str]:
        if self.returncode is None:
            self.returncode = self.zygote._answer(timeout)["code"]
        return "", self.err.read_text()


def _run_log(out: Path, before: set[Path]) -> str:
    new = sorted(set((out / "logs").glob("run-*.log")) - before) if (out / "logs").is_dir() \
        else []
    return new[-1].read_text() if new else ""


def _finished(log: str) -> set[str]:
    """The stages a run's log shows finished: done in this run, or current from before."""
    return {x.split(" done in")[0].split()[-1] if " done in " in x
            else x.split(" is current")[0].split()[-1]
            for x in log.splitlines() if " done in " in x or " is current" in x}


def _cones_done(out: Path, log: str, since_ns: int) -> set[str]:
    """The cones finished as a run goes on: current in its log, or their work file
    written since the run started (the cone stages log only when the group ends)."""
    work = out / ".dirtcone" / "cones"
    fresh = {c for c in _CONES if (work / f"{c}.json").is_file()
             and (work / f"{c}.json").stat().st_mtime_ns >= since_ns}
    return fresh | {c for c in _CONES if f"cone[demo/{c}]" in _finished(log)}


def _stage_at(out: Path, log: str, since_ns: int) -> str:
    """The phase a run is in now: the first unfinished stage of its log, "between
    cones" where one cone is finished and another is not."""
    done = _finished(log)
    if {"melt[demo]"} <= done and "cones[demo]" not in done:
        n = len(_cones_done(out, log, since_ns))
        if 0 < n < len(_CONES):
            return "between cones"
    return next((s for s in _ORDER if s not in done), "report[demo]")


def _kill_in(zygote: _Zygote, site: Path, out: Path, phase: tuple, delay_s: float, sig,
             workers) -> str:
    """Start a --resume run into OUT, kill it ``delay_s`` after ``phase`` is reached;
    return where it was then (:func:`_stage_at`; "" when it ended before the kill)."""
    after = phase[1]
    before = set((out / "logs").glob("run-*.log")) if (out / "logs").is_dir() else set()
    since_ns = time.time_ns()
    proc = zygote.start(site, out, *workers, "--resume")
    deadline = time.time() + 300

    def reached(log: str) -> bool:
        if after == "one cone":
            return (bool(_cones_done(out, log, since_ns)) or "cones[demo]" in _finished(log))
        return set(after) <= _finished(log)

    while proc.poll() is None and not reached(_run_log(out, before)):
        assert time.time() < deadline, f"{phase[0]} not reached in the log"
        time.sleep(0.005)
    time.sleep(delay_s)
    kids = {k for k in _children(proc.pid) if _alive(k)}
    landed = ""
    if proc.poll() is None:
        landed = _stage_at(out, _run_log(out, before), since_ns)
        os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=120)
    assert "Traceback" not in err, err
    assert not _gone_within(kids, 5.0), f"workers left behind after a kill in {phase[0]}"
    return landed


#: where each phase's kill must land at least once (:func:`_stage_at`)
_LANDS = {"tracking": {"track[demo]"}, "melt fit": {"melt[demo]"},
          "between cones": {"between cones"}, "report": {"report[demo]"}}


@pytest.mark.slow
def test_a_run_killed_at_random_points_resumes_to_the_uninterrupted_outputs(small_site,
                                                                              tmp_path):
    """Issue 16 item 3: 20 kills (``DIRTCONE_KILL_POINTS``) on a 6-frame site, in two
    chains of ten runs, each run a --resume of the last, killed a random time into a
    phase, in the run's order: three times in tracking, twice in the melt fit, twice
    between the cones, three times in the report; by SIGKILL or SIGTERM in turn, the
    first chain serial, the next with 2 workers; then resumed to the end. Every output
    equals the uninterrupted run's, less timing and provenance; each phase was hit by a
    kill; no worker outlives its run by 5 s, no temporary file stays. The runs are the
    CLI's main forked from one process that imported the stack once (:data:`_ZYGOTE`)."""
    site = small_site
    zygote = _Zygote()
    try:
        ref = tmp_path / "ref"
        modules = tmp_path / "modules.json"
        first = zygote.start(site, ref, modules=modules)
        _, err = first.communicate(timeout=600)
        assert first.returncode == 0, err
        zygote.preload(modules)          # what a run imports, once for the other 21 runs
        stage_s = json.loads((ref / "provenance.json").read_text())["timings_s"]["demo"]
        reference = _content(ref)
        rng = random.Random(16)
        n_points = int(os.environ.get("DIRTCONE_KILL_POINTS", "20"))
        landed = []
        for chain in range(-(-n_points // len(_CHAIN))):
            out = tmp_path / f"chain{chain}"
            workers = ("--workers", "2") if chain % 2 == 1 else ()
            for k, i in enumerate(_CHAIN[:n_points - chain * len(_CHAIN)]):
                phase = _PHASES[i]
                sig = (signal.SIGKILL, signal.SIGTERM)[(chain + k) % 2]
                bound = min(phase[3] * stage_s[phase[2]], phase[4]) if phase[2] else 0.0
                where = _kill_in(zygote, site, out, phase, rng.uniform(0.0, bound), sig,
                                 workers)
                landed.append((phase[0], where))
            done = zygote.start(site, out, "--resume")
            _, err = done.communicate(timeout=600)
            assert done.returncode == 0, err
            assert not [p for p in out.rglob("*") if is_temp_file(p)]
            got = _content(out)
            assert got.keys() == reference.keys(), chain
            for key in reference:
                assert got[key] == reference[key], f"chain {chain}: {key} differs ({landed})"
            shutil.rmtree(out)
    finally:
        zygote.close()
    # every kill fell into a live run, and each phase the issue names was hit
    print("kills (meant for, landed in):", landed)          # shown with -rP
    assert len(landed) == n_points
    assert all(where for _, where in landed), landed
    for chain in range(n_points // len(_CHAIN)):     # each full chain, serial and workers
        mine = landed[chain * len(_CHAIN):(chain + 1) * len(_CHAIN)]
        for phase, lands in _LANDS.items():
            assert any(where in lands for p, where in mine if p == phase), (phase, landed)


def test_an_interrupted_rerun_leaves_no_result_of_the_old_inputs(done, tmp_path,
                                                                 monkeypatch):
    """Review 6, s1: the station log changes, the rerun is interrupted in its melt stage:
    the cone results and the report made from the old log must not stay in DIR."""
    import dataclasses

    from dirtcone.pipeline import stages

    site, out = done
    root = tmp_path / "copy"
    shutil.copytree(site.parent, root / "site")
    shutil.copytree(out, root / "out")
    for m in [*(root / "out" / ".dirtcone" / "cache").glob("*.json"),
              root / "out" / "provenance.json"]:
        m.write_text(m.read_text().replace(str(out), str(root / "out")).replace(
            str(site.parent), str(root / "site")))
    site, out = root / "site" / "site.toml", root / "out"
    station = root / "site" / "station.dat"
    station.write_text(station.read_text().replace(",1.", ",3.", 50))   # the log changes

    def interrupted(**kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(stages, "STAGES", tuple(
        dataclasses.replace(s, func=interrupted) if s.name == "melt" else s
        for s in stages.STAGES))
    with pytest.raises(KeyboardInterrupt):
        run_sites([site], out, quiet=True, resume=True)
    assert (out / "aws.nc").is_file()                       # the new series
    for name in ("melt_fit.json", "cones.csv", "cones_summary.json", "report.html"):
        assert not (out / name).exists(), name              # nothing of the old log
    assert not list((out / ".dirtcone" / "cones").glob("*.json"))
    assert list((out / ".dirtcone" / "stale").rglob("cones.csv"))      # kept aside
    monkeypatch.undo()
    again = run_sites([site], out, quiet=True, resume=True)
    assert again.ok
    status = {r.stage: r.status for r in again.results}
    assert status["weather"] == "cached" and status["melt"] == "done"
    assert status["cones"] == "done" and (out / "report.html").is_file()


_FAKE_WINDOWS = '''
import fcntl, os, struct, sys, types
# msvcrt.locking(fd, mode, n) locks n bytes from the file's position, per handle: stood in
# for by a Linux open-file-description byte-range lock, and fcntl hidden, so that
# dirtcone.io takes its Windows branch
m = types.ModuleType("msvcrt"); m.LK_NBLCK, m.LK_UNLCK = 2, 0
def locking(fd, mode, n):
    kind = fcntl.F_UNLCK if mode == m.LK_UNLCK else fcntl.F_WRLCK
    at = os.lseek(fd, 0, os.SEEK_CUR)
    fcntl.fcntl(fd, fcntl.F_OFD_SETLK, struct.pack("hhqqi4x", kind, 0, at, n, 0))
m.locking = locking
sys.modules["msvcrt"], sys.modules["fcntl"] = m, None
from dirtcone.io import FolderLock
'''


@pytest.mark.skipif(sys.platform != "linux", reason="simulated with a Linux OFD lock")
def test_the_lock_takes_its_windows_branch_where_there_is_no_fcntl(tmp_path):
    """Windows has no fcntl: the lock is msvcrt.locking of one byte far past the holder
    record (simulated here by a POSIX byte-range lock), and a second run is refused with
    the holder's pid read from the file; released, the folder is free again."""
    lock = tmp_path / "lock"
    hold = subprocess.Popen([sys.executable, "-c", _FAKE_WINDOWS + (
        "import sys, time\nl = FolderLock(sys.argv[1], what='--out X').acquire()\n"
        "print('held', flush=True)\nsys.stdin.readline()\nl.release()\nprint('released')\n"),
        str(lock)], env=ENV, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert hold.stdout.readline().strip() == "held"
        second = _FAKE_WINDOWS + (
            "import sys\ntry:\n    FolderLock(sys.argv[1], what='--out X').acquire()\n"
            "    print('acquired')\nexcept Exception as e:\n    print(type(e).__name__, e)\n")
        got = subprocess.run([sys.executable, "-c", second, str(lock)], env=ENV,
                             capture_output=True, text=True, timeout=60)
        assert f"FolderInUseError --out X is in use by another dirtcone run (pid {hold.pid} " \
               in got.stdout, got
        out, _ = hold.communicate("\n", timeout=60)
        assert "released" in out
    finally:
        if hold.poll() is None:
            hold.kill()
    got = subprocess.run([sys.executable, "-c", second, str(lock)], env=ENV,
                         capture_output=True, text=True, timeout=60)
    assert got.stdout.strip() == "acquired", got


def test_a_worker_stop_in_a_finaliser_is_not_printed_but_sent_again(monkeypatch):
    """A SIGTERM landing in a weakref callback of a worker raised _WorkerStop where Python
    can only print it ("Exception ignored in ... Traceback", seen in the kill test with 2
    workers): the worker's hook swallows it and sends SIGTERM again; anything else is
    passed on."""
    import types

    from dirtcone import executors

    sent, passed = [], []
    monkeypatch.setattr(executors, "signal_main_thread", sent.append)
    hook = executors._stop_again(passed.append)
    hook(types.SimpleNamespace(exc_value=executors._WorkerStop()))
    other = types.SimpleNamespace(exc_value=ValueError("x"))
    hook(other)
    deadline = time.time() + 120                  # a hang guard: it is sent in ms
    while not sent and time.time() < deadline:
        time.sleep(0.01)
    assert sent == [signal.SIGTERM]
    assert passed == [other]


def _task_swallowing_the_stop(seconds: float, log: str) -> str:
    """A task whose library swallows every exception, the worker's stop included; it
    writes "started" to ``log`` when it runs and "swallowed" each time it swallows."""
    with open(log, "a") as fh:
        fh.write("started\n")
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            time.sleep(0.05)
        except BaseException:      # (what a careless library does)
            with open(log, "a") as fh:
                fh.write("swallowed\n")
    return "finished"


def _wait_for_line(log: Path, line: str, *, hang_s: float = 120.0) -> None:
    """Wait until ``log`` has ``line`` (``hang_s``: a guard against a hang, not a timing)."""
    deadline = time.monotonic() + hang_s
    while not (log.exists() and line in log.read_text().split()):
        assert time.monotonic() < deadline, f"no {line!r} in {log} after {hang_s} s"
        time.sleep(0.01)


def _signal_masks() -> dict[int, int]:
    """The blocked-signal mask of each thread of this process but the main one."""
    masks = {}
    for task in Path("/proc/self/task").iterdir():
        if int(task.name) == os.getpid():
            continue
        for line in (task / "status").read_text().splitlines():
            if line.startswith("SigBlk:"):
                masks[int(task.name)] = int(line.split()[1], 16)
    return masks


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_a_worker_that_swallows_its_stop_is_ended_all_the_same(tmp_path):
    """A SIGTERM to a busy worker raises in its task; a task that swallows that (a library
    with a bare except) is ended by the worker's timer, PARENT_DEATH_GRACE_S later, instead
    of running on (a worker seen back at waiting for work, and alive, after its SIGTERM).
    What is checked does not depend on the machine's load: the stop is sent once the task
    runs, the task swallowed it, and the worker ended long before the task would have
    (its 600 s against the join's 60 s)."""
    from dirtcone import executors

    log = tmp_path / "task.log"
    with executors.make_executor(workers=2) as ex:
        masks = ex.submit(_signal_masks).result(timeout=60)
        fut = ex.submit(_task_swallowing_the_stop, 600.0, str(log))
        _wait_for_line(log, "started")
        procs = list(ex._processes.values())
        for p in procs:
            p.terminate()
        for p in procs:
            p.join(60)
        # (not is_alive(): the pool's manager thread reaps its workers too, and a join that
        # loses that race reads a dead worker as alive until the manager stores its code)
        assert all(executors.has_exited(p) for p in procs)
        assert "swallowed" in log.read_text().split()       # the stop reached the task
        deadline = time.monotonic() + 10
        while any(p.exitcode is None for p in procs) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert all(p.exitcode in (128 + signal.SIGTERM, -signal.SIGTERM) for p in procs), \
            [p.exitcode for p in procs]
        from concurrent.futures.process import BrokenProcessPool

        with pytest.raises(BrokenProcessPool):
            fut.result(timeout=30)          # the pool is broken: its workers are gone
    # the worker's own threads never take SIGTERM or SIGINT (a signal taken by one leaves
    # the main thread, the only one where Python runs the handler, waiting)
    assert masks, "the worker has its parent-watch thread"
    bits = (1 << (signal.SIGTERM - 1)) | (1 << (signal.SIGINT - 1))
    assert all(m & bits == bits for m in masks.values()), masks
