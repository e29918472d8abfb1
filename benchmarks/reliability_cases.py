"""The reliability review's cases (../shared/docs/reliability_review.md), re-made from the
sample data and run through the CLI: prints one line per case with the exit code and the
first line of the message, for docs/reliability.md.

    PYTHONPATH=. python benchmarks/reliability_cases.py [--quick]

``--quick`` leaves out the cases that need a full run (concurrency, kills, the 1970 frame);
``--new`` runs only the second review's cases (findings 1-9, 11, 12, 14).
Each case makes its inputs in a scratch folder; nothing outside it is written.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TL = REPO / "sample_data" / "timelapse_demo"
AWS = REPO / "sample_data" / "aws_demo"
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
MODEL = """
[model]
geometry = "3d"
theta_deg = 49.0
theta0_deg = 55.0
A = 0.6
alpha_dirt = 0.20
lambda_W_mK = 0.73
fit = "f"
band_samples = 40

[melt]
model = "constant-T"
bootstrap = 20
"""


def make_site(folder: Path, name: str = "demo", n_frames: int = 8) -> Path:
    folder.mkdir(parents=True)
    (folder / "frames").mkdir()
    for p in sorted((TL / "frames").iterdir())[:n_frames]:
        shutil.copy(p, folder / "frames" / p.name)
    shutil.copy(AWS / "station.dat", folder / "station.dat")
    aws = (AWS / "site.toml").read_text().replace('name = "aws_demo"', f'name = "{name}"')
    tl = re.sub(r'(right_base_px = \[[^\]]*\]\n)',
                r'\1[cones.model]\nR0_m = 0.24\ne_t0_m = 0.045\nV0_m3 = 0.007\n'
                r'[cones.model.sigma]\nV0_m3 = 0.001\n', (TL / "site.toml").read_text())
    site = folder / "site.toml"
    site.write_text(aws + "\n" + tl + MODEL)
    return site


def cli(*argv: str) -> tuple[int, str]:
    """The CLI in this process: (exit code, first line of stderr or stdout)."""
    from dirtcone.cli import main

    err, out = io.StringIO(), io.StringIO()
    with redirect_stderr(err), redirect_stdout(out):
        try:
            rc = main(list(argv))
        except SystemExit as exc:           # argparse
            rc = exc.code
        except BaseException as exc:
            rc, err = "TRACEBACK", io.StringIO(f"{type(exc).__name__}: {exc}")
    text = [x for x in err.getvalue().splitlines() if "error" in x.lower()] or \
        err.getvalue().splitlines() or out.getvalue().splitlines() or [""]
    return rc, text[0][:230]


def edited(base: Path, dest: Path, *subs: tuple[str, str], append: str = "") -> Path:
    shutil.copytree(base.parent, dest)
    text = (dest / "site.toml").read_text()
    for old, new in subs:
        assert old in text, old
        text = text.replace(old, new, 1)
    (dest / "site.toml").write_text(text + append)
    return dest / "site.toml"


def classify(rc, message: str) -> str:
    """The review's class of a case from its exit code and message: TB (a traceback), OK
    (exit 0), CE (a clear error: exit != 0, one line)."""
    if rc == "TRACEBACK" or "Traceback" in message:
        return "TB"
    return "OK" if rc == 0 else "CE"


def report(case: str, rc, message: str, cls: str | None = None) -> None:
    cls = cls or ("-" if rc == "-" else classify(rc, message))
    print(f"| {case} | {rc} | {cls} | {message.replace('|', '/')} |", flush=True)


def load_cases(W: Path, base: Path) -> None:
    cone1 = "[cones.model]\nR0_m = 0.24"
    runs = {
        "cone names `cone 1` and `cone_1`": [('name = "cone-1"', 'name = "cone 1"'),
                                             ('name = "cone-2"', 'name = "cone_1"')],
        "cone name `../../x`": [('name = "cone-1"', 'name = "../../x"')],
        "[site] name = \"\"": [('name = "demo"', 'name = ""')],
        "sigma key `V0_m` (typo of V0_m3)": [("[cones.model.sigma]\nV0_m3", "[cones.model.sigma]\nV0_m")],
        "sigma V0_m3 = nan": [("[cones.model.sigma]\nV0_m3 = 0.001", "[cones.model.sigma]\nV0_m3 = nan")],
        "sigma V0_m3 = -0.001": [("[cones.model.sigma]\nV0_m3 = 0.001", "[cones.model.sigma]\nV0_m3 = -0.001")],
        "[camera.scale] length_m = inf": [("length_m = 1.5", "length_m = inf")],
        "[weather] shortwave_factor = inf": [("lapse_rate_K_per_km = 6.5", "lapse_rate_K_per_km = 6.5\nshortwave_factor = inf")],
        "[weather] wind_factor = 1e300": [("lapse_rate_K_per_km = 6.5", "lapse_rate_K_per_km = 6.5\nwind_factor = 1e300")],
        "[cones.model] R0_m = 1e30": [(cone1, "[cones.model]\nR0_m = 1e30")],
        "[cones.model] R0_m = -0.24": [(cone1, "[cones.model]\nR0_m = -0.24")],
        "[cones.model] V0_m3 = 0": [("V0_m3 = 0.007", "V0_m3 = 0.0")],
        "[cones.model] e_t0_m = inf": [("e_t0_m = 0.045", "e_t0_m = inf")],
        "[cones.model] theta_deg = 95": [(cone1, "[cones.model]\ntheta_deg = 95.0\nR0_m = 0.24")],
        "[cones.model] f = -1": [(cone1, "[cones.model]\nf = -1.0\nR0_m = 0.24")],
        "[weather.columns] Tair_avg (misspelt)": [('air_temperature = "Tair_Avg"', 'air_temperature = "Tair_avg"')],
        "[melt] model = constnat-T": [('model = "constant-T"', 'model = "constnat-T"')],
        "[melt] bootstrap = -5": [("bootstrap = 20", "bootstrap = -5")],
        "[melt] bootstrap = 100000000": [("bootstrap = 20", "bootstrap = 100000000")],
        "[melt] seed = -1": [("bootstrap = 20", "bootstrap = 20\nseed = -1")],
        "[model] A = -0.6": [("A = 0.6", "A = -0.6")],
        "[model] alpha_dirt = 5": [("alpha_dirt = 0.20", "alpha_dirt = 5.0")],
        "[model] theta_deg = 0": [("theta_deg = 49.0", "theta_deg = 0.0")],
        "[model] theta_deg = 90": [("theta_deg = 49.0", "theta_deg = 90.0")],
        "[model] theta_deg = -49": [("theta_deg = 49.0", "theta_deg = -49.0")],
        "[model] lambda_W_mK = inf": [("lambda_W_mK = 0.73", "lambda_W_mK = inf")],
        "[model] without lambda_W_mK or delta_m": [("lambda_W_mK = 0.73\n", "")],
        "[report] contact_sheet_frames = -3": [("[melt]", "[report]\ncontact_sheet_frames = -3\n[melt]")],
        "[report] contact_sheet_frames = 1000000": [("[melt]", "[report]\ncontact_sheet_frames = 1000000\n[melt]")],
    }
    for i, (case, subs) in enumerate(runs.items()):
        site = edited(base, W / f"load{i}", *subs)
        t0 = time.perf_counter()
        rc, msg = cli("run", str(site), "--out", str(W / f"load{i}" / "out"), "--quiet")
        wrote = (W / f"load{i}" / "out" / "tracks.csv").exists()
        report(f"{case} ({time.perf_counter() - t0:.1f} s{', tracked' if wrote else ''})",
               rc, msg)
    # 1000 cones
    text = base.read_text()
    block = text[text.index("[[cones]]"):text.index("[[cones]]", text.index("[[cones]]") + 1)]
    many = "".join(block.replace('name = "cone-1"', f'name = "c{i}"') for i in range(1000))
    site = edited(base, W / "many", (block, many))
    t0 = time.perf_counter()
    rc, msg = cli("run", str(site), "--out", str(W / "many" / "out"), "--quiet")
    report(f"1000 cones ({time.perf_counter() - t0:.1f} s)", rc, msg)
    # traversal by site names in a multi-site run
    victim = W / "victim"
    victim.mkdir()
    (victim / "report.html").write_text("precious")
    for name in ("../../x", str(victim)):
        a = edited(base, W / f"mA{len(name)}", ('name = "demo"', 'name = "siteA"'))
        v = edited(base, W / f"mV{len(name)}", ('name = "demo"', f'name = "{name}"'))
        rc, msg = cli("run", str(a), str(v), "--out", str(W / "mt" / "out"), "--quiet")
        report(f"multi-site [site] name = {name!r}", rc, msg)
    report("victim/report.html untouched", "-",
           str((victim / "report.html").read_text() == "precious"))
    # station log and frames folder as special files
    s = edited(base, W / "loopst", ('file = "station.dat"', 'file = "loop.dat"'))
    (W / "loopst" / "loop.dat").symlink_to(W / "loopst" / "loop.dat")
    report("station log is a symlink loop (run)", *cli("run", str(s), "--out", str(W / "o1")))
    report("station log is a symlink loop (weather)",
           *cli("weather", str(s), "--out", str(W / "o1.nc")))
    s = edited(base, W / "loopfr", ('frames = "frames"', 'frames = "loopframes"'))
    (W / "loopfr" / "loopframes").symlink_to(W / "loopfr" / "loopframes")
    report("frames folder is a symlink loop (run)", *cli("run", str(s), "--out", str(W / "o2")))
    report("frames folder is a symlink loop (track)",
           *cli("track", str(s), "--out", str(W / "o3")))
    # a TOA5 header field of 200 kB
    s = edited(base, W / "longfield")
    st = W / "longfield" / "station.dat"
    lines = st.read_bytes().split(b"\n")
    first = lines[0].split(b",")
    first[1] = b'"' + b"S" * 200_000 + b'"'
    lines[0] = b",".join(first)
    st.write_bytes(b"\n".join(lines))
    report("TOA5 station name of 200 kB (weather)",
           *cli("weather", str(s), "--out", str(W / "long.nc")))
    # fit-melt options and ablation files
    abl = (AWS / "ablation.csv").read_text().splitlines()
    head = [x for x in abl if x.startswith(("#", "time"))]
    rows = [x.split(",") for x in abl if not x.startswith(("#", "time"))]
    for case, rowfun in (("ablation with one -9999 height",
                          lambda i, z: -9999.0 if i == 5 else z),
                         ("ablation heights in mm", lambda i, z: 1000 * z)):
        path = W / f"abl{len(case)}.csv"
        path.write_text("\n".join(head + [f"{t},{rowfun(i, float(z))}"
                                          for i, (t, z) in enumerate(rows)]) + "\n")
        report(case, *cli("fit-melt", str(AWS / "site.toml"), "--ablation", str(path),
                          "--out", str(W / "f.json")))
    for opt in (["--bootstrap", "-5"], ["--bootstrap", "100000000"], ["--bootstrap", "1e8"],
                ["--seed", "-1"]):
        report(f"fit-melt {' '.join(opt)}",
               *cli("fit-melt", str(AWS / "site.toml"), "--ablation",
                    str(AWS / "ablation.csv"), "--out", str(W / "f.json"), *opt))
    # simulate
    for case, table in (("g_m_s2 = inf", "[run]\ng_m_s2 = inf"),
                        ("area_density_kg_m2 = inf", "[grains]\narea_density_kg_m2 = inf"),
                        ("dimer_cohesion_N = inf", "[contact]\ndimer_cohesion_N = inf"),
                        ("T_air_C = inf", "[thermal]\nT_air_C = inf"),
                        ("v_ice_m_s = inf", "[run]\nv_ice_m_s = inf"),
                        ("k_n_N_m = inf", "[contact]\nk_n_N_m = inf"),
                        ("dt_s = inf", "[run]\ndt_s = inf"),
                        ("n_layers = 1000000000", "[thermal]\nn_layers = 1000000000"),
                        ("mean_radius_m = inf", "[grains]\nmean_radius_m = inf"),
                        ("z_ice_end_m = inf", "[run]\nz_ice_end_m = inf"),
                        ("pile of 100000 <r>", "[pile]\ne_t0_over_r = 100000.0\n"
                                               "R0_over_r = 100000.0")):
        cfg = W / f"sim{abs(hash(case))}.toml"
        cfg.write_text(f'preset = "demo"\n{table}\n')
        t0 = time.perf_counter()
        rc, msg = cli("simulate", str(cfg), "--out", str(W / "simout"), "--max-wall-s", "40")
        report(f"simulate {case} ({time.perf_counter() - t0:.1f} s)", rc, msg)


def _children(pid: int) -> set[int]:
    kids = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            kids.add(int(stat.parent.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def start(site: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "dirtcone.cli", "run", str(site), "--out",
                             str(out), "--quiet", *extra], env=ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def run_cases(W: Path, base: Path) -> None:
    # concurrency: two different sites into one DIR at once
    b = edited(base, W / "siteB", ('name = "demo"', 'name = "other"'))
    p1, p2 = start(base, W / "c3"), None
    time.sleep(0.5)
    p2 = start(b, W / "c3")
    e2 = p2.communicate(timeout=600)[1]
    e1 = p1.communicate(timeout=600)[1]
    report("c3: two sites into one DIR at once: first run", p1.returncode,
           (e1.strip().splitlines() or ["ok"])[-1])
    report("c3: second run", p2.returncode, (e2.strip().splitlines() or [""])[-1][:230])
    # kills with workers
    for sig in (signal.SIGKILL, signal.SIGTERM, signal.SIGINT):
        out = W / f"kill{int(sig)}"
        p = start(base, out, "--workers", "2")
        deadline = time.time() + 120
        while time.time() < deadline and len(_children(p.pid)) < 2:
            time.sleep(0.05)
        kids = _children(p.pid)
        time.sleep(3.0)
        (os.killpg if sig == signal.SIGINT else os.kill)(p.pid, sig)
        t0 = time.time()
        while time.time() - t0 < 10 and any(_alive(k) for k in kids):
            time.sleep(0.01)
        gone_s = time.time() - t0
        err = p.communicate(timeout=120)[1]
        left = [k for k in kids if _alive(k)]
        gone = "still alive" if left else f"gone {gone_s:.2f} s after the signal"
        prov = out / "provenance.json"
        rec = json.loads(prov.read_text()) if prov.is_file() else {}
        tmp = [q.name for q in out.rglob(".*.tmp*")]
        report(f"--workers 2, {signal.Signals(sig).name} during tracking", p.returncode,
               f"workers {gone}; traceback: {'Traceback' in err}; provenance interrupted="
               f"{rec.get('interrupted')} error={rec.get('error')}; temp files: {len(tmp)}")
        for k in left:
            os.kill(k, signal.SIGKILL)
        done = subprocess.run([sys.executable, "-m", "dirtcone.cli", "run", str(base),
                               "--out", str(out), "--resume", "--quiet"], env=ENV,
                              capture_output=True, text=True, timeout=600)
        tmp = [q.name for q in out.rglob(".*.tmp*")]
        report("  then --resume", done.returncode, f"temp files left: {len(tmp)}")
    # the 1970 frame
    from PIL import Image

    site = edited(base, W / "f1970")
    frames = W / "f1970" / "frames"
    src = sorted(frames.iterdir())[0]
    img = Image.open(src)
    exif = img.getexif()
    exif[306] = "1970:01:01 00:00:00"
    exif.get_ifd(0x8769)[36867] = "1970:01:01 00:00:00"
    img.save(frames / "IMG_19700101_000000.jpg", exif=exif, quality=95)
    rc, _msg = cli("run", str(site), "--out", str(W / "f1970" / "out"), "--quiet")
    summ = json.loads((W / "f1970" / "out" / "cones_summary.json").read_text())
    ref = subprocess.run([sys.executable, "-m", "dirtcone.cli", "run", str(base), "--out",
                          str(W / "ref"), "--quiet"], env=ENV, capture_output=True, text=True)
    assert ref.returncode == 0, ref.stderr
    rsum = json.loads((W / "ref" / "cones_summary.json").read_text())
    fits = "; ".join(f"{c}: n_obs {s['observed']['n']} vs {rsum['cones'][c]['observed']['n']}, "
                     f"rmse {s['fit']['rmse_m']:.4f} vs {rsum['cones'][c]['fit']['rmse_m']:.4f} m"
                     for c, s in summ["cones"].items())
    notes = [n for n in summ["notes"] if n.startswith("time_outlier")]
    report("a frame with EXIF 1970 (run)", rc, f"{fits}; note: {notes[0][:90] if notes else None}")


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and "logs" not in p.parts}


def _in(folder: Path, argv: list[str]) -> tuple[int, str]:
    """The CLI run from ``folder`` (its working directory)."""
    old = os.getcwd()
    os.chdir(folder)
    try:
        return cli(*argv)
    finally:
        os.chdir(old)


def new_cases(W: Path, base: Path) -> None:
    """The cases of the second review fixed on branch reliability (findings 1-9, 11, 12)."""
    from PIL import Image

    from dirtcone.io import locked_output

    # 1. a finished DIR, relative --out, as on the command line
    proj = W / "own"
    shutil.copytree(base.parent, proj / "site")
    rc, msg = _in(proj, ["run", "site/site.toml", "--out", "out", "--quiet"])
    report("own: a finished run (reference)", rc, msg)
    before = _tree(proj / "out")
    shutil.copytree(proj / "out", proj / "out_copy")
    rc, msg = _in(proj, ["run", "site/site.toml", "--out", "out_copy", "--resume", "--quiet"])
    same = _tree(proj / "out") == before
    report("1. --resume in a copied DIR: the original untouched", rc,
           f"original untouched: {same}", "OK" if same and rc == 0 else "DL")
    # 2. another working directory, --force, files of the cwd that look like outputs
    decoy = W / "decoy"
    (decoy / "out").mkdir(parents=True)
    for name in ("aws.nc", "tracks.csv"):
        (decoy / "out" / name).write_text("precious")
    rc, msg = _in(decoy, ["run", "../own/site/site.toml", "--out", "../own/out", "--resume",
                          "--force", "--quiet"])
    kept = all((decoy / "out" / n).read_text() == "precious" for n in ("aws.nc", "tracks.csv"))
    report("2. a run from another cwd with --force: its files untouched", rc,
           f"cwd files untouched: {kept}; {msg}", "OK" if kept and rc == 0 else "WO")
    # 14. a linked qa/ out of DIR
    victim = W / "victim_qa"
    victim.mkdir()
    shutil.copytree(proj / "out", proj / "out_sym")
    shutil.rmtree(proj / "out_sym" / "qa")
    (proj / "out_sym" / "qa").symlink_to(victim)
    rc, msg = _in(proj, ["run", "site/site.toml", "--out", "out_sym", "--resume", "--quiet"])
    report("14. qa/ a link out of DIR", rc, msg,
           "WO" if any(victim.iterdir()) else classify(rc, msg))
    # 3. one lock for every command that writes
    sweep = W / "sw.toml"
    sweep.write_text('preset = "demo"\n[sweep]\nmu = [0.3, 0.6]\n')
    for name, out, folder, argv in (
            ("simulate", W / "lk_sim", True, ["simulate", "--preset", "demo"]),
            ("sweep", W / "lk_sweep", True, ["sweep", str(sweep)]),
            ("track", W / "lk_track", True, ["track", str(base)]),
            ("weather", W / "lk_w.nc", False, ["weather", str(base)]),
            ("fit-melt", W / "lk_fit.json", False,
             ["fit-melt", str(AWS / "site.toml"), "--ablation", str(AWS / "ablation.csv")])):
        with locked_output(out, folder=folder):
            rc, msg = cli(*argv, "--out", str(out))
        report(f"3. `{name}` while another command holds its --out", rc, msg)
    # 4, 5, 11. scale plausibility
    cone1 = "[cones.model]\nR0_m = 0.24"
    for i, (case, camera, extra) in enumerate((
            ("distance_m = 0.01", "", "distance_m = 0.01\n"),
            ("distance_m = 1e6", "", "distance_m = 1e6\n"),
            ("distance_sigma_m = 1e6", "", "distance_m = 4.0\ndistance_sigma_m = 1e6\n"),
            ("[camera] tilt_deg = -80", "tilt_deg = -80.0\nfocal_px = 880.0\n",
             "distance_m = 4.0\n"),
            ("[camera] focal_px = 1e9", "tilt_deg = 6.0\nfocal_px = 1e9\n",
             "distance_m = 4.0\n"),
            ("a level rod (two points at one y)", "tilt_deg = 6.0\nfocal_px = 880.0\n",
             "scale = { points_px = [[100.0, 540.0], [300.0, 540.0]], length_m = 0.5 }\n"))):
        site = edited(base, W / f"pl{i}", ('timezone = "Europe/Paris"\n',
                                           'timezone = "Europe/Paris"\n' + camera),
                      (cone1, extra + cone1))
        rc, msg = cli("run", str(site), "--out", str(W / f"pl{i}" / "out"), "--quiet")
        report(f"4. cone-1 {case}", rc, msg)
    # 4. a third cone whose scale is 10x off: named and left out of the melt fit
    text = base.read_text()
    second = text.index("[[cones]]", text.index("[[cones]]") + 1)
    block = text[second:text.index("[model]")]
    third = block.replace('name = "cone-2"', 'name = "cone-3"').replace(
        "[cones.model]", f"px_per_m = {229.06 / 1.5 / 10:.3f}\n[cones.model]")
    site = edited(base, W / "outlier", ("[model]", third + "[model]"))
    rc, msg = cli("run", str(site), "--out", str(W / "outlier" / "out"), "--quiet")
    fit = json.loads((W / "outlier" / "out" / "melt_fit.json").read_text()) \
        if (W / "outlier" / "out" / "melt_fit.json").is_file() else {}
    named = "cone_outlier" in json.dumps(fit) or "cone_outlier" in msg
    report("4. cone-3 with px_per_m 10x off (3 cones)", rc,
           f"cone_outlier named: {named}; {msg}", "OK" if named else "SG")
    # 6. [melt] ablation_column in run
    site = edited(base, W / "abl", ('[weather.units]\n',
                                    '[weather.units]\ndistance_to_surface = "m"\n'),
                  ("[melt]\n", '[melt]\nablation_column = "SR50_Avg"\n'
                                'ablation_sensor = "stake"\n'))
    import numpy as np
    import pandas as pd

    st = W / "abl" / "station.dat"
    truth = pd.read_csv(AWS / "ablation.csv", comment="#")
    tt = pd.to_datetime(truth["time"]).dt.tz_localize(None).astype("int64")
    rows = []
    for i, line in enumerate(st.read_text().splitlines()):
        if i in (1, 2, 3):
            line += (',"SR50_Avg"', ',"m"', ',"Avg"')[i - 1]
        elif i > 3:
            t = pd.Timestamp(line.split(",")[0].strip('"')).value
            line += f",{1.5 + float(np.interp(t, tt, truth['z_ice_m'])):.4f}"
        rows.append(line)
    st.write_text("\n".join(rows) + "\n")
    report("6. [melt] ablation_column in run", *cli("run", str(site), "--out",
                                                    str(W / "abl" / "out"), "--quiet"))
    site = edited(base, W / "abl2", ("[melt]\n", '[melt]\nablation_column = "NOPE"\n'))
    t0 = time.perf_counter()
    rc, msg = cli("run", str(site), "--out", str(W / "abl2" / "out"), "--quiet")
    tracked = (W / "abl2" / "out" / "tracks.csv").exists()
    report(f"6. [melt] ablation_column not in the log ({time.perf_counter() - t0:.1f} s"
           f"{', tracked' if tracked else ''})", rc, msg, "ML" if tracked else None)
    # 7. sizes and long lines
    for i, (case, fmt, make) in enumerate((
            ("station log: 1 GiB of NUL (sparse)", "toa5", lambda p: os.truncate(p, 1 << 30)),
            ("netCDF: 1 GiB sparse", "netcdf", lambda p: os.truncate(p, 1 << 30)),
            ("station log: first line of 100 kB NUL", "toa5",
             lambda p: p.write_bytes(b"\x00" * 100_000 + b"\n1,2\n")))):
        site = edited(base, W / f"sz{i}", ('format = "toa5"', f'format = "{fmt}"'))
        st = W / f"sz{i}" / "station.dat"
        st.write_bytes(b"")
        make(st)
        t0 = time.perf_counter()
        rc, msg = cli("weather", str(site), "--out", str(W / f"sz{i}" / "w.nc"))
        report(f"7. {case} ({time.perf_counter() - t0:.1f} s, message {len(msg)} chars)",
               rc, msg[:200])
    # 8. bad frames
    src = sorted((base.parent / "frames").iterdir())
    for i, case in enumerate(("EXIF 9999:12:31", "SOF header 60000x60000")):
        site = edited(base, W / f"fr{i}")
        frames = W / f"fr{i}" / "frames"
        if i == 0:
            img = Image.open(src[1])
            exif = img.getexif()
            exif[306] = exif.get_ifd(0x8769)[36867] = "9999:12:31 23:59:59"
            img.save(frames / "IMG_x.jpg", exif=exif, quality=95)
        else:
            data = bytearray(src[1].read_bytes())
            j = next(j for j in range(len(data) - 1)
                     if data[j] == 0xFF and data[j + 1] in (0xC0, 0xC1, 0xC2))
            data[j + 5:j + 9] = (60000).to_bytes(2, "big") * 2
            (frames / "IMG_bomb.jpg").write_bytes(bytes(data))
        rc, msg = cli("run", str(site), "--out", str(W / f"fr{i}" / "out"), "--quiet")
        stab = W / f"fr{i}" / "out" / "stabilization.csv"
        flag = [x for x in stab.read_text().splitlines()
                if "IMG_x" in x or "IMG_bomb" in x] if stab.is_file() else []
        report(f"8. a frame with {case} (run)", rc,
               f"{msg or 'ok'}; its row: {flag[0][:120] if flag else None}")
        if i == 1:
            report("8. `pick` on the 60000x60000 frame",
                   *cli("pick", str(frames / "IMG_bomb.jpg"), "--out", str(W / "p.html")))
    # 12. site files
    for i, (case, data) in enumerate((
            ("Latin-1 byte in a cone name", base.read_bytes().replace(
                b'name = "cone-1"', 'name = "c\xf4ne"'.encode("latin-1"))),
            ("saved as UTF-16", base.read_text().encode("utf-16")),
            ("y = [[[...]]] 100 000 deep", b"y = " + b"[" * 100_000 + b"]" * 100_000 + b"\n"),
            ("UTF-8 BOM", b"\xef\xbb\xbf" + base.read_bytes()))):
        site = edited(base, W / f"enc{i}")
        site.write_bytes(data)
        report(f"12. site file: {case} (run --check)",
               *cli("run", str(site), "--out", str(W / f"enc{i}" / "out"), "--check"))
    # 9. a full disk (a tmpfs of 3 MiB: needs root)
    full = W / "full"
    full.mkdir()
    mounted = os.name == "posix" and os.geteuid() == 0 and subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(full)],
        capture_output=True).returncode == 0
    if not mounted:
        report("9. a full disk", "-", "not run (mounting a tmpfs needs root)")
        return
    try:
        rc, msg = cli("run", str(base), "--out", str(full / "out"), "--quiet")
        report("9. --out on a 3 MiB tmpfs (fills during the run)", rc, msg)
        shutil.rmtree(full / "out")
        with open(full / "fill", "wb") as fh:
            with contextlib.suppress(OSError):
                while True:
                    fh.write(b"\0" * (1 << 16))
        rc, msg = cli("run", str(base), "--out", str(full / "out"), "--quiet")
        lock = full / "out" / ".dirtcone" / "lock"
        report("9. --out on a full tmpfs (the lock cannot be written)", rc,
               f"{msg}; lock record: {'absent' if not lock.exists() else lock.stat().st_size}")
    finally:
        subprocess.run(["umount", str(full)], capture_output=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--new", action="store_true",
                    help="only the second review's cases (fixed on branch reliability)")
    args = ap.parse_args()
    W = Path(tempfile.mkdtemp(prefix="dirtcone-review-"))
    base = make_site(W / "base")
    print("| case | exit code | class | message (first line) |\n|---|---|---|---|")
    if not args.new:
        load_cases(W, base)
    new_cases(W, base)
    if not args.quick and not args.new:
        run_cases(W, base)
    shutil.rmtree(W)


if __name__ == "__main__":
    main()
