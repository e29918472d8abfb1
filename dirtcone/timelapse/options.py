"""The options of the time-lapse jobs, as the site file's ``[camera.processing]`` gives them.

A separate module so that the site loader (:mod:`dirtcone.timelapse.site`) can read them
without importing the jobs (:mod:`dirtcone.timelapse.process`), which import the loader.
"""

from __future__ import annotations

import dataclasses

from dirtcone.config import require
from dirtcone.timelapse.frames import QualityThresholds
from dirtcone.timelapse.stabilize import StabilizationOptions
from dirtcone.timelapse.track import TrackingOptions


@dataclasses.dataclass(frozen=True)
class ProcessOptions:
    """Options of the time-lapse jobs (defaults suit hourly frames of a fixed camera).

    In a site file, ``[camera.processing]`` with the sub-tables ``stabilization``
    (:class:`~dirtcone.timelapse.stabilize.StabilizationOptions`), ``tracking``
    (:class:`~dirtcone.timelapse.track.TrackingOptions`, e.g. ``silhouette = "off"``) and
    ``quality`` (:class:`~dirtcone.timelapse.frames.QualityThresholds`); every key is
    optional and checked by name.
    """

    stabilization: StabilizationOptions = dataclasses.field(
        default_factory=StabilizationOptions)
    tracking: TrackingOptions = dataclasses.field(default_factory=TrackingOptions)
    quality: QualityThresholds = dataclasses.field(default_factory=QualityThresholds)
    contact_sheet_frames: int = 16
    thumbnail_width_px: int = 320

    def __post_init__(self):
        require(1 <= self.contact_sheet_frames <= 200, "contact_sheet_frames",
                f"1 to 200, got {self.contact_sheet_frames}")
        require(64 <= self.thumbnail_width_px <= 4096, "thumbnail_width_px",
                f"64 to 4096 px, got {self.thumbnail_width_px}")
