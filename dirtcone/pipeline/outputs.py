"""Every file ``dirtcone run`` writes, each declared once with what it holds.

The registry of the run's outputs (OGGM's ``cfg.BASENAMES``: a documented table of every
file a task writes). A stage declares the :class:`Output` objects it reads and writes
(:mod:`dirtcone.pipeline.stages`); the pre-flight checks, the cache keys and the report's
list of files are derived from them, so a file's name is spelt in one place.

Names are relative to a site's output folder (``qa/*.png``: a pattern; ``{cone}``: one file
per cone, named by the cone's file name).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Output:
    """One output file of a site's run (or a pattern of them)."""

    name: str            #: relative to the site's output folder
    description: str     #: what it holds (the report's list of outputs shows it)

    @property
    def is_pattern(self) -> bool:
        return "*" in self.name

    @property
    def per_cone(self) -> bool:
        return "{cone}" in self.name

    @property
    def folder(self) -> str | None:
        """The sub-folder of the site's output folder it lies in (None: at the top)."""
        parts = Path(self.name).parts
        return parts[0] if len(parts) > 1 else None

    def at(self, out: str | Path, cone: str | None = None) -> Path:
        """The path in the output folder ``out`` (for a per-cone file: of ``cone``)."""
        if self.per_cone:
            from dirtcone.io import file_name

            if cone is None:
                raise ValueError(f"{self.name}: a per-cone output needs its cone")
            return Path(out) / self.name.format(cone=file_name(cone, key=f"cone {cone!r}"))
        return Path(out) / self.name

    def existing(self, out: str | Path) -> list[Path]:
        """The files of this output that exist in ``out`` (a pattern's, sorted)."""
        if self.is_pattern:
            p = Path(self.name)
            return sorted((Path(out) / p.parent).glob(p.name))
        path = Path(out) / self.name
        return [path] if path.is_file() else []


# the tracker (dirtcone.timelapse.process.run_track)
TRACKS = Output("tracks.csv", "tracked points, H and z_ice per frame and cone")
STABILIZATION = Output("stabilization.csv",
                       "frame-to-reference registration and each file's flag")
POINT_QUALITY = Output("point_quality.csv",
                       "per point: correlation peak, ratio, fb error, flag")
PICKS_EXPORT = Output("picks_export.csv",
                      "tracked points in each frame's own pixels (to correct)")
SCALE_CHECK = Output("scale_check.csv", "the scale object's apparent motion")
PICKS_UNUSED = Output("picks_unused.csv", "manual picks that matched no frame or cone")
PICKS_VALIDATION = Output("picks_validation.csv", "manual picks against the tracked points")
QA_FIGURES = Output("qa/*.png", "quality-check figure")
# the station
AWS = Output("aws.nc", "checked, site-corrected station series (CF-netCDF, QC flags)")
# the melt fit
MELT_FIT_JSON = Output("melt_fit.json", "the melt fit: parameters, candidates, selection")
MELT_FIT_PNG = Output("melt_fit.png", "the melt fit's figure")
# the cones
CONE_WORK = Output(".dirtcone/cones/{cone}.json",
                   "one cone's curve, band and summary (gathered into cones.csv)")
CONES_CSV = Output("cones.csv", "each cone's model curve H(z_ice) with its band")
CONES_SUMMARY = Output("cones_summary.json", "each cone's fit, state and uncertainty")
# the simulator
SIM_NC = Output("simulation/sim.nc", "the simulated cone's profiles over time (netCDF)")
SIM_SUMMARY = Output("simulation/summary.json", "the simulation's summary")
SIM_PROFILES = Output("simulation/profiles.png", "the simulated profiles")
# the report
REPORT = Output("report.html", "the field report")
# the run, at the top of DIR
PROVENANCE = Output("provenance.json", "versions, inputs' hashes, options")

#: every output of a site's run, in the order above
SITE_OUTPUTS = (TRACKS, STABILIZATION, POINT_QUALITY, PICKS_EXPORT, SCALE_CHECK,
                PICKS_UNUSED, PICKS_VALIDATION, QA_FIGURES, AWS, MELT_FIT_JSON, MELT_FIT_PNG,
                CONE_WORK, CONES_CSV, CONES_SUMMARY, SIM_NC, SIM_SUMMARY, SIM_PROFILES,
                REPORT)
#: what the run writes at the top of DIR
RUN_OUTPUTS = (PROVENANCE,)
RUN_OUTPUT_DIRS = ("logs", ".dirtcone")
#: the run's bookkeeping in each site's folder (cache, stale outputs, cone work files)
WORK_DIR = ".dirtcone"


def output_files(outputs=SITE_OUTPUTS) -> tuple[str, ...]:
    """The names of the plain files at the top of a site's output folder."""
    return tuple(o.name for o in outputs
                 if o.folder is None and not o.is_pattern and not o.per_cone)


def output_dirs(outputs=SITE_OUTPUTS) -> tuple[str, ...]:
    """The sub-folders a site's stages fill (and the run's work folder)."""
    return tuple(dict.fromkeys([*(o.folder for o in outputs if o.folder), WORK_DIR]))


def describe(name: str) -> str:
    """What the output file ``name`` (relative to a site's folder) holds; "" if none."""
    for o in (*SITE_OUTPUTS, *RUN_OUTPUTS):
        if o.name == name:
            return o.description
    return ""


#: the files a site's stages write in its output folder, and the folders they fill
SITE_OUTPUT_FILES = output_files()
SITE_OUTPUT_DIRS = output_dirs()
RUN_OUTPUT_FILES = tuple(o.name for o in RUN_OUTPUTS)
