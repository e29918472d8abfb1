"""Every check ``dirtcone run`` makes before anything is written: the executor options,
the site files (each read and checked completely), the output folder, and that no input
is an output (inputs are never overwritten) and DIR holds no other set of sites."""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path

from dirtcone.errors import ConfigError
from dirtcone.io import read_json_if_present
from dirtcone.pipeline import outputs as registry
from dirtcone.pipeline.site import SiteFile, load_site_file, timelapse_site, weather_site

log = logging.getLogger(__name__)


def _written(stages=None) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The files at the top of a site's output folder and the folders its stages write:
    the registry's, and those of every declared stage."""
    from dirtcone.pipeline.graph import declared_stages

    outputs = (*registry.SITE_OUTPUTS,
               *(o for s in (declared_stages() if stages is None else stages)
                 for o in s.writes))
    return registry.output_files(outputs), registry.output_dirs(outputs)


def check_run_options(workers: int | None, scheduler: str | None,
                      timeout_s: float = 5.0) -> None:
    """Refuse bad executor options before anything is written: ``workers`` below 1, both
    options at once, or a scheduler that does not answer within ``timeout_s``."""
    import socket
    from urllib.parse import urlparse

    if workers is not None and scheduler is not None:
        raise ConfigError("give either --workers or --scheduler, not both")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    if scheduler is None:
        return
    url = urlparse(scheduler if "://" in scheduler else f"tcp://{scheduler}")
    if url.scheme not in ("tcp", "tls") or not url.hostname:
        return          # inproc://, ucx://...: left to Dask to check
    port = url.port or 8786
    try:
        with socket.create_connection((url.hostname, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise ConfigError(f"--scheduler {scheduler}: no Dask scheduler answers at "
                          f"{url.hostname}:{port} within {timeout_s:g} s ({exc.strerror or exc}); "
                          f"start one (dask scheduler) or check the address") from None


def load_sites(site_paths) -> list[SiteFile]:
    """Every site file read and checked (each path once), before any work."""
    seen, sites = set(), []
    for p in site_paths:
        key = Path(p).resolve()
        if key in seen:
            log.warning("site file %s given twice: run once", p)
            continue
        seen.add(key)
        sites.append(load_site_file(p))
    by_name: dict[str, list[str]] = {}
    for s in sites:
        by_name.setdefault(s.name, []).append(str(s.path))
    shared = {k: v for k, v in by_name.items() if len(v) > 1}
    if shared:
        name, files = next(iter(shared.items()))
        raise ConfigError(f"the site files {' and '.join(files)} share the [site] name "
                          f"{name!r} (their outputs would mix): give each [site] name a "
                          f"different value")
    return sites


def check_out_dir(out_dir: Path) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir} is a file: give a folder (it is created if "
                          f"needed)")
    parent = next((p for p in [out_dir, *out_dir.parents] if p.exists()), None)
    if parent is not None and not os.access(parent, os.W_OK):
        raise ConfigError(f"--out {out_dir}: cannot create or write it ({parent} is not "
                          f"writable): give another folder")


def site_inputs(site: SiteFile) -> dict[Path, str]:
    """Every file a site's run reads, with what it is."""
    inputs = {site.path.resolve(): "the site file"}
    if site.kind == "field":
        tl = timelapse_site(site)
        if tl.frames_dir.is_dir():
            for p in tl.frames_dir.iterdir():
                if p.is_file():
                    inputs[p.resolve()] = "a frame ([camera] frames)"
        if tl.picks_path is not None:
            inputs[tl.picks_path.resolve()] = "[camera] picks"
        inputs[weather_site(site).weather_file.resolve()] = "the station log ([weather] file)"
        if site.melt.ablation:
            inputs[site.resolve(site.melt.ablation)] = "[melt] ablation"
    if site.lab is not None:
        inputs[site.resolve(site.lab.observations)] = "[lab] observations"
    if site.has_simulation and "config" in site.data["simulation"]:
        inputs[site.resolve(site.data["simulation"]["config"])] = "[simulation] config"
    return inputs


def refuse_overwriting_inputs(sites: Sequence[SiteFile], out_of: dict[str, Path],
                              out_dir: Path) -> None:
    """ConfigError naming both paths when a file the run reads is one it would write (or
    lies in a folder it writes), or when outputs would land in a frames folder."""
    files: dict[Path, str] = {}
    folders: dict[Path, str] = {}
    site_files, site_dirs = _written()
    for name, o in out_of.items():
        o = o.resolve()
        files.update({o / n: f"the output {n} of site {name}" for n in site_files})
        folders.update({o / n: f"the output folder {n}/ of site {name}"
                        for n in site_dirs})
    root = out_dir.resolve()
    files.update({root / n: f"the run's {n}" for n in registry.RUN_OUTPUT_FILES})
    folders.update({root / n: f"the run's folder {n}/" for n in registry.RUN_OUTPUT_DIRS})
    advice = ("inputs are never overwritten: give another --out, or keep the input outside "
              "it (to correct the tracker's points, copy picks_export.csv next to the site "
              "file, correct it, and name the copy in [camera] picks)")
    for s in sites:
        for path, what in site_inputs(s).items():
            if path in files:
                raise ConfigError(f"{path} is {what} of {s.path.name} and also "
                                  f"{files[path]} in {out_of[s.name]}: {advice}")
            for folder, fwhat in folders.items():
                if folder == path or folder in path.parents:
                    raise ConfigError(f"{path} is {what} of {s.path.name} and lies in "
                                      f"{fwhat} ({folder}), which the run writes: {advice}")
        if s.kind == "field":
            frames = timelapse_site(s).frames_dir.resolve()
            for name, o in out_of.items():
                if o.resolve() == frames:
                    raise ConfigError(f"--out {out_dir}: the outputs of site {name} would go "
                                      f"into the frames folder {frames} of {s.path.name} "
                                      f"(and be read as frames next time): give another "
                                      f"--out")


def previous_record(out_dir: Path) -> dict | None:
    return read_json_if_present(out_dir / "provenance.json")


def _site_set(record: dict, out_dir: Path) -> dict[str, str]:
    """The site files of a record, resolved: against DIR for a record whose paths are
    relative to it, else (an older record) against the working directory."""
    base = out_dir if record.get("paths") == "relative to --out" else Path()
    return {name: str((base / s.get("site_file", "")).resolve())
            for name, s in record.get("sites", {}).items()}


def check_own_folders(out_of: dict[str, Path], out_dir: Path) -> None:
    """ConfigError when a folder the run writes in DIR (qa/, simulation/, logs/,
    .dirtcone/ and its cache/, stale/, cones/) is a link that leads out of DIR: nothing
    is written or moved outside --out."""
    from dirtcone.io import check_inside

    _, dirs = _written()
    folders = [out_dir / d for d in registry.RUN_OUTPUT_DIRS]
    folders += [out_dir / ".dirtcone" / d for d in ("cache", "stale", "cones")]
    for o in out_of.values():
        folders += [o, *(o / d for d in dirs), o / ".dirtcone" / "cones"]
    for folder in dict.fromkeys(folders):
        if os.path.lexists(folder):
            check_inside(folder, out_dir, what=f"the folder {folder.name}/ of the run")


def refuse_other_sites(out_dir: Path, sites: Sequence[SiteFile], force: bool) -> dict | None:
    """The previous record of DIR when it is of the same sites; a ConfigError when it names
    other sites (unless ``force``)."""
    prev = previous_record(out_dir)
    if prev is None:
        return None
    now = {s.name: str(s.path.resolve()) for s in sites}
    before = _site_set(prev, out_dir)
    # (a DIR copied to another depth: its site files by their absolute paths)
    absolute = {name: s.get("site_file_absolute") for name, s in prev.get("sites", {}).items()}
    if before == now or absolute == now:
        return prev
    if not force:
        listed = ", ".join(f"{k} ({v})" for k, v in sorted(before.items())) or "none"
        raise ConfigError(f"--out {out_dir} holds the results of other sites: {listed}; "
                          f"give another --out, or --force to run there (the earlier "
                          f"outputs are then moved to {out_dir / '.dirtcone' / 'stale'})")
    log.warning("--force: %s held the results of %s; they are replaced", out_dir, before)
    return None

