"""What a DEM-thermal run produced, in memory, and its projected wall time.

Split from :mod:`.simulation` (architecture review R8), so that :mod:`.lammps` and
:mod:`.simulation` both use it without importing each other.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dirtcone.model.dem.config import SimulationConfig


@dataclass
class SimulationResult:
    """Everything a run produced, in memory (SI units, angles in degrees)."""

    config: SimulationConfig
    x_m: np.ndarray                          # profile abscissae
    series: dict[str, list] = field(default_factory=dict)   # scalar time series
    y_ice_m: list = field(default_factory=list)             # profiles at output times
    y_top_m: list = field(default_factory=list)
    snapshots: list = field(default_factory=list)           # (time, x, y, r, mobile)
    n_grains: int = 0
    n_steps: int = 0
    wall_s: float = 0.0
    kernel_s: float = 0.0
    #: steps of the final system timed in ``kernel_s`` (``n_steps`` also counts the
    #: untimed settling in the walled box, a different grain count)
    kernel_steps: int = 0
    heat_s: float = 0.0
    #: wall time of building and settling the pile, and of the melt phase [s]
    setup_wall_s: float = 0.0
    melt_wall_s: float = 0.0
    theta0_deg: float = math.nan
    #: the settled foot spread more than AVALANCHE_SPREAD beyond R0: the sides avalanched
    pile_avalanched: bool = False
    #: measured foot half-width of the settled pile [m] (configured: pile.R0_over_r <r>)
    R0_measured_m: float = math.nan
    e_t0_measured_m: float = math.nan
    #: max over every kernel call (every heat update) of :func:`inertial_number`
    max_inertial_number: float = math.nan
    #: max_inertial_number > MAX_QUASI_STATIC_INERTIAL (a DirtconeWarning was issued)
    inertial_number_exceeded: bool = False
    #: bare-ice ablation z_ice at which the maximum was reached [m]
    max_inertial_z_ice_m: float = math.nan
    final_com_height_m: float = math.nan
    final_kinetic_energy_J: float = math.nan
    #: max over the heat updates of |energy-closure mismatch| and where it was reached
    max_energy_closure_mismatch: float = math.nan
    max_energy_closure_z_ice_m: float = math.nan
    #: the run was stopped on request (``should_stop``) before its end
    interrupted: bool = False

    @property
    def particle_steps_per_s(self) -> float:
        """Grain-steps of the DEM kernel per second of its calls (the heat solves, the
        profiles and the building of the pile excluded)."""
        return self.n_grains * self.kernel_steps / self.kernel_s if self.kernel_s else math.nan


ProgressFn = Callable[[float, str], None]


def projected_wall_s(res: SimulationResult) -> float:
    """Wall time a cone run stopped early (``max_wall_s``) would need to reach
    ``run.z_ice_end_m``: its setup plus its melt phase scaled by the depth left; NaN for a
    run that did not melt at all. [s]"""
    z = res.series.get("z_ice_m", [])
    if res.config.scenario != "cone" or len(z) < 2 or z[-1] <= 0:
        return math.nan
    return res.setup_wall_s + res.melt_wall_s * res.config.run.z_ice_end_m / z[-1]
