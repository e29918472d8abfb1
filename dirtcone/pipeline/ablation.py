"""Moved to :mod:`dirtcone.weather.ablation` (the ablation readers); this name stays until
the run's stages import from there."""

from dirtcone.weather.ablation import (  # noqa: F401
    ablation_from_tracks,
    cones_per_time,
    is_tracks_csv,
    time_outliers,
    write_ablation_csv,
)
